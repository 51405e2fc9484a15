import numpy as np
import pytest

from tal_planner.ocp.lgl import (barycentric_interpolate, barycentric_weights, lgl_diff_matrix,
                             lgl_integration_matrix, lgl_nodes, lgl_weights)


@pytest.mark.parametrize("N,expected", [
    (1, [-1.0, 1.0]),
    (2, [-1.0, 0.0, 1.0]),
    (3, [-1.0, -1 / np.sqrt(5), 1 / np.sqrt(5), 1.0]),
    (4, [-1.0, -np.sqrt(3 / 7), 0.0, np.sqrt(3 / 7), 1.0]),
])
def test_nodes_known_values(N, expected):
    assert np.allclose(lgl_nodes(N), expected, atol=1e-15)


@pytest.mark.parametrize("N,expected", [(2, [1 / 3, 4 / 3, 1 / 3]), (3, [1 / 6, 5 / 6, 5 / 6, 1 / 6]),
                                        (4, [1 / 10, 49 / 90, 32 / 45, 49 / 90, 1 / 10])])
def test_weights_known_values(N, expected):
    assert np.allclose(lgl_weights(N), expected, atol=1e-15)


@pytest.mark.parametrize("N", [2, 5, 12, 40])
def test_interior_nodes_are_roots_of_dPN(N):
    from numpy.polynomial import legendre as L
    tau = lgl_nodes(N)
    dP = L.legder(np.eye(N + 1)[N])
    assert np.max(np.abs(L.legval(tau[1:-1], dP))) < 1e-10 * max(1, N**2)


@pytest.mark.parametrize("N", [2, 5, 9, 16, 30])
def test_quadrature_exact_to_degree_2N_minus_1(N):
    tau, w = lgl_nodes(N), lgl_weights(N)
    for deg in range(2 * N):
        exact = (1 - (-1) ** (deg + 1)) / (deg + 1)
        assert w @ tau**deg == pytest.approx(exact, abs=1e-13)
    if N <= 9:  # and not exact at degree 2N (for large N the monomial error is below round-off)
        assert abs(w @ tau ** (2 * N) - 2 / (2 * N + 1)) > 1e-6


@pytest.mark.parametrize("N", [1, 3, 6, 12, 24])
def test_differentiation_exact_to_degree_N(N):
    tau, D = lgl_nodes(N), lgl_diff_matrix(N)
    rng = np.random.default_rng(N)
    c = rng.normal(size=N + 1)  # random polynomial of degree N
    p = np.polynomial.Polynomial(c)
    assert np.allclose(D @ p(tau), p.deriv()(tau), atol=1e-10 * N**2)
    assert np.allclose(D @ np.ones(N + 1), 0.0, atol=1e-12 * N**2)


def test_diff_matrix_spec_corner_entries():
    N = 7
    D = lgl_diff_matrix(N)
    assert D[0, 0] == -N * (N + 1) / 4 and D[N, N] == N * (N + 1) / 4
    assert np.all(np.diag(D)[1:-1] == 0.0)


@pytest.mark.parametrize("N", [2, 6, 15])
def test_integration_matrix(N):
    tau, A = lgl_nodes(N), lgl_integration_matrix(N)
    p = np.polynomial.Polynomial(np.arange(1.0, N + 2))
    P = p.integ(lbnd=-1)
    assert np.allclose(A @ p(tau), P(tau), atol=1e-12)
    assert np.allclose(A[-1], lgl_weights(N), atol=1e-14)


def test_barycentric_interpolation_exact_and_spectral():
    N = 10
    tau = lgl_nodes(N)
    q = np.linspace(-1, 1, 37)
    p = np.polynomial.Polynomial(np.arange(N + 1.0))
    vals = np.column_stack([p(tau), np.exp(tau)])
    out = barycentric_interpolate(tau, vals, q)
    assert out.shape == (37, 2)
    assert np.allclose(out[:, 0], p(q), atol=1e-11)
    assert np.allclose(out[:, 1], np.exp(q), atol=1e-9)
    # at a node: returns the node value exactly; scalar query gives scalar-shaped output
    assert barycentric_interpolate(tau, vals[:, 1], tau[3]) == vals[3, 1]
    assert np.all(np.isfinite(barycentric_weights(lgl_nodes(160))))
