"""Abort capability (tal_planner/onboard/capability.py): windows from verdicts, the prediction moved by
readiness verdicts, "LAST" call-outs; the shipped prediction against tal-boundaries' windows."""
import csv
import math
from pathlib import Path

import pytest

from tal_planner.offline.abort_table import DEFAULT_PATH, AbortTable
from tal_planner.onboard.capability import BISECTION_TOL_S, T_END_S, CapabilityTracker, Point, SiteCapability, table_verdicts, windows

ROOT = Path(__file__).resolve().parents[1]


def pts(spec, source="table"):
    """'10R 20R 30N 40R' -> points."""
    return [Point(float(w[:-1]), w[-1] == "R", source) for w in spec.split()]


def test_windows_edges_are_bracket_midpoints_with_half_widths():
    ws = windows(pts("10R 20R 30N 40N 50R 60N"))
    assert ws == [{"open_s": 0.0, "open_unc_s": 0.0, "close_s": 25.0, "close_unc_s": 5.0},
                  {"open_s": 45.0, "open_unc_s": 5.0, "close_s": 55.0, "close_unc_s": 5.0}]
    assert windows(pts("10N 20N")) == []
    assert windows(pts("10N 30R")) == [{"open_s": 20.0, "open_unc_s": 10.0, "close_s": T_END_S, "close_unc_s": 0.0}]
    assert windows(list(reversed(pts("10R 20N")))) == windows(pts("10R 20N"))  # any order


def test_readiness_verdicts_replace_the_prediction_where_they_are_and_move_the_edge():
    c = SiteCapability("spain", pts("335R 345R 355N 365N"))
    assert c.window_for(340.0)["close_s"] == 350.0 and c.window_for(340.0)["close_unc_s"] == 5.0
    c.observe(347.0, True, cost=2.9)
    # past: readiness; future: the prediction after 347 s -> the edge in (347, 355)
    assert [(p.t, p.source) for p in c.points()] == [(335.0, "table"), (345.0, "table"), (347.0, "readiness"),
                                                     (355.0, "table"), (365.0, "table")]
    w = c.window_for(347.0)
    assert (w["close_s"], w["close_unc_s"]) == (351.0, 4.0)
    c.observe(352.0, False, miss={"downrange_km": 10.0, "crossrange_km": -900.0}, binding="crossrange")
    w = c.window_for(340.0)
    assert (w["close_s"], w["close_unc_s"]) == (349.5, 2.5)
    assert c.window_for(352.0) is None  # none left
    assert c.closed_for(353.0) and not c.closed_for(351.0)  # 351 is inside 349.5 +- 2.5
    assert math.isnan(c.cost_now) and c.binding == "crossrange" and c.miss["crossrange_km"] == -900.0
    # an older verdict arriving late joins the past but does not move "now"
    c.observe(343.0, True, cost=2.8)
    assert c.now.t == 352.0 and not c.now.reachable and c.binding == "crossrange"


def test_a_readiness_verdict_against_the_prediction_opens_what_was_predicted_closed():
    c = SiteCapability("moron", pts("355R 365R 375N 385N"))
    c.observe(378.0, True, cost=3.0)  # reachable after the predicted close: the window goes on
    w = c.window_for(378.0)
    assert (w["close_s"], w["close_unc_s"]) == (381.5, 3.5)


def test_last_callout_once_per_window_and_never_for_a_window_open_to_the_end():
    tr = CapabilityTracker(["spain", "senegal"], {"spain": pts("335R 345R 355N"), "senegal": pts("345R 385R")})
    for t in (330.0, 335.0):
        tr.observe("spain", t, True, cost=2.9)
        tr.observe("senegal", t, True, cost=2.7)
        assert tr.callouts(t) == []  # 15 s, 20 s to the close: not yet
    got = []
    for t in (341.0, 344.0, 346.0):
        tr.observe("spain", t, True, cost=2.9)
        tr.observe("senegal", t, True, cost=2.7)
        got += tr.callouts(t)
    assert got == [("spain", "LAST SPAIN")]  # once; Senegal's window is open to the end
    tr.observe("spain", 351.0, False)
    assert tr.callouts(351.0) == []  # not reachable now: no LAST (NEGATIVE is the node's)
    tr.reset()
    tr.observe("spain", 342.0, True, cost=2.9)
    assert tr.callouts(342.0) == [("spain", "LAST SPAIN")]  # a new flight calls it again


def test_snapshot_fields():
    tr = CapabilityTracker(["spain", "nowhere"], {"spain": pts("335R 345R 355N")})
    rows = tr.snapshot(0.0)
    sp, nw = rows
    assert sp["site_id"] == "spain" and not sp["reachable_now"] and math.isnan(sp["verdict_t_s"])  # prediction only
    assert (sp["window_open_s"], sp["window_close_s"], sp["time_to_close_s"]) == (0.0, 350.0, 350.0)
    assert nw["predicted"] is False and math.isnan(nw["window_open_s"])  # nothing known
    tr.observe("spain", 340.0, True, cost=2.9)
    sp = tr.snapshot(340.0)[0]
    assert sp["reachable_now"] and sp["cost_now"] == 2.9 and sp["time_to_close_s"] == pytest.approx(10.0)


def test_reach_margins_are_shown_only_while_the_site_stays_reachable():
    """Margins (km to spare) join a reachable site; an unreachable verdict clears them; one
    measured before the site was lost (arriving late) or while it is lost is ignored; an older
    one never replaces a newer; a new flight forgets them. Snapshot fields: NaN when not shown."""
    spare = {"long": 900.0, "short": 120.0, "left": 40.0, "right": 3000.0}
    tr = CapabilityTracker(["spain"], {"spain": pts("335R 345R 355N")})
    c = tr.sites["spain"]
    tr.observe_margin("spain", 330.0, spare)  # no verdict yet: not known to be reachable
    assert math.isnan(tr.snapshot(330.0)[0]["margin_t_s"])
    tr.observe("spain", 340.0, True, cost=2.9)
    tr.observe_margin("spain", 341.0, spare)
    row = tr.snapshot(341.0)[0]
    assert row["margin_t_s"] == 341.0 and row["crossrange_spare_left_km"] == 40.0
    assert (row["downrange_spare_long_km"], row["downrange_spare_short_km"], row["crossrange_spare_right_km"]) == (900.0, 120.0, 3000.0)
    tr.observe_margin("spain", 339.0, dict(spare, left=99.0))  # older than the one held
    assert tr.snapshot(341.0)[0]["crossrange_spare_left_km"] == 40.0
    tr.observe("spain", 350.0, False, miss={"downrange_km": 5.0, "crossrange_km": -30.0}, binding="crossrange")
    row = tr.snapshot(350.0)[0]
    assert math.isnan(row["margin_t_s"]) and math.isnan(row["crossrange_spare_left_km"]) and not c.margin
    tr.observe_margin("spain", 349.0, spare)  # measured before the loss, arriving late
    tr.observe_margin("spain", 351.0, spare)  # while lost
    assert not c.margin
    tr.observe("spain", 360.0, True, cost=3.0)
    tr.observe_margin("spain", 349.0, spare)  # still from before the loss
    assert math.isnan(tr.snapshot(360.0)[0]["margin_t_s"])
    tr.observe_margin("spain", 361.0, spare)
    assert tr.snapshot(361.0)[0]["margin_t_s"] == 361.0
    tr.reset()
    assert not c.margin and math.isnan(c.margin_t)


def test_shipped_prediction_agrees_with_the_committed_abort_region_chart():
    """Two computations: the table's verdicts every 10 s (each the better of a warm-chained and
    a cold plan) and tal-boundaries' bisected edges (docs/boundaries/windows.csv, another warm
    chain). Every chart edge must lie inside the table's bracket, widened by the chart's own
    bracket (2 s)."""
    pred = table_verdicts(AbortTable.load(DEFAULT_PATH))
    with open(ROOT / "docs" / "boundaries" / "windows.csv") as f:
        chart = {r["site_id"]: r for r in csv.DictReader(f)}
    assert set(chart) == set(pred)
    for sid, row in chart.items():
        ws = windows(pred[sid])
        assert len(ws) == 1, (sid, ws)  # one window per site, as in the chart
        w, close = ws[0], float(row["close_s"])
        assert w["open_s"] == 0.0 == float(row["open_s"])
        if close >= 386.0:
            assert w["close_s"] == T_END_S, sid
        else:
            assert abs(w["close_s"] - close) <= w["close_unc_s"] + 2.0, (sid, w, close)


def test_in_process_port_does_not_wait_for_a_site_whose_predicted_window_is_closed():
    """The Monte Carlo's planner port applies the decision node's capability rule: Spain's
    predicted window (the shipped table) closes 350 +- 5 s; a failure at 358 s is outside it, one
    at 352 s inside its uncertainty; a readiness verdict at 356 s that finds Spain reachable
    moves the edge past 358 s."""
    from types import SimpleNamespace

    from sim_vehicle.closed_loop import InProcessPlanner
    from tal_planner.vehicle.sites import get_site
    port = InProcessPlanner(sites=("senegal", "spain"), planner=SimpleNamespace(table=AbortTable.load(DEFAULT_PATH)))
    spain, senegal = get_site("spain"), get_site("senegal")
    assert port.window_closed(spain, 358.0) and not port.window_closed(spain, 352.0)
    assert not port.window_closed(senegal, 386.0)  # open to the end
    port.readiness_verdict["spain"] = (356.0, True)
    assert not port.window_closed(spain, 358.0)
    assert not InProcessPlanner(planner=SimpleNamespace(table=None)).window_closed(spain, 380.0)  # nothing predicted


@pytest.mark.parametrize("edge", [345.3, 350.0, 354.2, 354.99])
def test_bisection_ahead_of_now_finds_the_edge_to_the_tolerance(edge):
    """Predicted reachable at 345 s, not at 355 s; the truth (an oracle here) closes at `edge`.
    The targets are bisection steps inside the bracket ahead of now, and stop once the bracket is
    at most BISECTION_TOL_S wide: the window's close is then within 1 s of the edge, after
    ceil(log2(10 / 2)) = 3 solves."""
    c = SiteCapability("spain", [Point(335.0, True), Point(345.0, True), Point(355.0, False), Point(365.0, False)])
    t_now, asked = 200.0, []
    while (t := c.bisection_target(t_now)) is not None:
        assert t_now < t and 345.0 < t < 355.0 and t not in asked
        asked.append(t)
        c.observe_ahead(t, t < edge)
        assert len(asked) <= 10
    assert len(asked) == 3
    (w,) = windows(c.points())
    assert abs(w["close_s"] - edge) <= w["close_unc_s"] + 1e-9 and 2 * w["close_unc_s"] <= BISECTION_TOL_S
    assert w["close_unc_s"] < 1.0


def test_bisection_never_asks_for_the_past_and_yields_to_readiness():
    """With now inside the bracket only its part ahead is bisected; a readiness verdict (the
    vehicle passing) replaces the bisection's where they overlap, and once every edge ahead is
    known there is nothing to do."""
    c = SiteCapability("spain", [Point(345.0, True), Point(355.0, False)])
    t = c.bisection_target(349.0)
    assert t == pytest.approx(352.0)  # the middle of (349, 355), not of (345, 355)
    c.observe_ahead(t, False)
    c.observe(350.0, True)
    assert [(p.t, p.source) for p in c.points()] == [(345.0, "table"), (350.0, "readiness"), (352.0, "ahead"),
                                                      (355.0, "table")]
    assert c.bisection_target(350.0) is None  # (350, 352): 2 s, at the tolerance
    assert CapabilityTracker(["spain"], {"spain": [Point(345.0, True), Point(355.0, False)]}).bisection_target(
        "spain", 356.0) is None  # the edge is behind


def test_a_whole_flight_after_spain_closed_decides_without_waiting_for_spain():
    """A whole in-process flight (the Monte Carlo's port, readiness every 10 s, the shipped
    table): an engine failure at 358 s, after Spain's window closed (354.5 s offline; the port
    has Spain reachable at its 350 s readiness round and predicted unreachable at 355 s). The
    decision does not wait for Spain's slow infeasibility proof: its time is Senegal's solve,
    the flight goes to Senegal and lands inside the TAEM interface."""
    from sim_vehicle.closed_loop import ClosedLoop, Dispersion, InProcessPlanner
    from tal_planner.onboard.planner import AbortPlanner
    pl = AbortPlanner()
    port = InProcessPlanner(sites=("senegal", "spain"), planner=pl, readiness_period_s=10.0)
    loop = ClosedLoop(pl.veh, port, Dispersion(), latency="measured", replan_period_s=0.0, fly_provisional=True)
    res = loop.run(358.0)
    assert port.readiness_verdict["spain"] == (350.0, True)  # reachable at the last round before the failure
    assert port.window_closed_for == {"spain"} and port.waited_for == {"senegal"}
    first = res.plans[0]
    assert first["site_id"] == "senegal" and first["adopted"]
    spain = next(o for o in port.outcomes if o.site.id == "spain")
    senegal = next(o for o in port.outcomes if o.site.id == "senegal")
    assert spain.status == "infeasible"
    assert first["wall_s"] < sum(a.get("time_s", 0.0) for a in spain.attempts)  # not waited for
    assert first["wall_s"] == pytest.approx(sum(a.get("time_s", 0.0) for a in senegal.attempts), abs=0.5)
    assert res.report["inside"], res.report


def test_surely_open_is_between_the_edges_brackets():
    """SiteCapability.surely_open: inside a window no later than its last reachable verdict and no
    earlier than its first (closed_for is the complement of the window widened by its edges'
    uncertainty; in between, neither holds)."""
    from tal_planner.onboard.capability import Point, SiteCapability
    c = SiteCapability("x", [Point(100.0, False), Point(120.0, True), Point(140.0, True), Point(150.0, False)])
    assert [c.surely_open(t) for t in (105.0, 120.0, 130.0, 140.0, 145.0, 160.0)] == [False, True, True, True,
                                                                                      False, False]
    assert [c.closed_for(t) for t in (105.0, 145.0, 160.0)] == [False, False, True]
    assert not SiteCapability("y", []).surely_open(100.0)  # nothing known: nothing sure
