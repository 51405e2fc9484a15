"""One planner worker PROCESS per landing site.

Choice: ``multiprocessing`` with the *spawn* start method, one long-lived process per
configured site. Each process builds its own ``AbortPlanner`` (CasADi/IPOPT NLP) once, at
lifecycle CONFIGURE, and keeps its own warm-start memory for its site:

* ``readiness``: the latest solved readiness plan (hypothetical failure "now" during the
  nominal ascent) — the warm start of a real failure's plan;
* ``plan``: the latest solved plan after a failure — the warm start of in-flight re-plans.

A ``boundary`` request (the on-board bisection of a TAL window edge ahead of now) plans from the
nominal state it is given, propagated by the worker to ``t_ahead`` with the nominal
three-engine controls (`propagate.propagate_three_engine`): a hypothetical failure later on
this ascent. It is pre-empted like a readiness solve, and also by a readiness request (YIELD:
readiness never lapses for a bisection), and changes no warm-start memory.

A ``reach`` request measures reach margins (`tal_planner.onboard.reach`; its ``directions``, default all
four) of a failure at the state it is given, warm from the worker's readiness plan and from its
previous solve of each direction (memory "reach"). Pre-empted like a readiness solve, and also
by a readiness request (YIELD): the margins never hold up a readiness plan by more than one
IPOPT iteration. The result carries ``margins`` and ``limits`` per direction.

Why processes, not threads: IPOPT and the scipy integration in the scoring hold the GIL
for long stretches, so threads would serialise the sites and stall the ROS executor; a
process per site plans the sites truly in parallel and keeps the node's executor free.
Why spawn: forking a process that already runs DDS threads (rclpy) is unsafe; spawned
children import only the core (no rclpy). Why one process per site (not a pool): the
warm-start memory belongs to a site, and a site's NLP is built once at configure.

Protocol: ``submit(site_id, kind, state, ...)`` sends a request down the site's own request
pipe; the child answers on its own result pipe with ``convert.outcome_to_result`` dicts; one
monitor thread in the parent waits on every result pipe and every process sentinel at once
and hands results to ``on_result`` (called from that thread). A request made while the
site's worker is busy waits in its pipe; a real failure or re-plan *pre-empts* a readiness
solve in progress (a shared flag checked by IPOPT's iteration callback), so it waits at most
one IPOPT iteration for the worker (see docs/ros.md).

Health (no locks shared with a child, so a killed child can not wedge the parent):

* a worker that dies (its process sentinel) has every request it held answered at once with a
  FAILED result "planner worker for X died ...", and is restarted in the background (it builds
  its NLP again; ``alive()`` is False until then; ``on_event("restarted", site)``);
* a request that runs longer than ``solve_timeout_s`` (per-solve watchdog) kills its worker,
  which then goes the same way ("... hung ...");
* a worker exits within ~0.5 s when its parent dies by any signal (a thread in the child
  polls ``os.getppid()``; an idle child also sees EOF on its request pipe).
"""
from __future__ import annotations

import itertools
import math
import multiprocessing as mp
import os
import threading
import time
import traceback
from multiprocessing.connection import wait as _mp_wait
from typing import Callable

# the child process's side, and the request kinds and pre-emption flags both sides use
from tal_planner.ros.site_worker_process import (CANCEL, KINDS, LOW_PRIORITY, YIELD, YIELDING,  # noqa: F401
                                                 worker_main)

def _ready_payload(payload: dict) -> tuple[float, bool]:
    """(build time [s], table loaded?) of a worker's "ready" message {"build_s", "table"}."""
    return float(payload["build_s"]), bool(payload.get("table", False))


class _Worker:
    """One site's process, its pipes, its pre-empt flag and the requests it holds."""

    def __init__(self, ctx, site_id, target, args):
        self.site_id = site_id
        self.req_r, self.req_w = ctx.Pipe(duplex=False)
        self.res_r, self.res_w = ctx.Pipe(duplex=False)
        self.preempt = ctx.RawValue("b", 0)
        # target(site_id, request pipe, result pipe, veh_path, planner_kwargs, preempt flag, parent pid)
        self.proc = ctx.Process(target=target, args=(site_id, self.req_r, self.res_w, *args, self.preempt,
                                                     os.getpid()), name=f"tal-planner-{site_id}", daemon=True)
        self.built = False
        self.build_time = math.nan
        self.table = False  # its planner loaded the warm-start table (checked against its NLP)
        self.error = ""
        self.started_wall = math.nan
        self.outstanding: dict[int, dict] = {}   # request id -> request (without the state)
        self.running: tuple[int, float] | None = None  # (request id, wall start)
        self.dead = False
        self.hung = False

    def start(self):
        self.proc.start()
        self.started_wall = time.monotonic()
        for c in (self.req_r, self.res_w):  # the child's ends: EOF/sentinel semantics
            c.close()

    def close(self):
        for c in (self.req_w, self.res_r):
            try:
                c.close()
            except OSError:
                pass


class SiteWorkerPool:
    """Worker processes, one per site id; results delivered to ``on_result(dict)``;
    health events (``died``, ``restarted``, ``hung``) to ``on_event(what, site, detail)``."""

    def __init__(self, site_ids, on_result: Callable[[dict], None], *, start_method: str = "spawn",
                 veh_path=None, log: Callable[[str], None] = print, planner_kwargs: dict | None = None,
                 on_event: Callable[[str, str, str], None] | None = None, solve_timeout_s: float = math.inf,
                 restart: bool = True, target=None, build_timeout_s: float = 180.0):
        self.site_ids = list(site_ids)
        self.on_result = on_result
        self.on_event = on_event or (lambda what, site, detail: None)
        self.log = log
        self.solve_timeout_s = float(solve_timeout_s)
        self.restart = bool(restart)
        self.build_timeout_s = float(build_timeout_s)
        self._ctx = mp.get_context(start_method)
        self._target = target or worker_main
        self._args = (veh_path, dict(planner_kwargs or {}))
        self._workers = {s: self._new(s) for s in self.site_ids}
        self._lock = threading.RLock()
        self._ids = itertools.count(1)
        self._reader: threading.Thread | None = None
        self._stop = threading.Event()
        self.build_times: dict[str, float] = {}
        self.errors: dict[str, str] = {}
        self.deaths: dict[str, int] = {s: 0 for s in self.site_ids}
        self.last_death: dict[str, str] = {}

    def _new(self, s) -> _Worker:
        return _Worker(self._ctx, s, self._target, self._args)

    # ------------------------------------------------------------------ start / state
    def start(self, timeout_s: float = 180.0) -> dict[str, float]:
        """Start the processes and wait until each built its NLP (or reported an error)."""
        self.build_timeout_s = float(timeout_s)
        for w in self._workers.values():
            w.start()
        deadline = time.monotonic() + timeout_s
        pending = set(self.site_ids)
        while pending and time.monotonic() < deadline:
            conns = {self._workers[s].res_r: s for s in pending}
            sentinels = {self._workers[s].proc.sentinel: s for s in pending}
            for obj in _mp_wait(list(conns) + list(sentinels), timeout=0.2):
                s = conns.get(obj) or sentinels.get(obj)
                if s not in pending:
                    continue
                w = self._workers[s]
                if obj in conns:
                    try:
                        tag, _site, payload = obj.recv()
                    except (EOFError, OSError):
                        tag, payload = "error", "worker process died while building"
                else:
                    if w.res_r.poll():
                        continue  # read its last message first
                    tag, payload = "error", "worker process died while building"
                if tag == "ready":
                    w.built, w.build_time, w.table = True, *_ready_payload(payload)
                    self.build_times[s] = w.build_time
                else:
                    w.error = self.errors[s] = str(payload)
                    w.dead = True
                pending.discard(s)
        for s in pending:
            self.errors[s] = f"worker did not build its planner within {timeout_s:.0f} s"
            self._workers[s].error = self.errors[s]
        self._reader = threading.Thread(target=self._monitor, name="tal-planner-workers", daemon=True)
        self._reader.start()
        return dict(self.build_times)

    @property
    def ready_sites(self) -> list[str]:
        return [s for s in self.site_ids if self.alive(s)]

    def alive(self, site_id: str) -> bool:
        w = self._workers.get(site_id)
        return w is not None and w.built and not w.dead and w.proc.is_alive()

    def has_table(self, site_id: str) -> bool:
        """The site's worker is up and its planner loaded the warm-start table (its NLP checked)."""
        w = self._workers.get(site_id)
        return self.alive(site_id) and bool(w.table)

    def busy(self, site_id: str) -> bool:
        with self._lock:
            w = self._workers.get(site_id)
            return bool(w is not None and w.outstanding)

    def outstanding_kinds(self, site_id: str) -> set[str]:
        """The kinds of the requests the site's worker holds (running or queued)."""
        with self._lock:
            w = self._workers.get(site_id)
            return {r["kind"] for r in w.outstanding.values()} if w is not None else set()

    def pid(self, site_id: str):
        w = self._workers.get(site_id)
        return w.proc.pid if w is not None else None

    def pids(self) -> list[int]:
        return [w.proc.pid for w in self._workers.values() if w.proc.pid is not None]

    def health(self) -> dict[str, dict]:
        """Per site: alive, building, deaths, last death reason, running request age [s]."""
        now = time.monotonic()
        with self._lock:
            return {s: {"alive": self.alive(s), "building": not w.built and not w.dead and w.proc.is_alive(),
                        "deaths": self.deaths.get(s, 0), "last_death": self.last_death.get(s, ""),
                        "outstanding": len(w.outstanding),
                        "running_s": (now - w.running[1]) if w.running else 0.0, "error": w.error}
                    for s, w in self._workers.items()}

    # ------------------------------------------------------------------ requests
    def submit(self, site_id: str, kind: str, state: dict, *, failure_id: int = 0,
               weights=(1.0, 1.0, 1.0), use_warm: bool = True, deadline_s: float = 0.0,
               t_ahead: float | None = None, directions=None) -> int:
        """Send a request; kind "boundary" needs t_ahead (the failure time [s] to plan for);
        kind "reach" may name its directions (tal_planner.onboard.reach.DIRECTIONS; default all)."""
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}")
        if (kind == "boundary") != (t_ahead is not None):
            raise ValueError("t_ahead is for kind 'boundary', and it needs one")
        rid = next(self._ids)
        with self._lock:
            w = self._workers[site_id]
            if not self.alive(site_id):
                raise RuntimeError(f"planner worker for {site_id} is not running")
            if kind == "reset":
                w.preempt.value = 0  # a new flight: no stop left over from the last one
                w.req_w.send({"kind": "reset"})
                return rid
            if kind not in LOW_PRIORITY:
                w.preempt.value = 1  # stop a readiness or boundary solve in progress for this site
            elif kind == "readiness" and w.preempt.value == 0 and any(r["kind"] in YIELDING for r in w.outstanding.values()):
                w.preempt.value = YIELD  # stop the background solve ahead of it (readiness first)
            req = {"kind": kind, "request_id": rid, "failure_id": int(failure_id),
                   "state": dict(state), "weights": tuple(float(x) for x in weights),
                   "use_warm": bool(use_warm), "deadline_s": float(deadline_s)}
            if t_ahead is not None:
                req["t_ahead"] = float(t_ahead)
            if directions is not None:
                req["directions"] = list(directions)
            w.outstanding[rid] = {k: v for k, v in req.items() if k != "state"} | {
                "t0": float(state.get("t0", math.nan)) if t_ahead is None else float(t_ahead),
                "submitted": time.monotonic()}
            try:
                w.req_w.send(req)
            except (OSError, ValueError) as exc:  # died just now: the monitor answers the others
                w.outstanding.pop(rid, None)
                raise RuntimeError(f"planner worker for {site_id} is not running ({exc!r})") from exc
        return rid

    def cancel(self, site_id: str, failure_id: int) -> bool:
        """Stop the site's failure plan for `failure_id` if it is being solved (at its next IPOPT
        iteration; answered FAILED "pre-empted"): the decision was made without it. True if one
        was outstanding."""
        with self._lock:
            w = self._workers.get(site_id)
            if w is None or not any(r["kind"] == "failure" and r["failure_id"] == int(failure_id)
                                    for r in w.outstanding.values()):
                return False
            w.preempt.value = CANCEL
            return True

    def stop_background(self, site_id: str) -> bool:
        """Stop the site's readiness, bisection or reach solve in progress (at its next IPOPT
        iteration), as a failure or re-plan request for the site does: at a failure, for a site
        whose failure plan is deferred (it would go on taking a core from the sites that can win;
        measured at rate 0, six sites: deferred sites' readiness solves ran 0.4-0.65 s into the
        failure and the two planned sites' 9-iteration plans took 0.54-0.60 s). True if one
        was outstanding (and nothing else: a failure or re-plan request clears the stop itself)."""
        with self._lock:
            w = self._workers.get(site_id)
            if (w is None or not w.outstanding
                    or any(r["kind"] not in LOW_PRIORITY for r in w.outstanding.values())):
                return False
            w.preempt.value = 1
            return True

    def reset_memory(self) -> None:
        """A new flight: every live worker forgets its warm starts (readiness and plan)."""
        for s in self.site_ids:
            if self.alive(s):
                try:
                    self.submit(s, "reset", {})
                except (RuntimeError, OSError) as exc:
                    self.log(f"reset of {s}'s worker: {exc!r}")

    def kill(self, site_id: str) -> None:
        """Kill a worker (the watchdog's and the tests' way); its death is handled as any other."""
        w = self._workers[site_id]
        if w.proc.is_alive():
            w.proc.kill()

    # ------------------------------------------------------------------ monitor thread
    def _monitor(self) -> None:
        while not self._stop.is_set():
            try:
                self._monitor_once()
            except Exception as exc:  # noqa: BLE001 - the monitor never dies
                self.log(f"worker monitor: {exc!r}\n{traceback.format_exc(limit=4)}")
                time.sleep(0.1)

    def _monitor_once(self) -> None:
        with self._lock:
            ws = list(self._workers.values())
        conns = {w.res_r: w for w in ws if not w.dead}
        sentinels = {w.proc.sentinel: w for w in ws if not w.dead and w.proc.pid is not None}
        ready = _mp_wait(list(conns) + list(sentinels), timeout=0.1) if conns or sentinels else []
        if not conns and not sentinels:
            time.sleep(0.1)
        for obj in ready:
            if obj in conns:
                w = conns[obj]
                try:
                    msg = obj.recv()
                except (EOFError, OSError):
                    self._died(w, "its result pipe closed")
                    continue
                self._handle(w, msg)
        for obj in ready:
            if obj in sentinels:
                w = sentinels[obj]
                if not w.dead:
                    while not w.dead and w.res_r.poll():  # its last words first
                        try:
                            self._handle(w, w.res_r.recv())
                        except (EOFError, OSError):
                            break
                    self._died(w, f"exit code {w.proc.exitcode}")
        now = time.monotonic()
        for w in ws:
            if w.dead:
                continue
            if w.running and now - w.running[1] > self.solve_timeout_s:
                self.on_event("hung", w.site_id, f"no answer within {self.solve_timeout_s:.1f} s")
                w.hung = True
                w.proc.kill()
            elif not w.built and now - w.started_wall > self.build_timeout_s and w.proc.is_alive():
                w.proc.kill()

    def _handle(self, w: _Worker, msg) -> None:
        tag, site, payload = msg
        if tag == "ready":
            w.built, w.build_time, w.table = True, *_ready_payload(payload)
            self.build_times[site] = w.build_time
            self.errors.pop(site, None)
            if self.deaths.get(site):
                self.log(f"planner worker for {site} restarted (build {w.build_time:.1f} s)")
                self.on_event("restarted", site, f"{w.build_time:.1f} s")
            return
        if tag == "error":
            w.error = self.errors[site] = str(payload)
            return
        if tag == "started":
            w.running = (int(payload), time.monotonic())
            return
        if tag == "result":
            with self._lock:
                w.outstanding.pop(int(payload.get("request_id", -1)), None)
                w.running = None
            self._deliver(payload)

    def _deliver(self, res: dict) -> None:
        try:
            self.on_result(res)
        except Exception as exc:  # noqa: BLE001
            self.log(f"result handler failed for {res.get('site_id')}: {exc!r}\n"
                     f"{traceback.format_exc(limit=4)}")

    def _died(self, w: _Worker, detail: str) -> None:
        from tal_planner.ros.convert import failed_result
        if w.dead:
            return
        if w.proc.is_alive():
            w.proc.kill()
        w.proc.join(1.0)
        code = w.proc.exitcode
        if code is not None:
            import signal
            detail = (f"killed by {signal.Signals(-code).name}" if code < 0 and -code in signal.valid_signals()
                      else f"exit code {code}")
        s = w.site_id
        hung = w.hung
        what = (f"planner worker for {s} hung (no answer within {self.solve_timeout_s:.1f} s) and was "
                f"killed" if hung else f"planner worker for {s} died ({detail})")
        with self._lock:
            w.dead = True
            held = list(w.outstanding.values())
            w.outstanding.clear()
            w.running = None
            if self._stop.is_set():
                return
            self.deaths[s] = self.deaths.get(s, 0) + 1
            self.last_death[s] = what
            self.errors[s] = what + ("; restarting" if self.restart else "")
        self.log(what + (f"; {len(held)} request(s) answered FAILED" if held else "")
                 + ("; restarting it" if self.restart else ""))
        self.on_event("died", s, what)
        for r in held:
            self._deliver(failed_result(s, what + ("; restarting" if self.restart else ""), kind=r["kind"],
                                        failure_id=r["failure_id"], weights=r["weights"],
                                        request_id=r["request_id"], t0=r["t0"]))
        w.close()
        if self.restart and not self._stop.is_set():
            nw = self._new(s)
            with self._lock:
                self._workers[s] = nw
            try:
                nw.start()
            except Exception as exc:  # noqa: BLE001
                nw.dead, nw.error = True, f"restart failed: {exc!r}"
                self.errors[s] = nw.error

    # ------------------------------------------------------------------ stop
    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(2.0)
        with self._lock:
            ws = list(self._workers.values())
        for w in ws:
            try:
                w.req_w.send(None)
            except (OSError, ValueError):
                pass
        t_end = time.monotonic() + timeout_s
        for w in ws:
            if w.proc.pid is None:
                continue
            w.proc.join(max(0.0, t_end - time.monotonic()))
            if w.proc.is_alive():
                w.proc.terminate()
                w.proc.join(1.0)
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join(1.0)
            w.close()
