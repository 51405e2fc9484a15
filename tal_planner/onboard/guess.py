"""Automatic initial guess for the abort NLP, from the failure state and the site only.

No per-case tuning: the three phases are flown by simple feedback laws through the same
equations of motion (`integrate.integrate_phase`), so the guess is dynamically consistent:
  ascent  full ME and OMS thrust for most of the ME propellant; the normal acceleration
          (thrust angle beta and bank sigma) tracks a flight-path angle falling to ~1° and a
          heading toward the site;
  oms     full OMS thrust until ~88 % of the load is burned, pitched to hold a small climb,
          yawed toward the site;
  entry   alpha scheduled on speed (40° hypersonic to 15° near TAEM), bank toward the site
          with a magnitude found by bisection so that the glide ends at the site's range.
The bisection's end points give the reachable range of this family of trajectories
(reported in GuessInfo).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tal_planner.vehicle import dynamics as dyn
from tal_planner.vehicle.geometry import central_angle, heading_to, wrap_pi
from tal_planner.onboard.integrate import integrate_phase
from tal_planner.ocp.transcription import Guess
from tal_planner.vehicle import environment as env

ALPHA_ENTRY_SCHEDULE = ((762.0, 2500.0, 4500.0), tuple(math.radians(a) for a in (15.0, 30.0, 40.0)))


def _clamp(v, lo, hi):
    return lo if v < lo else hi if v > hi else v


def _alpha_cmd(v):
    """Entry alpha schedule on speed [rad] (piecewise linear, held beyond the ends)."""
    vs, al = ALPHA_ENTRY_SCHEDULE
    if v <= vs[0]:
        return al[0]
    for k in range(1, len(vs)):
        if v <= vs[k]:
            return al[k - 1] + (al[k] - al[k - 1]) * (v - vs[k - 1]) / (vs[k] - vs[k - 1])
    return al[-1]


@dataclass
class GuessInfo:
    """Diagnostics of the guess: main-engine cut-off speed chosen [m/s], range left to the
    site at the end of the guessed entry [km] (positive: short of the site), and the range
    errors of the longest and the shortest trajectories of this family."""

    v_cutoff: float
    range_error_km: float
    range_error_longest_km: float
    range_error_shortest_km: float
    t_ascent: float
    t_oms: float
    t_entry: float


ENTRY_BANK = math.radians(45.0)  # guessed entry bank magnitude: authority left both ways
H_TARGET = 115e3  # guessed main-engine cut-off altitude [m]
# Downrange miss at which the cut-off-speed bisection stops [m]. 300 km instead of 100 km: over
# the ten thesis cases the same plans (costs) and IPOPT iterations (sum 1439 vs 1428) with 29 %
# less guess time (fewer feedback-law flights); 1000 km changed the 75 % -> Senegal optimum.
RANGE_TOL = 300e3


def _range_left(veh, start, arcs, site):
    """Downrange still to go [m]: great-circle distance start -> site minus the ground-track
    length flown (sum over the arcs' samples; monotonic in energy, no wrap-around), so
    + means short of the site and - past it."""
    flown = 0.0
    for arc in arcs:
        lon, lat = arc.x[:, 1], arc.x[:, 2]
        flown += float(np.sum(central_angle(lon[:-1], lat[:-1], lon[1:], lat[1:])))
    return (central_angle(start[0], start[1], site.lon, site.lat) - flown) * veh.Re


def _normal_steering(veh, x, gamma_ref, chi_ref, L, T, m, beta_lim, tau=30.0):
    """Bank and thrust angle whose normal acceleration tracks gamma_ref, then chi_ref.

    The vertical channel has priority: the turn toward the site only uses what is left of
    the normal acceleration available (lift + thrust at the thrust-angle limit), at most half."""
    r, v, gamma, chi = x[0], x[3], x[4], x[5]
    g = env.gravity(r, veh.mu)
    avail = abs(L) + T * math.sin(max(abs(beta_lim[0]), abs(beta_lim[1]))) / m
    a_gam = float(_clamp(v * (gamma_ref - gamma) / tau + (g - v * v / r) * math.cos(gamma), -avail, avail))
    a_chi_max = min(math.sqrt(max(avail ** 2 - a_gam ** 2, 0.0)), 0.5 * avail)
    a_chi = float(_clamp(v * math.cos(gamma) * wrap_pi(chi_ref - chi) / (2 * tau), -a_chi_max, a_chi_max))
    # continuous in the commands (a bank flipping +-90° as a_gam crosses 0 made the ascent
    # integration crawl: 4.4 s at 75 % -> Spain): bank from the turn over max(a_gam, 0.5 m/s^2),
    # normal acceleration = the command projected on that direction
    sigma = float(_clamp(math.atan(a_chi / max(a_gam, 0.5)), -1.4, 1.4))
    n = a_gam * math.cos(sigma) + a_chi * math.sin(sigma)
    beta = float(_clamp(math.asin(_clamp((n - L) * m / T, -1, 1)), *beta_lim))
    return sigma, beta


def _ascent_arc(veh, state, site):
    """Ascent flown to 98 % ME depletion at full throttle and full OMS; cut later at v_cutoff."""
    b = veh.bounds
    t0 = float(state.get("t0", 0.0))
    T1 = veh.T1_bounds.hi
    T2 = veh.T2_bounds.hi
    mdot1 = T1 / (veh.me_isp * veh.g0)
    beta_lim = (b["beta"].lo, b["beta"].hi)

    def law(t, x):
        # climb angle from an altitude-rate command: up to H_TARGET, then level
        hdot = float(_clamp((H_TARGET - (x[0] - veh.Re)) / 60.0, -200.0, 1500.0))
        gref = math.atan2(hdot, x[3])
        xd = dict(zip(dyn.ASCENT_STATES, x))
        t2 = T2 if x[7] > 0 else 0.0
        sigma, beta = _normal_steering(veh, x, gref, heading_to(x[1], x[2], site.lon, site.lat),
                                       dyn.ascent_aero(xd, veh)["L"], T1 + t2, dyn.ascent_mass(xd, veh), beta_lim)
        return np.array([T1, t2, 0.0, sigma, beta])

    x0 = np.array([state[s] for s in ("r", "theta", "phi", "v", "gamma", "chi", "m1", "m2")] + [0.0])
    t1 = min(0.98 * state["m1"] / mdot1, b["duration_ascent"].hi)
    guard = {"too_low": lambda t, x: x[0] - veh.Re - 30e3}  # dived into dense air: stop there
    return integrate_phase(veh, "ascent", x0, t0, t0 + t1, law, events=guard, rtol=1e-6, atol=1e-8,
                           max_step=5.0)


def _cut(arc, v_cutoff):
    """Prefix of the ascent arc up to the first sample at or above v_cutoff (at least 2 points)."""
    above = np.flatnonzero(arc.x[:, 3] >= v_cutoff)
    k = max(int(above[0]) if above.size else len(arc.t) - 1, 1)
    return type(arc)(arc.phase, arc.t[:k + 1], arc.x[:k + 1], arc.u[:k + 1])


def _entry_arc(veh, xe0, t0, site, bank):
    """Glide from entry state xe0 (ENTRY_STATES) at t0: alpha on the speed schedule, bank of
    magnitude `bank` toward the site (rates within their bounds), until TAEM altitude or speed."""
    b = veh.bounds
    w2_lo, w2_hi = b["w2"]
    w3_lo, w3_hi = b["w3"]

    def entry_law(t, x):
        s_cmd = bank * math.tanh(wrap_pi(heading_to(x[1], x[2], site.lon, site.lat) - x[5]) / 0.05)
        w2 = _clamp((_alpha_cmd(x[3]) - x[7]) / 10.0, w2_lo, w2_hi)
        w3 = _clamp((s_cmd - x[8]) / 5.0, w3_lo, w3_hi)
        return (w2, w3)

    events = {"taem_altitude": lambda t, x: x[0] - veh.Re - veh.taem_h,
              "taem_speed": lambda t, x: x[3] - veh.taem_v,
              "too_steep": lambda t, x: x[4] + math.radians(80.0)}  # keeps 1/cos(gamma) finite
    return integrate_phase(veh, "entry", xe0, t0, t0 + b["duration_entry"].hi, entry_law, events=events,
                           rtol=1e-6, atol=1e-8, max_step=15.0)


def _oms_and_entry(veh, asc, site, bank, start, oms_down=False):
    """OMS burn then entry glide from the end of an ascent arc; returns (oms, entry, range error)."""
    b = veh.bounds
    T2 = veh.T2_bounds.hi
    mdot2 = T2 / (veh.oms_isp * veh.g0)
    xa = asc.final
    m_sep = float(dyn.separation_mass(dict(zip(dyn.ASCENT_STATES, xa)), veh))
    oms_left = m_sep - veh.orbiter_inert_mass
    t2 = float(_clamp((oms_left - 0.12 * veh.oms_load) / mdot2, 1.0, b["duration_oms"].hi))
    if xa[0] - veh.Re < veh.phase2_h_min:  # below the phase-2 floor already: (almost) no phase 2
        t2 = 1.0

    def oms_law(t, x):
        zeta = float(_clamp(wrap_pi(heading_to(x[1], x[2], site.lon, site.lat) - x[5]), -0.5, 0.5))
        psi = -1.2 if oms_down else float(_clamp(-3.0 * (x[4] - math.radians(0.5)), -0.8, 0.8))
        return np.array([T2, zeta, psi])

    ta = asc.t[-1]
    floor = {"h_min": lambda t, x: x[0] - veh.Re - veh.phase2_h_min}  # Eq. 4.1 floor ends the burn
    oms = integrate_phase(veh, "oms", np.concatenate([xa[:6], [m_sep]]), ta, ta + t2, oms_law,
                          events=floor, rtol=1e-6, atol=1e-8, max_step=10.0)
    xo, tb = oms.final, oms.t[-1]

    xe0 = np.concatenate([xo, [_alpha_cmd(xo[3]), 0.0]])
    ent = _entry_arc(veh, xe0, tb, site, bank)
    # still flying after the longest entry allowed (skipping or orbiting): an overshoot
    err = _range_left(veh, start, (asc, oms, ent), site) if ent.event else -math.pi * veh.Re
    return oms, ent, err


def _bisect(fly, range_left, lo, hi, tol, raise_when_short, n=12):
    """Bisection on one knob of a guessed flight: fly(x) -> result, range_left(result) [m]
    (+ short of the site). Stops within tol or after n halvings; returns (result, x)."""
    for _ in range(n):
        x = 0.5 * (lo + hi)
        res = fly(x)
        left = range_left(res)
        if abs(left) < tol:
            break
        lo, hi = (x, hi) if (left > 0) == raise_when_short else (lo, x)
    return res, x


def entry_guess(veh, state: dict, site) -> tuple[Guess, GuessInfo]:
    """Guess for the entry-only re-plan from a gliding state {t0, r, theta, phi, v, gamma, chi,
    m, alpha, sigma}: bisection on the bank magnitude so the glide ends at the site's range."""
    start = (state["theta"], state["phi"])
    t0 = float(state.get("t0", 0.0))
    xe0 = np.array([state[s] for s in dyn.ENTRY_STATES], dtype=float)

    def fly(bank):
        arc = _entry_arc(veh, xe0, t0, site, bank)
        return arc, (_range_left(veh, start, (arc,), site) if arc.event else -math.pi * veh.Re)

    lo, hi = 0.0, 0.95 * veh.bounds["sigma_entry"].hi
    longest, shortest = fly(lo), fly(hi)
    if longest[1] >= 0:
        best = longest
    elif shortest[1] <= 0:
        best = shortest
    else:  # more bank, shorter glide: lower the bank when short
        best, _ = _bisect(fly, lambda res: res[1], lo, hi, 20e3, raise_when_short=False)
    arc, err = best
    guess = Guess.from_arrays({"entry": (arc.t, arc.x, arc.u)})
    return guess, GuessInfo(float("nan"), err / 1e3, longest[1] / 1e3, shortest[1] / 1e3, 0.0, 0.0,
                            arc.t[-1] - arc.t[0])


def abort_guess(veh, state: dict, site) -> tuple[Guess, GuessInfo]:
    """Guess for the three phases from `state` {t0, r, theta, phi, v, gamma, chi, m1, m2} (SI).

    Bisection on the main-engine cut-off speed so that the guessed glide (bank 45° toward
    the site) ends at the site's range."""
    start = (state["theta"], state["phi"])
    asc_full = _ascent_arc(veh, state, site)
    v_lo, v_hi = float(asc_full.x[0, 3]), float(asc_full.x[:, 3].max())

    def fly(v_cut):
        asc = _cut(asc_full, v_cut)
        return (asc,) + _oms_and_entry(veh, asc, site, ENTRY_BANK, start)

    longest, shortest = fly(v_hi), fly(v_lo)
    if longest[3] >= 0:
        best, v_cut = longest, v_hi
    elif shortest[3] <= 0:  # overshoots even with the earliest cut-off: OMS thrust down, bank harder
        best, v_cut = shortest, v_lo
        asc = _cut(asc_full, v_lo)
        for bank in np.radians([45.0, 60.0, 75.0, 85.0]):
            cand = (asc,) + _oms_and_entry(veh, asc, site, float(bank), start, oms_down=True)
            best = cand
            if cand[3] >= 0:
                break
    else:  # later cut-off, longer glide: raise it when short
        best, v_cut = _bisect(fly, lambda res: res[3], v_lo, v_hi, RANGE_TOL, raise_when_short=True)
    asc, oms, ent, err = best
    guess = Guess.from_arrays({
        "ascent": (asc.t, asc.x, asc.u),
        "oms": (oms.t, oms.x, oms.u),
        "entry": (ent.t, ent.x, ent.u),
    })
    info = GuessInfo(v_cut, err / 1e3, longest[3] / 1e3, shortest[3] / 1e3,
                     asc.t[-1] - asc.t[0], oms.t[-1] - oms.t[0], ent.t[-1] - ent.t[0])
    return guess, info
