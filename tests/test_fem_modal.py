"""The modal eigensolver ``fem.modal.lowest_modes`` (K φ = ω² M φ by shift-invert Lanczos),
checked against SciPy's dense generalised eigensolver and by its own residuals."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp

from softtrack_cli.fem.modal import lowest_modes, natural_frequencies


def bar(n: int, *, clamped: bool = True, seed: int = 0) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """A P1 bar of ``n`` elements with varying stiffness and density and a consistent mass
    matrix (K and M both tridiagonal, neither diagonal), clamped at x = 0 or free-free."""
    rng = np.random.default_rng(seed)
    ea = 1e3 * (1.0 + rng.random(n))          # N, per element
    rho_a = 0.1 * (1.0 + rng.random(n))       # kg/m
    le = 1.0 / n
    K = sp.lil_matrix((n + 1, n + 1))
    M = sp.lil_matrix((n + 1, n + 1))
    for e in range(n):
        idx = [e, e + 1]
        K[np.ix_(idx, idx)] += ea[e] / le * np.array([[1.0, -1.0], [-1.0, 1.0]])
        M[np.ix_(idx, idx)] += rho_a[e] * le / 6.0 * np.array([[2.0, 1.0], [1.0, 2.0]])
    K, M = K.tocsr(), M.tocsr()
    if clamped:
        K, M = K[1:, 1:], M[1:, 1:]
    return K.tocsr(), M.tocsr()


def dense_pencil(n: int, seed: int = 1) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """A fully populated SPD pencil, stored sparse."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    B = rng.standard_normal((n, n))
    K = A @ A.T + n * np.eye(n)
    M = B @ B.T / n + np.eye(n)
    return sp.csr_matrix(K), sp.csr_matrix(M)


def assert_modes(K, M, w2, Phi, w2_ref, Phi_ref):
    K, M = K.toarray(), M.toarray()
    k = w2.size
    assert np.all(np.diff(w2) > 0)
    np.testing.assert_allclose(w2, w2_ref, rtol=1e-9)
    # mass-normalised, and diagonalising K
    np.testing.assert_allclose(Phi.T @ M @ Phi, np.eye(k), atol=1e-12)
    np.testing.assert_allclose(Phi.T @ K @ Phi, np.diag(w2), atol=1e-9 * w2.max())
    # residuals of K φ = ω² M φ, relative to the sizes of both terms
    R = K @ Phi - M @ Phi * w2
    scale = (np.linalg.norm(K, 2) + w2 * np.linalg.norm(M, 2)) * np.linalg.norm(Phi, axis=0)
    assert np.all(np.linalg.norm(R, axis=0) <= 1e-9 * scale)
    # the same modes as the dense solver (simple eigenvalues: up to sign)
    cos = np.abs(np.einsum("ij,ij->j", Phi, M @ Phi_ref))
    np.testing.assert_allclose(cos, 1.0, atol=1e-8)


@pytest.mark.parametrize("pencil", ["bar", "dense"])
def test_lowest_modes_match_dense_eigh(pencil):
    K, M = bar(80) if pencil == "bar" else dense_pencil(40)
    k = 6
    w_ref, V_ref = sla.eigh(K.toarray(), M.toarray(), subset_by_index=[0, k - 1])
    w2, Phi = lowest_modes(K, M, k)
    assert Phi.shape == (K.shape[0], k)
    assert_modes(K, M, w2, Phi, w_ref, V_ref)


def test_modes_nearest_an_interior_shift():
    """With σ between eigenvalues the k nearest σ are returned, ascending (K − σM indefinite:
    the LU fallback of the factorisation)."""
    K, M = bar(60)
    w_all, V_all = sla.eigh(K.toarray(), M.toarray())
    sigma = 0.5 * (w_all[7] + w_all[8])
    k = 4
    near = np.sort(np.argsort(np.abs(w_all - sigma))[:k])
    w2, Phi = lowest_modes(K, M, k, shift=sigma)
    assert_modes(K, M, w2, Phi, w_all[near], V_all[:, near])


def test_free_body_rigid_mode_with_negative_shift():
    """A free-free bar: K is singular, ω² = 0 is its rigid translation; a negative shift keeps
    K − σM positive definite, and natural_frequencies reports that mode at 0 Hz."""
    K, M = bar(40, clamped=False)
    w2, Phi = lowest_modes(K, M, 3, shift=-1.0)
    w_ref = sla.eigh(K.toarray(), M.toarray(), eigvals_only=True, subset_by_index=[0, 2])
    assert abs(w2[0]) <= 1e-9 * w2[-1]
    np.testing.assert_allclose(w2[1:], w_ref[1:], rtol=1e-9)
    rigid = Phi[:, 0] / Phi[0, 0]
    np.testing.assert_allclose(rigid, np.ones(K.shape[0]), atol=1e-7)
    res = natural_frequencies(K, M, 3, shift=-1.0)
    assert res.frequencies_hz[0] == 0.0 and np.isnan(res.damping_ratios[0])
    np.testing.assert_allclose(res.frequencies_hz[1:], np.sqrt(w_ref[1:]) / (2 * np.pi), rtol=1e-9)


@pytest.mark.parametrize("k", [19, 20])
def test_every_mode(k):
    """k ≥ n − 1, which Lanczos cannot return, is solved densely: still M-orthonormal."""
    K, M = bar(20)
    w_ref, V_ref = sla.eigh(K.toarray(), M.toarray(), subset_by_index=[0, k - 1])
    w2, Phi = lowest_modes(K, M, k)
    assert_modes(K, M, w2, Phi, w_ref, V_ref)


def test_natural_frequencies_are_those_of_lowest_modes():
    K, M = bar(50)
    w2, Phi = lowest_modes(K, M, 5)
    res = natural_frequencies(K, M, 5, return_modes=True, rayleigh_mass=0.3,
                              rayleigh_stiffness=1e-4)
    np.testing.assert_allclose(res.eigenvalues, w2, rtol=1e-12)
    np.testing.assert_allclose(res.frequencies_hz, np.sqrt(w2) / (2 * np.pi), rtol=1e-12)
    omega = np.sqrt(w2)
    np.testing.assert_allclose(res.damping_ratios, 0.3 / (2 * omega) + 1e-4 * omega / 2, rtol=1e-10)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->j", res.modes, M @ Phi)), 1.0, atol=1e-10)


def test_reproducible():
    """A fixed start vector: the same call gives the same modes, bit for bit."""
    K, M = bar(70)
    a = lowest_modes(K, M, 4)
    b = lowest_modes(K, M, 4)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


@pytest.mark.parametrize("k", [0, -1, 31])
def test_bad_mode_count(k):
    K, M = bar(30)
    with pytest.raises(ValueError, match="number of modes"):
        lowest_modes(K, M, k)


def test_mismatched_shapes():
    K, M = bar(30)
    with pytest.raises(ValueError, match="square of the same size"):
        lowest_modes(K, M[:-1, :-1], 3)
