"""Earth and atmosphere (SPEC §1): inverse-square gravity; the thesis's exponential density,
and for the `earth` planning model the U.S. Standard Atmosphere 1976 (docs/model.md, "The
earth model's atmosphere").

All functions use casadi math: floats in -> float out, SX/MX in -> symbolic out.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["gravity", "altitude", "density", "density_us76", "us76_ln_rho_table", "air_density", "energy",
           "circular_speed", "US76_GRID_M"]

# (lowest, highest, step) [m] of the planner's US76 table: every altitude the plans fly (the
# phase boxes end at 300 km); a cubic B-spline in ln rho, smooth for the NLP's derivatives
US76_GRID_M = (-1000.0, 300e3, 500.0)
_TABLES: dict = {}


def gravity(r, mu):
    """Gravitational acceleration g = mu / r^2 [m/s^2]; r radius from Earth centre [m]."""
    return mu / (r * r)


def altitude(r, Re):
    """Altitude h = r - Re [m] over the spherical Earth."""
    return r - Re


def density(h, rho0, H):
    """Exponential atmosphere rho = rho0 exp(-h/H) [kg/m^3] (Eq. 3.2); h altitude [m]."""
    return rho0 * ca.exp(-h / H)


def us76_ln_rho_table(grid=US76_GRID_M) -> tuple[np.ndarray, np.ndarray]:
    """(h [m], ln rho [kg/m^3]) of the U.S. Standard Atmosphere 1976 on `grid` (lo, hi, step),
    from pyatmos's coesa76 (the 1976 standard and its COESA extension above 86 km); once per
    process and grid."""
    if grid not in _TABLES:
        import os
        import warnings
        # pyatmos's package import downloads Earth-orientation files for its other models
        # unless told not to; the standard atmosphere needs none
        os.environ.setdefault("ENABLE_IERS_LOAD", "false")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from pyatmos import coesa76
            lo, hi, st = grid
            h = np.arange(lo, hi + 0.5 * st, st)
            _TABLES[grid] = (h, np.log(np.asarray(coesa76(h / 1e3).rho, float)))
    return _TABLES[grid]


def _us76_spline():
    if "spline" not in _TABLES:
        h, lr = us76_ln_rho_table()
        _TABLES["spline"] = ca.interpolant("ln_rho_us76", "bspline", [h], lr)
    return _TABLES["spline"]


def _us76_ln_rho_symbolic(h):
    """ln rho of density_us76 as a casadi expression of h: the B-spline on the grid, and beyond
    its ends the end segments' exponential continued (a casadi B-spline reads 0 outside its grid:
    rho = 1 kg/m^3 at 320 km, which an integrator of a guess would meet)."""
    f = _us76_spline()
    hg, lr = us76_ln_rho_table()
    lo, hi = float(hg[0]), float(hg[-1])
    s_lo, s_hi = (lr[1] - lr[0]) / (hg[1] - hg[0]), (lr[-1] - lr[-2]) / (hg[-1] - hg[-2])
    inside = f(ca.fmin(ca.fmax(h, lo), hi))
    return ca.if_else(h < lo, float(lr[0]) + s_lo * (h - lo),
                      ca.if_else(h > hi, float(lr[-1]) + s_hi * (h - hi), inside))


def density_us76(h):
    """U.S. Standard Atmosphere 1976 density [kg/m^3] at altitude h [m]: exp of a cubic
    B-spline through ln rho on US76_GRID_M, exponential beyond its ends (float, numpy array or
    casadi symbol)."""
    if isinstance(h, (ca.SX, ca.MX)):
        return ca.exp(_us76_ln_rho_symbolic(h))
    if "numeric" not in _TABLES:
        x = ca.SX.sym("h")
        _TABLES["numeric"] = ca.Function("rho_us76", [x], [ca.exp(_us76_ln_rho_symbolic(x))])
    f = _TABLES["numeric"]
    if isinstance(h, np.ndarray):
        return np.asarray(f(h.ravel())).reshape(h.shape)
    return float(f(h))


def air_density(h, veh):
    """The planning model's air density [kg/m^3] at altitude h [m]: the thesis's exponential
    (Eq. 3.2) in "thesis", US76 in "earth"."""
    return density_us76(h) if veh.model == "earth" else density(h, veh.rho0, veh.H)


def energy(r, v, mu):
    """Specific mechanical energy e = v^2/2 - mu/r [J/kg] (Eq. 5.1, B.43)."""
    return 0.5 * v * v - mu / r


def circular_speed(r, mu):
    """Circular orbital speed sqrt(mu/r) [m/s]."""
    return ca.sqrt(mu / r)
