"""The planted bugs of issue 11 (the first five) and issue 12, each as an exact text
substitution in one file.

A substitution (not a diff) survives unrelated edits of the file; when its old text is no longer
found exactly once the runner reports the mutation "stale" (fix the entry), never "caught".
`variants`: further (old, new) pairs for the same bug in other revisions of the file; the first
pair whose old text is found exactly once is applied.
`tests`: the pytest arguments (relative to the repository root) that must fail with the bug in.
"""

MUTATIONS = [
    {
        "name": "eq71-term3-divides-by-qdot_max",
        "what": "Eq. 7.1 term 3 divided by qdot_max instead of q_max",
        "file": "tal_planner/scoring.py",
        "old": 'max(float(L["q"]) for L in loads) / veh.q_max',
        "new": 'max(float(L["q"]) for L in loads) / veh.qdot_max',
        # the same bug in the lead's rewrite of plan_load_terms (peaks by zoom on the interpolant)
        "variants": [("qdot / veh.qdot_max, q / veh.q_max,", "qdot / veh.qdot_max, q / veh.qdot_max,")],
        "tests": ["tests/test_oracles.py", "-k", "eq71 or synthetic"],
    },
    {
        "name": "thesis-50pct-speed-typo",
        "what": "50 % failure speed 3759.9 -> 3795.9 m/s in the thesis cases",
        "file": "tal_planner/data/thesis_cases.csv",
        "old": ",3759.9,",
        "new": ",3795.9,",
        "tests": ["tests/test_sites_cases.py"],
    },
    {
        "name": "replan-on-wrong-topic",
        "what": "solved re-plans published on /abort/candidates instead of /abort/plan",
        "file": "tal_planner/ros/planner_node.py",
        "old": "            self._pub_plan.publish(msg)\n            self._count(T.ABORT_PLAN)",
        "new": "            self._pub_cand.publish(msg)\n            self._count(T.ABORT_CANDIDATES)",
        "tests": ["tests/test_ros_nodes.py", "-k", "solved_replan_is_published"],
    },
    {
        "name": "oms-pitch-yaw-swapped",
        "what": "pitch and yaw swapped in oms_rates (u6 drives gamma-dot, u7 chi-dot)",
        "file": "tal_planner/dynamics.py",
        "old": "out = _kin(x, a * u5, a * u7, a * u6, veh)",
        "new": "out = _kin(x, a * u5, a * u6, a * u7, veh)",
        "tests": ["tests/test_oracles.py", "-k", "oms"],
    },
    {
        "name": "robustness-perturbation-1pct",
        "what": "robustness perturbation +-10 % -> +-1 % (entry CL/CD scale)",
        "file": "tal_planner/study/robustness.py",
        "old": "s = 1.0 + d / 100.0",
        "new": "s = 1.0 + d / 1000.0",
        "tests": ["tests/test_study.py", "-k", "perturbation_record"],
    },
    # issue 12: the nodes as separate processes (console scripts driven over the standard services)
    {
        "name": "lifecycle-autostart-ignored",
        "what": "the standalone lifecycle node configures and activates itself with autostart:=false",
        "file": "tal_planner/ros/runner.py",
        "old": 'if lifecycle and bool(node.get_parameter("autostart").value):',
        "new": "if lifecycle:",
        "tests": ["tests/test_ros_commands.py", "-k", "decision_node_lifecycle"],
    },
    {
        "name": "executor-thread-not-joined",
        "what": "the executor thread is not joined before the node is destroyed (SIGABRT at exit)",
        "file": "tal_planner/ros/runner.py",
        "old": "        if spinner is not None:\n            spinner.stop()",
        "new": "        pass",
        "tests": ["tests/test_ros_commands.py", "-k", "autostart_default"],
    },
    {
        "name": "recorder-clock-not-subscribed-first",
        "what": "the recorder subscribes in the given order: a state is logged at the /clock before its own",
        "file": "tal_planner/ros/recorder.py",
        "old": 'for item in sorted(topics, key=lambda it: (it if isinstance(it, str) else it[0]) != "/clock"):',
        "new": "for item in topics:",
        "tests": ["tests/test_ros_commands.py", "-k", "own_clock"],
    },
    # issue 12, the rest: one state per sim instant, split bags, --site all, tal-demo --processes
    {
        "name": "separation-instant-twice",
        "what": "the arc that ends a phase emits its last state too: the stack and the orbiter at one instant",
        "file": "tal_planner/closed_loop.py",
        "old": "and not (skip_last and i == n - 1)",
        "new": "",
        "tests": ["tests/test_closed_loop.py", "-k", "one_state"],
    },
    {
        "name": "state-instant-guard-removed",
        "what": "on_state gets an instant again (the OMS phase adopted while coasting)",
        "file": "tal_planner/closed_loop.py",
        "old": "        if t <= self._t_emitted + 1e-9:\n            return\n",
        "new": "",
        "tests": ["tests/test_closed_loop.py", "-k", "one_state"],
    },
    {
        "name": "replan-state-always-republished",
        "what": "the vehicle republishes the state of a re-plan request's instant (two samples of it)",
        "file": "sim_vehicle/node.py",
        "old": "if abs(last_t - t) > 1e-9 or last_code != code:",
        "new": "if True:",
        "tests": ["tests/test_ros_nodes.py", "-k", "50pct"],  # ~220 s
    },
    {
        "name": "site-all-is-the-thesis-two",
        "what": "tal-plan --site all gives the thesis's two sites, not the catalogue",
        "file": "tal_planner/cli.py",
        "old": "            ids = site_ids()\n",
        "new": "            ids = list(DEFAULT_SITE_IDS)\n",
        "tests": ["tests/test_cli.py", "-k", "site_all"],
    },
    {
        "name": "record-split-duration-ignored",
        "what": "tal-record -d is parsed but not passed on: one file",
        "file": "tal_planner/ros/commands.py",
        "old": "max_bag_duration_s=a.max_bag_duration,",
        "new": "max_bag_duration_s=0.0,",
        "tests": ["tests/test_ros_commands.py", "-k", "split"],
    },
    {
        "name": "split-topics-not-re-registered",
        "what": "a split bag's next file starts without the topics (its messages are lost)",
        "file": "tal_planner/ros/recorder.py",
        "old": "        for args in self._registered:\n            self._cur.add_topic(*args)",
        "new": "        pass",
        "tests": ["tests/test_recording.py", "-k", "split"],
    },
    {
        "name": "demo-processes-vehicle-does-not-wait",
        "what": "tal-demo --processes starts the vehicle without waiting for its subscribers",
        "file": "tal_planner/ros/demo_processes.py",
        "old": '"wait_for_subscribers:=3"',
        "new": '"wait_for_subscribers:=0"',
        "tests": ["tests/test_ros_commands.py", "-k", "demo_processes"],  # ~95 s
    },
    {
        "name": "demo-processes-children-killed",
        "what": "tal-demo --processes stops its children with SIGKILL (no finished bag, exit -9)",
        "file": "tal_planner/ros/demo_processes.py",
        "old": "                p.send_signal(signal.SIGINT)\n",
        "new": "                p.send_signal(signal.SIGKILL)\n",
        "tests": ["tests/test_ros_commands.py", "-k", "signal_mid_flight"],  # ~15 s
    },
    {
        "name": "table-nearest-picks-the-farthest-entry",
        "what": "the warm-start table hands out its entry farthest in failure time",
        "file": "tal_planner/abort_table.py",
        "old": "i = int(np.argmin(np.abs(e.t - t0)))",
        "new": "i = int(np.argmax(np.abs(e.t - t0)))",
        "tests": ["tests/test_abort_table.py", "-k", "nearest or nearer"],
    },
    {
        "name": "table-beats-the-flights-own-plan-on-a-tie",
        "what": "a readiness plan as near in failure time as the table's entry is replaced by the entry",
        "file": "tal_planner/planner.py",
        "old": 'abs(warm.phases["ascent"].t0 - t0) <= abs(hit[1] - t0)',
        "new": 'abs(warm.phases["ascent"].t0 - t0) < abs(hit[1] - t0)',
        "tests": ["tests/test_abort_table.py", "-k", "nearer"],
    },
    {
        "name": "table-of-another-nlp-loaded",
        "what": "the shipped warm-start table is loaded without checking the NLP it was built for",
        "file": "tal_planner/planner.py",
        "old": "            table = AbortTable.load(path, tr)\n",
        "new": "            table = AbortTable.load(path)\n",
        "tests": ["tests/test_abort_table.py", "-k", "refused"],
    },
    {
        "name": "table-from-another-vehicle",
        "what": "the table is stale: today's external tank is 1 % heavier than the one it was built for",
        "file": "tal_planner/data/vehicle.toml",
        "old": "[mass.et_dry_mass]\nvalue = 66000.0",
        "new": "[mass.et_dry_mass]\nvalue = 66660.0",
        "tests": ["tests/test_abort_table.py", "-k", "converged"],
    },
    {
        "name": "decision-ignores-closed-windows",
        "what": "the decision node waits for a site whose TAL window (abort capability) closed before the failure",
        "file": "tal_planner/ros/decision_node.py",
        "old": "decide_now(self.p[\"sites\"], answered, unreachable | set(closed), since,",
        "new": "decide_now(self.p[\"sites\"], answered, unreachable, since,",
        "tests": ["tests/test_faults.py", "-k", "window_does_not_hold"],
    },
    {
        "name": "last-callout-every-round",
        "what": "\"LAST <SITE>\" called out at every readiness round before the close, not once",
        "file": "tal_planner/capability.py",
        "old": 'if w["close_s"] - t_now <= self.last_lead_s and sid not in self._last_called:',
        "new": 'if w["close_s"] - t_now <= self.last_lead_s:',
        "tests": ["tests/test_capability.py", "tests/test_faults.py", "-k", "last"],
    },
    {
        "name": "capability-ignores-readiness",
        "what": "the TAL windows stay the pre-flight prediction: readiness verdicts never move them",
        "file": "tal_planner/capability.py",
        "old": "        if not self.observed:\n            return list(self.predicted)",
        "new": "        if True:\n            return list(self.predicted)",
        "tests": ["tests/test_capability.py"],
    },
    {
        "name": "provisional-plan-not-flown",
        "what": "the vehicle flies the bridge though it took the provisional plan",
        "file": "tal_planner/closed_loop.py",
        "old": "                if prov is not None:  # the provisional plan's ascent, then its cut-off",
        "new": "                if False:  # the provisional plan's ascent, then its cut-off",
        "tests": ["tests/test_closed_loop.py", "-k", "provisional"],
    },
    {
        "name": "handover-always-shifts",
        "what": "the refined plan is shifted and caught up even when the provisional kept the vehicle on it",
        "file": "tal_planner/closed_loop.py",
        "old": "            on_clock = self._handover(ph, t, x)\n",
        "new": "            on_clock = self._handover(ph, t, x) and False\n",
        "tests": ["tests/test_closed_loop.py", "-k", "provisional"],
    },
]
