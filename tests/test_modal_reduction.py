"""Modal truncation (method.md §3): closed-form chain frequencies, the invariant subspace of a
Rayleigh-damped model (A V = V A_r, ρ ≡ 0), the rank of B_r = [b; h b]."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp

from softtrack_cli.errors import ParameterError
from softtrack_cli.fem.modal import lowest_modes
from softtrack_cli.model.descriptor import DescriptorModel, DiscreteSystem
from softtrack_cli.reduction import modal

from test_bt import dense_abc, msd_model


@pytest.fixture(params=["exact", "paper-eq55"])
def system(request) -> DiscreteSystem:
    return DiscreteSystem(msd_model(n=24, m=2, scheme=request.param, seed=8), backend="splu")


def test_uniform_chain_frequencies_closed_form():
    """Fixed-free chain of n equal masses m and springs k: ω_j = 2√(k/m) sin((2j−1)π / (2(2n+1)))."""
    n, mass, k = 30, 0.04, 300.0
    system = DiscreteSystem(msd_model(n=n, uniform=True), backend="splu")
    b = modal.modal_bases(system, 10)
    j = np.arange(1, 6)
    ref = 2 * np.sqrt(k / mass) * np.sin((2 * j - 1) * np.pi / (2 * (2 * n + 1)))
    assert np.allclose(b.omega, ref, rtol=1e-10)
    assert np.allclose(b.frequency_hz, ref / (2 * np.pi), rtol=1e-10)
    # Rayleigh damping ratios ζ = (a_M/ω + a_K ω)/2 (msd_model: a_M = 0.5, a_K = 1e-3)
    assert np.allclose(b.damping_ratio, 0.5 * (0.5 / ref + 1e-3 * ref), rtol=1e-9)
    assert b.info["modal_damping"]


def test_modes_match_dense_generalised_eigenproblem(system):
    mod = system.model
    w_ref, _ = sla.eigh(mod.K.toarray(), mod.M.toarray())
    w2, Phi = lowest_modes(mod.K, mod.M, 6, tol=modal.EIGSH_TOL)
    assert np.allclose(w2, w_ref[:6], rtol=1e-10)
    assert np.allclose(Phi.T @ mod.M @ Phi, np.eye(6), atol=1e-12)
    assert np.allclose(Phi.T @ mod.K @ Phi, np.diag(w2), atol=1e-9 * w2.max())


@pytest.mark.parametrize("coordinates", ["as-is", "balanced"])
def test_rayleigh_damped_modal_basis_spans_an_invariant_subspace(system, coordinates):
    """A V = V A_r and W_rᵀ A = A_r W_rᵀ to rounding, so ρ = W_rᵀ A V̄ x̄ ≡ 0 (method.md §4)."""
    A, B, _ = dense_abc(system.model)
    rm = modal.modal_truncation(system, 8, design="backward-euler", coordinates=coordinates)
    scale = np.abs(A).max() * np.abs(rm.V).max()
    assert np.abs(A @ rm.V - rm.V @ rm.A).max() <= 1e-10 * scale
    assert np.abs(rm.W.T @ A - rm.A @ rm.W.T).max() <= 1e-10 * np.abs(A).max() * np.abs(rm.W).max()
    assert np.allclose(rm.W.T @ rm.V, np.eye(8), atol=1e-9)
    assert np.allclose(rm.B, rm.W.T @ B, atol=1e-10 * np.abs(B).max())
    # the residual (7) of a trajectory vanishes: ρ_k = W_rᵀx_{k+1} − A_r W_rᵀx_k − B_r u_k
    rng = np.random.default_rng(0)
    U = rng.standard_normal((15, system.m, 1))
    X = system.simulate(rng.standard_normal((system.nx, 1)), U)[:, :, 0]
    rho = rm.W.T @ X[1:].T - rm.A @ (rm.W.T @ X[:-1].T) - rm.B @ U[:, :, 0].T
    assert np.abs(rho).max() <= 1e-9 * np.abs(rm.W.T @ X.T).max()


def test_left_basis_is_the_m_weighted_modal_basis(system):
    """The descriptor W = E⁻ᵀ W_r gives back W_r = [[MΦ, 0], [0, MΦ]] through make_reduced_model."""
    from softtrack_cli.reduction.projection import make_reduced_model

    b = modal.modal_bases(system, 6)
    k = 3
    MPhi = system.model.M @ b.V[: system.n, :k]
    assert np.allclose(b.W_effective[: system.n, :k], MPhi) and np.allclose(b.W_effective[system.n :, k:], MPhi)
    rm = make_reduced_model(system, b.V, b.W, "modal", design="backward-euler", coordinates="as-is")
    assert np.allclose(rm.W, b.W_effective, atol=1e-10 * np.abs(b.W_effective).max())


def test_non_modal_damping_breaks_invariance_and_is_reported():
    base = msd_model(n=24, m=2, seed=8)
    extra = sp.csr_matrix(([5.0], ([3], [3])), shape=(24, 24))  # a local dashpot, N s/m
    mod = DescriptorModel(M=base.M, K=base.K, D=base.D + extra, H=base.H, C_m=base.C_m, C_t=base.C_t, h=base.h)
    system = DiscreteSystem(mod, backend="splu")
    A, _, _ = dense_abc(mod)
    rm = modal.modal_truncation(system, 8, design="backward-euler", coordinates="as-is")
    assert not rm.info["modal_damping"]
    assert np.abs(A @ rm.V - rm.V @ rm.A).max() > 1e-6 * np.abs(A).max() * np.abs(rm.V).max()


@pytest.mark.parametrize("design", ["backward-euler", "zoh"])
def test_rank_of_B_r_is_at_most_half_the_order(design):
    """B_r = [b; h b] (exact backward Euler, (v, q) split): rank B_r = min(r/2, m)."""
    system = DiscreteSystem(msd_model(n=24, m=3, seed=9), backend="splu")
    h = system.model.h
    for r in (2, 4, 6, 8):
        rm = modal.modal_truncation(system, r, design=design, coordinates="as-is")
        assert rm.info["rank_B_r"] == min(r // 2, 3)
        assert rm.info["bound_split_possible"] == (r >= 6)
        if design == "backward-euler":
            k = r // 2
            assert np.allclose(rm.B[k:], h * rm.B[:k], atol=1e-14 * np.abs(rm.B).max())


def test_close_pair_split_is_reported():
    """Two identical uncoupled chains: every ω² is double; r = 2 keeps half of a pair."""
    one = msd_model(n=10, m=1, seed=10)
    M = sp.block_diag([one.M, one.M], format="csr")
    K = sp.block_diag([one.K, one.K], format="csr")
    D = sp.block_diag([one.D, one.D], format="csr")
    H = sp.hstack([one.H, one.H], format="csr")
    C = sp.csr_matrix(np.eye(20)[[9, 19]])
    system = DiscreteSystem(DescriptorModel(M=M, K=K, D=D, H=H, C_m=C, C_t=C[:1], h=0.04), backend="splu")
    assert modal.modal_bases(system, 2).info["splits_close_pair"]
    assert not modal.modal_bases(system, 4).info["splits_close_pair"]


def test_reducer_matches_direct_and_bad_orders(system):
    reduce = modal.modal_reducer(system, design="backward-euler", coordinates="as-is")
    a = reduce(4)
    b = modal.modal_truncation(system, 4, design="backward-euler", coordinates="as-is")
    assert np.allclose(np.sort(np.abs(np.linalg.eigvals(a.A))), np.sort(np.abs(np.linalg.eigvals(b.A))), rtol=1e-10)
    assert reduce(8).r == 8 and reduce(2).r == 2
    for bad in (3, 0, -2, 2.0):
        with pytest.raises(ParameterError, match="even integer"):
            modal.modal_bases(system, bad)


def test_reducer_told_the_largest_order_solves_once_and_gives_the_same_models(system, monkeypatch):
    """With ``max_order`` the eigenproblem is solved once, for every order of the table, and
    each order's model has the poles of the one solved for that order alone."""
    calls = []
    real = modal.lowest_modes

    def counting(*args, **kwargs):
        calls.append(args[2])
        return real(*args, **kwargs)

    monkeypatch.setattr(modal, "lowest_modes", counting)
    reduce = modal.modal_reducer(system, design="backward-euler", coordinates="as-is", max_order=8)
    models = {r: reduce(r) for r in (2, 4, 6, 8)}
    assert calls == [5]  # 8/2 modes and the next one (the close-pair check)
    for r, a in models.items():
        b = modal.modal_truncation(system, r, design="backward-euler", coordinates="as-is")
        np.testing.assert_allclose(np.sort(np.abs(np.linalg.eigvals(a.A))),
                                   np.sort(np.abs(np.linalg.eigvals(b.A))), rtol=1e-10)
