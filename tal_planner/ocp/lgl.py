"""Legendre–Gauss–Lobatto (LGL) nodes, quadrature weights, differentiation matrix and
barycentric Lagrange interpolation (SPEC §5). All quantities live on tau in [-1, 1].
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


def _legendre_table(N: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """P_N(x) and P_{N-1}(x) by the three-term recurrence."""
    p_prev, p = np.ones_like(x), x.copy()
    if N == 0:
        return p_prev, np.zeros_like(x)
    for n in range(2, N + 1):
        p_prev, p = p, ((2 * n - 1) * x * p - (n - 1) * p_prev) / n
    return p, p_prev


def legendre(N: int, x) -> np.ndarray:
    """Legendre polynomial P_N evaluated at x."""
    return _legendre_table(N, np.asarray(x, dtype=float))[0]


@lru_cache(maxsize=None)
def _nodes(N: int) -> np.ndarray:
    if N < 1:
        raise ValueError("LGL needs N >= 1")
    # Newton iteration for the zeros of (1 - x^2) P_N'(x) (the classic `lglnodes` update),
    # started from Chebyshev–Gauss–Lobatto points.
    x = -np.cos(np.pi * np.arange(N + 1) / N)
    for _ in range(100):
        p, q = _legendre_table(N, x)
        x_old = x
        x = x_old - (x * p - q) / ((N + 1) * p)
        if np.max(np.abs(x - x_old)) < 1e-15:
            break
    x[0], x[-1] = -1.0, 1.0
    x.setflags(write=False)
    return x


def lgl_nodes(N: int) -> np.ndarray:
    """N+1 LGL nodes on [-1, 1], ascending: -1, roots of P_N', 1."""
    return _nodes(N).copy()


def lgl_weights(N: int) -> np.ndarray:
    """LGL quadrature weights w_k = 2 / (N (N+1) P_N(tau_k)^2); exact to degree 2N-1."""
    return _weights(N).copy()


@lru_cache(maxsize=None)
def _weights(N: int) -> np.ndarray:
    tau = _nodes(N)
    w = 2.0 / (N * (N + 1) * legendre(N, tau) ** 2)
    w.setflags(write=False)
    return w


def lgl_diff_matrix(N: int) -> np.ndarray:
    """(N+1)x(N+1) LGL differentiation matrix (SPEC §5): (D @ x)_k = dx/dtau at tau_k."""
    return _diff(N).copy()


@lru_cache(maxsize=None)
def _diff(N: int) -> np.ndarray:
    tau = _nodes(N)
    p = legendre(N, tau)
    with np.errstate(divide="ignore"):
        D = (p[:, None] / p[None, :]) / (tau[:, None] - tau[None, :])
    np.fill_diagonal(D, 0.0)
    D[0, 0] = -N * (N + 1) / 4.0
    D[N, N] = N * (N + 1) / 4.0
    D.setflags(write=False)
    return D


def lgl_integration_matrix(N: int) -> np.ndarray:
    """(N+1)x(N+1) matrix A with A_kj = integral of the j-th Lagrange basis from -1 to tau_k.

    (A @ f)_k = integral_{-1}^{tau_k} p(s) ds for the interpolant p of f (exact for degree <= N);
    the last row equals the quadrature weights. Used by the integral (Lobatto IIIA) defects.
    """
    return _integration(N).copy()


@lru_cache(maxsize=None)
def _integration(N: int) -> np.ndarray:
    # cached: a transcription asks for it once per segment (30 times for a 3 x 10-segment
    # problem: 23 ms of a 58 ms graph build, measured)
    tau = _nodes(N)
    V = np.column_stack([legendre(m, tau) for m in range(N + 1)])  # V_km = P_m(tau_k)
    C = np.linalg.solve(V, np.eye(N + 1))  # Lagrange basis in Legendre coefficients
    # antiderivative of P_m vanishing at -1: (P_{m+1} - P_{m-1}) / (2m + 1); tau + 1 for m = 0
    Q = np.column_stack([tau + 1.0] + [(legendre(m + 1, tau) - legendre(m - 1, tau)) / (2 * m + 1)
                                      for m in range(1, N + 1)])
    A = Q @ C
    A.setflags(write=False)
    return A


def barycentric_weights(nodes) -> np.ndarray:
    """Barycentric weights lambda_j = 1 / prod_{k != j} (x_j - x_k), normalised to max |.| = 1."""
    x = np.asarray(nodes, dtype=float)
    diff = x[:, None] - x[None, :]
    np.fill_diagonal(diff, 1.0)
    # Product in log form avoids overflow for large N.
    sign = np.prod(np.sign(diff), axis=1)
    logmag = -np.sum(np.log(np.abs(diff)), axis=1)
    lam = sign * np.exp(logmag - logmag.max())
    return lam


def barycentric_matrix(nodes, t_query, weights=None) -> np.ndarray:
    """(len(t_query), N+1) matrix B of the Lagrange interpolant through `nodes` at t_query
    (second barycentric form): the interpolant of values f (N+1, ...) is B @ f."""
    x = np.asarray(nodes, dtype=float)
    tq = np.atleast_1d(np.asarray(t_query, dtype=float))
    lam = barycentric_weights(x) if weights is None else weights
    diff = tq[:, None] - x[None, :]
    exact = diff == 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        c = lam[None, :] / diff
    hit = exact.any(axis=1)
    c[hit] = exact[hit].astype(float)
    c /= c.sum(axis=1, keepdims=True)
    return c


@lru_cache(maxsize=None)
def lgl_barycentric_weights(N: int) -> np.ndarray:
    """barycentric_weights(lgl_nodes(N)), computed once per N (read-only)."""
    lam = barycentric_weights(_nodes(N))
    lam.setflags(write=False)
    return lam


def barycentric_interpolate(nodes, values, t_query, weights=None) -> np.ndarray:
    """Lagrange interpolant through (nodes, values) evaluated at t_query (second barycentric form).

    values: (N+1, ...) array; returns (len(t_query), ...) (or (...) for a scalar query).
    """
    c = barycentric_matrix(nodes, t_query, weights)
    out = np.tensordot(c, np.asarray(values, dtype=float), axes=(1, 0))
    return out if np.ndim(t_query) else out[0]
