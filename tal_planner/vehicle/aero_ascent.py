"""Mated-vehicle (orbiter + ET) aerodynamics during the main-engine burn (Eq. 3.1, App. A.1-A.2).

C = (c1 + c2 M + c3 M^2) + (c4 + c5 M + c6 M^2) sin(alpha) + (c7 + c8 M + c9 M^2) cos(alpha)

alpha [rad] is measured from the velocity to the thrust axis (13 deg from the nose; the fit
includes that bias). M = v / a_sound with a constant a_sound = 372.5 m/s.
The fits are evaluated only inside their data domain (vehicle.toml ``ascent_mach``, Mach
0.6-5.0): outside it the coefficients are held at the domain edge (hypersonic Mach
independence). Unclipped, the quadratic fits give CD 4.5 and CL up to 10 at Mach 20, and an
optimiser sheds energy through that extrapolated drag (SPEC §2 note).
"""
from __future__ import annotations

import casadi as ca

__all__ = ["mach", "fit_mach", "fit", "coefficients"]


def mach(v, a_sound):
    """Mach number M = v / a_sound (constant speed of sound, SPEC §2)."""
    return v / a_sound


def fit_mach(M, veh):
    """Mach number at which the fits are evaluated: M clipped onto the data domain."""
    b = veh.bounds["ascent_mach"]
    return ca.fmin(ca.fmax(M, b.lo), b.hi)


def fit(c, alpha, M):
    """Evaluate the 9-coefficient Eq. 3.1 form for coefficient list c = (c1..c9)."""
    return ((c[0] + c[1] * M + c[2] * M * M)
            + (c[3] + c[4] * M + c[5] * M * M) * ca.sin(alpha)
            + (c[6] + c[7] * M + c[8] * M * M) * ca.cos(alpha))


def coefficients(alpha, M, veh):
    """Ascent (CL, CD) at angle of attack alpha [rad] and flight Mach M (Eq. 3.1, App. A.1-A.2),
    held at the edge of the fits' Mach domain outside it (`fit_mach`)."""
    Mf = fit_mach(M, veh)
    return fit(veh.ascent_cl, alpha, Mf), fit(veh.ascent_cd, alpha, Mf)
