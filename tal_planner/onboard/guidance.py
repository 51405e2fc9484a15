"""Onboard closed-loop entry guidance: a numerical predictor-corrector around the plan.

Between (and without) re-plans the vehicle does not fly the plan's controls open loop. Every
guidance cycle it

1. *estimates* the lift and drag it actually gets: k_L = L_sensed / L_model and
   k_D = D_sensed / D_model (sensed accelerations from the IMU, model = the nominal entry
   aerodynamics and the guidance's atmosphere at the navigated state), low-pass filtered.
   The products absorb entry CL/CD errors and density errors alike (the entry dynamics only see
   rho*CL and rho*CD). The guidance's atmosphere (`GuidanceConfig.atmosphere`) is the planner's
   ("planner": the thesis model's exponential, the earth model's US76) or the U.S. Standard
   Atmosphere 1976 ("us76", pyatmos's COESA 1976 tabulated once): a vehicle carries the standard
   atmosphere, and the ratio of the real air to the exponential changes by 20-50 % between 24
   and 70 km, which a constant factor cannot follow into the prediction of the final dive. The
   factors relative to the planner's model (`kl`, `kd`) are kept too: entry re-plans are
   planned with them;
2. *predicts* the rest of the glide to the h_TAEM crossing with its own small model (`predict`:
   fixed-step RK4 in numpy, vectorised over candidate corrections, rate-limited alpha and bank
   like the vehicle's autopilot) flying the plan's attitude schedule *indexed on specific
   energy* (the Shuttle's choice: a late or early plan lines up with the flight by energy, not
   by clock) plus five corrections p = (bank magnitude offset, terminal alpha offset, signed
   bank offset, terminal bank magnitude offset, alpha offset; the terminal ones fade in linearly below
   h_TAEM + TERMINAL_H, where the plans pull out of their final dive);
3. *corrects* p by damped Gauss-Newton on the predicted miss at the crossing: speed (per
   V_TOL), flight-path angle (per GAMMA_TOL), and longitude/latitude only where they leave the
   inner box (`box_inner` half-widths around the site): the plan ends 5 % inside a box corner,
   the guidance pulls the crossing inwards to keep the margin it needs for what it cannot
   predict, and otherwise spends its authority on the tight speed and flight-path angle.

The commanded attitude (alpha_cmd, sigma_cmd) goes to the autopilot (`autopilot_rates`), which
flies the bounded rates. Guidance runs to the crossing: there is no blind end.

States in ``dynamics.ENTRY_STATES`` order, SI units, radians.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tal_planner.vehicle import dynamics as dyn

__all__ = ["Baseline", "EntryGuidance", "GuidanceConfig", "predict", "autopilot_rates", "sensed_lift_drag"]

NP = 5  # corrections: d|sigma|, d alpha terminal, d sigma (signed), d|sigma| terminal, d alpha
TERMINAL_H = 20_000.0  # m above h_TAEM where the terminal corrections fade in


@dataclass
class GuidanceConfig:
    period_s: float = 5.0          # guidance cycle (sim s)
    period_far_s: float = 30.0     # cycle while more than FAR_S of glide is predicted to be left
    far_s: float = 400.0
    # lon/lat dead zone: no position residual within this many half-widths. 0.1, not 0.5: with a
    # steady TAEM arrival the speed and flight-path angle need little of the authority, and at 0.5
    # the truth-world landings sat on the dead zone's edge (seed 2: median 0.58 half-widths from
    # the centre; 0.06-0.19 at 0.1 in 10 flights, all inside), leaving the tails no room
    box_inner: float = 0.1
    tau_alpha_s: float = 2.0       # autopilot time constants (rate-limited first order)
    tau_sigma_s: float = 1.5
    sigma_max_deg: float = 85.0    # |bank| command limit (inside the 90 deg bound)
    pos_scale_hw: float = 0.25     # lon/lat residual weight: this many half-widths = 1
    iterations: int = 2
    filter_gain: float = 0.5       # aero-factor estimate low-pass gain per cycle
    min_drag: float = 0.3          # m/s^2: estimate the factors only above this model drag
    p_scale: tuple = (math.radians(30.0), math.radians(10.0), math.radians(20.0), math.radians(30.0),
                      math.radians(10.0))
    reg: float = 1e-2              # Levenberg-Marquardt damping (on p / p_scale)
    atmosphere: str = "planner"    # the predictor's atmosphere: "planner" (exponential) | "us76"

    def __post_init__(self):
        if self.atmosphere not in ATMOSPHERES:
            raise ValueError(f"guidance atmosphere {self.atmosphere!r}: one of {ATMOSPHERES}")


ATMOSPHERES = ("planner", "us76")
_US76_GRID = (-1000.0, 150e3, 250.0)  # m: the glide's altitudes (entry interface ~120 km)


def _us76_ln_rho():
    """(h grid [m], ln rho [kg/m^3]) of the U.S. Standard Atmosphere 1976 on the guidance's grid
    (vehicle.environment's table: one source of the standard for planner and guidance)."""
    from tal_planner.vehicle.environment import us76_ln_rho_table
    return us76_ln_rho_table(_US76_GRID)


def _us76(veh, cfg) -> bool:
    """US76 air: asked for, or the planner's own air (the earth planning model flies US76)."""
    return (cfg is not None and cfg.atmosphere == "us76") or getattr(veh, "model", None) == "earth"


def density(veh, h, cfg: GuidanceConfig | None = None):
    """The guidance's air density [kg/m^3] at altitude(s) h [m] (numpy); cfg None: the
    planner's air (exponential in the thesis model, US76 in the earth model)."""
    if _symbolic(h):  # tracing the compiled predictor (guidance_compiled)
        if _us76(veh, cfg):
            return _gc().density_us76(h, *_us76_ln_rho())
        return veh.rho0 * np.exp(-h / veh.H)
    if _us76(veh, cfg):
        hg, lr = _us76_ln_rho()
        return np.exp(np.interp(h, hg, lr))
    return veh.rho0 * np.exp(-np.asarray(h, float) / veh.H)


def _symbolic(a):
    """An object array: casadi SX scalars, the compiled predictor being traced."""
    return isinstance(a, np.ndarray) and a.dtype == object


def _gc():
    from tal_planner.onboard import guidance_compiled
    return guidance_compiled


def _clip(a, lo, hi):
    if _symbolic(a):
        return _gc().clip(a, lo, hi)
    return np.minimum(np.maximum(a, lo), hi)  # np.clip costs ~5x more on small arrays


def _ge(a, b):
    return np.greater_equal(a, b, dtype=object) if _symbolic(a) else a >= b


def _where(c, a, b):
    return _gc().where(c, a, b) if _symbolic(c) else np.where(c, a, b)


def _max(a, b):
    return max(a, b) if isinstance(b, (float, int)) else _gc().fmax(a, b)


def autopilot_rates(veh, x, alpha_cmd, sigma_cmd, cfg: GuidanceConfig, tau_min: float = 0.0):
    """Entry controls (w2, w3) [rad/s] that fly alpha and bank to their commands: first order
    with time constants tau (at least tau_min), saturated at the rate bounds. x: (..., 9)."""
    b = veh.bounds
    w2 = _clip((alpha_cmd - x[..., 7]) / _max(cfg.tau_alpha_s, tau_min), b["w2"].lo, b["w2"].hi)
    w3 = _clip((sigma_cmd - x[..., 8]) / _max(cfg.tau_sigma_s, tau_min), b["w3"].lo, b["w3"].hi)
    return w2, w3


def _entry_model(veh, x, w2, w3, kl, kd, cfg: GuidanceConfig | None = None):
    """Entry rates of states x (P, 9) on numpy arrays (an implementation independent of
    dynamics.py: same equations, SPEC §2 Eq. 3.21, written out again; in the "earth" planning
    model (veh.omega != 0) with the Coriolis and centripetal terms of the Earth-relative state,
    eom.point_mass_rates)."""
    r, phi, v, gam, chi, m, al, sg = (x[:, i] for i in (0, 2, 3, 4, 5, 6, 7, 8))
    g = veh.mu / (r * r)
    rho = density(veh, r - veh.Re, cfg)
    cl0, cl1 = veh.entry_cl
    cd0, cd1, cd2 = veh.entry_cd
    qs = 0.5 * rho * v * v * veh.S / m
    L = kl * qs * (cl0 + cl1 * al)
    D = kd * qs * (cd0 + cd1 * al + cd2 * al * al)
    cg, sgm = np.cos(gam), np.sin(gam)
    out = np.empty_like(x)
    out[:, 0] = v * sgm
    out[:, 1] = v * cg * np.cos(chi) / (r * np.cos(phi))
    out[:, 2] = v * cg * np.sin(chi) / r
    out[:, 3] = -D - g * sgm
    out[:, 4] = L * np.cos(sg) / v - (g / v - v / r) * cg
    out[:, 5] = L * np.sin(sg) / (v * cg) - v / r * cg * np.cos(chi) * np.tan(phi)
    om = getattr(veh, "omega", 0.0)
    if om:
        sp, cp, sc, cc = np.sin(phi), np.cos(phi), np.sin(chi), np.cos(chi)
        w2r = om * om * r
        out[:, 3] += w2r * cp * (sgm * cp - cg * sp * sc)
        out[:, 4] += 2.0 * om * cp * cc + w2r / v * cp * (cg * cp + sgm * sp * sc)
        out[:, 5] += 2.0 * om * (sgm / cg * cp * sc - sp) - w2r / (v * cg) * sp * cp * cc
    out[:, 6] = 0.0
    out[:, 7] = w2
    out[:, 8] = w3
    return out


def sensed_lift_drag(veh, x, kl=1.0, kd=1.0):
    """(L, D) accelerations [m/s^2] of the nominal model at entry state x, times kl, kd."""
    a = dyn.entry_aero(dict(zip(dyn.ENTRY_STATES, (float(v) for v in x))), veh)
    return kl * float(a["L"]), kd * float(a["D"])


class Baseline:
    """The plan's entry attitude schedule (alpha, bank) indexed on specific energy, and its
    final point. Built from an entry PhaseSolution (a full plan's or an entry re-plan's)."""

    def __init__(self, veh, ps, samples_per_segment: int = 12):
        ts = []
        for a, b in ps.segment_bounds():
            ts.append(np.linspace(a, b, samples_per_segment, endpoint=False))
        ts.append([ps.tf])
        t = np.concatenate(ts)
        x = ps.interpolate(t)[0]
        e = 0.5 * x[:, 3] ** 2 - veh.mu / x[:, 0]
        order = np.argsort(e)  # np.interp needs increasing abscissae (glide energy falls)
        self.e = e[order]
        self.alpha = x[order, 7]
        self.sigma = x[order, 8]
        self.final = np.asarray(ps.x[-1], float)
        self.t0, self.tf = float(ps.t0), float(ps.tf)

    def at(self, e):
        """(alpha, sigma) of the schedule at energy e (held beyond its ends)."""
        return np.interp(e, self.e, self.alpha), np.interp(e, self.e, self.sigma)

    def table(self):
        """The schedule as the compiled predictor's input (guidance_compiled.pack_baseline, made
        once), or None where it cannot be tabled (energies not strictly increasing)."""
        if not hasattr(self, "_table"):
            gc = _gc()
            self._table = gc.pack_baseline(self, gc.table_size(self.e.size))
        return self._table


def commands(veh, base: Baseline, x, p, cfg: GuidanceConfig):
    """(alpha_cmd, sigma_cmd) for states x (P, 9) and corrections p (P, NP)."""
    e = 0.5 * x[:, 3] ** 2 - veh.mu / x[:, 0]
    ab, sb = base.at(e)
    b = veh.bounds
    h = x[:, 0] - veh.Re
    w_term = _clip((veh.taem_h + TERMINAL_H - h) / TERMINAL_H, 0.0, 1.0)
    a_cmd = _clip(ab + p[:, 4] + w_term * p[:, 1], b["alpha_entry"].lo, b["alpha_entry"].hi)
    smax = math.radians(cfg.sigma_max_deg)
    sgn = _where(_ge(sb, 0.0), 1.0, -1.0)
    mag = _clip(np.abs(sb) + p[:, 0] + w_term * p[:, 3], 0.0, smax)
    s_cmd = _clip(sgn * mag + p[:, 2], -smax, smax)
    return a_cmd, s_cmd


def _stage_rates(veh, base, x, p, kl, kd, cfg: GuidanceConfig, tau_min):
    """The predictor's rates of states x (P, 9) flying corrections p: the commands, the autopilot
    (no faster than tau_min) and the entry model."""
    a, s = commands(veh, base, x, p, cfg)
    w2, w3 = autopilot_rates(veh, x, a, s, cfg, tau_min=tau_min)
    return _entry_model(veh, x, w2, w3, kl, kd, cfg)


def _rk4(f, x, step):
    """One classic RK4 step of x' = f(x, step)."""
    k1 = f(x, step)
    k2 = f(x + 0.5 * step * k1, step)
    k3 = f(x + 0.5 * step * k2, step)
    k4 = f(x + step * k3, step)
    return x + step / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


PREDICTOR = "auto"  # "auto": compiled steps where a C compiler is there | "numpy" | "compiled"


def compiled_stepper(veh, cfg: GuidanceConfig, P: int, n: int):
    """The compiled RK4 step of this predictor for P candidates and an n-knot baseline table
    (guidance_compiled.stepper: built and compiled on first use), or None."""
    return _gc().stepper(veh, cfg, P, n, (_stage_rates, _rk4, NP))


def _compiled_stepper(veh, base: Baseline, p, kl, kd, cfg: GuidanceConfig, backend: str):
    """The compiled step (guidance_compiled) prepared for this prediction, or None (numpy)."""
    if backend == "numpy":
        return None
    gc = _gc()
    table = base.table() if isinstance(base, Baseline) and gc.available() else None
    st = compiled_stepper(veh, cfg, p.shape[0], table[0].size) if table is not None else None
    if st is None:
        if backend == "compiled":
            raise RuntimeError("compiled predictor unavailable (no C compiler, or a baseline it cannot table)")
        return None
    st.prepare(p, kl, kd, table)
    return st


def predict(veh, base: Baseline, x0, p, kl, kd, cfg: GuidanceConfig, t_max: float = 3000.0, dt: float | None = None,
            backend: str | None = None):
    """Predicted states at the h_TAEM crossing, (P, 9), and the time to it (P,), flying
    corrections p (P, NP) from x0 with aero factors kl, kd (fixed-step RK4, linear
    interpolation at the crossing). A prediction that does not cross within t_max keeps its
    last state (time = inf). backend: "numpy", "compiled" (guidance_compiled: the same step as
    generated C) or "auto" (compiled where possible); default the module's PREDICTOR."""
    p = np.atleast_2d(p)
    P = p.shape[0]
    x = np.repeat(np.asarray(x0, float)[None, :], P, axis=0)
    h_t = veh.Re + veh.taem_h
    out = np.full_like(x, np.nan)
    tgo = np.full(P, np.inf)
    alive = np.ones(P, bool)
    t = 0.0

    compiled = _compiled_stepper(veh, base, p, float(kl), float(kd), cfg, backend or PREDICTOR)

    def f(xx, step):
        # the attitude loop no faster than the step can follow (RK4 stays stable)
        return _stage_rates(veh, base, xx, p, kl, kd, cfg, 0.75 * step)

    while alive.any() and t < t_max:
        h = x[0, 0] - veh.Re
        step = dt or (2.0 if h < veh.taem_h + TERMINAL_H else 4.0 if h < veh.taem_h + 2 * TERMINAL_H else 8.0)
        xn = compiled(x, step) if compiled is not None else _rk4(f, x, step)
        hit = alive & (xn[:, 0] <= h_t)
        if hit.any():
            s = (x[hit, 0] - h_t) / (x[hit, 0] - xn[hit, 0])
            out[hit] = x[hit] + s[:, None] * (xn[hit] - x[hit])
            tgo[hit] = t + s * step
            alive &= ~hit
        x = xn
        t += step
        if np.any(x[:, 3] < 50.0):  # a prediction that stalls is not crossing usefully
            break
    out[alive] = x[alive]
    return out, tgo


@dataclass
class EntryGuidance:
    """Closed-loop entry guidance state: the baseline (plan), the aim point, the aero-factor
    estimates and the current corrections. `update(t, x, sensed)` returns (alpha_cmd, sigma_cmd)."""

    veh: object
    site: object
    cfg: GuidanceConfig = field(default_factory=GuidanceConfig)
    base: Baseline | None = None
    p: np.ndarray = field(default_factory=lambda: np.zeros(NP))
    kl: float = 1.0                # lift and drag factors against the planner's model (re-plans)
    kd: float = 1.0
    kl_g: float = 1.0              # ... against the guidance's own model (its predictor)
    kd_g: float = 1.0
    t_next: float = -np.inf
    tgo: float = np.inf
    last_pred: np.ndarray | None = None
    log: list = field(default_factory=list)
    offers: list = field(default_factory=list)  # re-plans offered: adopted?, predicted costs

    def set_plan(self, entry_phase):
        """Adopt a (new) plan's entry phase as the baseline; the corrections start from zero
        (the new plan already accounts for where the vehicle is)."""
        self.base = Baseline(self.veh, entry_phase)
        self.p = np.zeros(NP)
        self.t_next = -np.inf

    def residual(self, xc, tgo):
        """Weighted miss at predicted crossings xc (P, 9) -> (P, 4): speed per V_TOL, flight-path
        angle per GAMMA_TOL (the tight ones), and longitude/latitude only beyond `box_inner`
        half-widths from the site (a dead zone: anywhere in the inner box is as good), per
        pos_scale_hw."""
        from tal_planner.onboard import taem
        e = self.veh.taem_box_half_width
        inner = self.cfg.box_inner

        def pos(d):
            d = d / e
            return np.sign(d) * np.maximum(np.abs(d) - inner, 0.0) / self.cfg.pos_scale_hw
        r = np.stack([(xc[:, 3] - self.veh.taem_v) / taem.V_TOL,
                      (xc[:, 4] - self.veh.taem_gamma) / taem.GAMMA_TOL,
                      pos(xc[:, 1] - self.site.lon), pos(xc[:, 2] - self.site.lat)], axis=1)
        r[~np.isfinite(tgo)] *= 10.0  # no crossing: push hard (the altitude residual is implicit)
        return r

    def estimate(self, x, sensed):
        """Update kl, kd from sensed (L, D) accelerations at state x."""
        if sensed is None:
            return
        L0, D0 = sensed_lift_drag(self.veh, x)
        if D0 < self.cfg.min_drag:
            return
        g = self.cfg.filter_gain
        self.kl += g * (sensed[0] / L0 - self.kl)
        self.kd += g * (sensed[1] / D0 - self.kd)
        if self.cfg.atmosphere == "planner":
            self.kl_g, self.kd_g = self.kl, self.kd
        else:
            h = float(x[0] - self.veh.Re)
            q = float(density(self.veh, h, self.cfg)) / float(density(self.veh, h))  # guidance / planner air
            self.kl_g += g * (sensed[0] / (L0 * q) - self.kl_g)
            self.kd_g += g * (sensed[1] / (D0 * q) - self.kd_g)

    def _gauss_newton(self, base, p, x, iterations):
        """Damped Gauss-Newton on corrections p for baseline `base` from state x (finite-
        difference Jacobian, all candidates in one batch). Returns (p, residual of the last
        prediction, its crossing state, its time to go)."""
        cfg = self.cfg
        sc = np.asarray(cfg.p_scale)
        p = np.array(p, float)
        for _ in range(iterations):
            dp = 0.02 * sc
            P = np.vstack([p] + [p + np.eye(NP)[i] * dp[i] for i in range(NP)])
            xc, tgo = predict(self.veh, base, x, P, self.kl_g, self.kd_g, cfg)
            r = self.residual(xc, tgo)
            J = ((r[1:] - r[0]) / dp[:, None]).T * sc  # d r / d(p/sc)
            A = J.T @ J + cfg.reg * np.eye(NP) * max(1.0, np.trace(J.T @ J) / NP)
            step = -np.linalg.solve(A, J.T @ r[0]) * sc
            step = np.clip(step, -0.3 * sc, 0.3 * sc)  # trust region per iteration
            r_prev, xc_prev, tgo_prev = r[0], xc[0], float(tgo[0])
            p = np.clip(p + step, -2.0 * sc, 2.0 * sc)
            if np.max(np.abs(r[0])) < 0.3:  # converged well inside the tolerances
                break
        return p, r_prev, xc_prev, tgo_prev

    def correct(self, x):
        """One guidance cycle's correction of self.p (far out one iteration a cycle: the cycles
        iterate; near the end cfg.iterations)."""
        it = self.cfg.iterations if self.tgo < self.cfg.far_s else 1
        self.p, r, self.last_pred, self.tgo = self._gauss_newton(self.base, self.p, x, it)
        return r

    def offer_plan(self, entry_phase, x) -> bool:
        """A new plan (e.g. an entry re-plan) arrives at state x: adopt it as the baseline only
        if, corrected for the aerodynamics the vehicle measures, it is predicted to miss less
        than the current baseline with its current corrections (a plan made for the nominal
        model can be worse than the corrected old one, most of all late in the glide). Returns
        whether it was adopted."""
        x = np.asarray(x, float)
        cand = Baseline(self.veh, entry_phase)
        it = self.cfg.iterations + 1
        p_new, r_new, xc_new, tgo_new = self._gauss_newton(cand, np.zeros(NP), x, it)
        xc_now, tgo_now = predict(self.veh, self.base, x, self.p[None, :], self.kl_g, self.kd_g, self.cfg)
        r_now = self.residual(xc_now, tgo_now)[0]
        xc_chk, tgo_chk = predict(self.veh, cand, x, p_new[None, :], self.kl_g, self.kd_g, self.cfg)
        r_chk = self.residual(xc_chk, tgo_chk)[0]
        better = float(r_chk @ r_chk) < float(r_now @ r_now)
        self.offers.append({"adopted": better, "cost_new": float(r_chk @ r_chk), "cost_now": float(r_now @ r_now)})
        if better:
            self.base, self.p, self.last_pred, self.tgo = cand, p_new, xc_chk[0], float(tgo_chk[0])
            self.t_next = -np.inf
        return better

    def needs_replan(self, authority: float = 0.5) -> bool:
        """Is the guidance running out of room? True when a correction has used at least
        `authority` of its limit (2 p_scale, _gauss_newton's clip) or the last prediction misses a
        tolerance (a residual component beyond 1: speed, flight-path angle, or the position
        outside the dead zone). Before the first cycle: True."""
        if not self.log:
            return True
        used = float(np.max(np.abs(self.p) / (2.0 * np.asarray(self.cfg.p_scale))))
        res = np.asarray(self.log[-1]["res"], float)
        return used >= authority or not bool(np.all(np.isfinite(res))) or float(np.max(np.abs(res))) > 1.0

    def update(self, t, x, sensed=None):
        """Guidance cycle at time t from state x; returns (alpha_cmd, sigma_cmd) [rad]."""
        x = np.asarray(x, float)
        if t >= self.t_next:
            self.estimate(x, sensed)
            r = self.correct(x)
            per = self.cfg.period_far_s if self.tgo > self.cfg.far_s else self.cfg.period_s
            self.t_next = t + per
            self.log.append({"t": float(t), "p": self.p.copy(), "kl": self.kl, "kd": self.kd,
                             "kl_g": self.kl_g, "kd_g": self.kd_g,
                             "tgo": self.tgo, "res": np.asarray(r).copy()})
        a, s = commands(self.veh, self.base, x[None, :], self.p[None, :], self.cfg)
        return float(a[0]), float(s[0])
