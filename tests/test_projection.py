"""Projection, reduce-then-discretise and balanced coordinates (method.md §3, §8)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from softtrack_cli.errors import DesignImpossibleError, InputError
from softtrack_cli.fem.modal import lowest_modes
from softtrack_cli.model.descriptor import DescriptorModel, DiscreteSystem
from softtrack_cli.reduction.irka import irka, modal_basis
from softtrack_cli.reduction.projection import (
    balancing_transform,
    make_reduced_model,
    project_backward_euler,
    project_continuous,
    reduced_outputs,
    zoh_discretize,
)

from test_descriptor import chain_model, dense_AB


def continuous_blocks(model: DescriptorModel):
    """Dense E_c = diag(M, I), A_c = [[−D, −K], [I, 0]], B_c = [Hᵀ; 0], T = [[I, −hK], [0, I]]."""
    n, h = model.n, model.h
    M, K, D = model.M.toarray(), model.K.toarray(), model.D.toarray()
    I, Z = np.eye(n), np.zeros((n, n))
    Ec = np.block([[M, Z], [Z, I]])
    Ac = np.block([[-D, -K], [I, Z]])
    Bc = np.vstack([model.H.T.toarray(), np.zeros((n, model.m))])
    T = np.block([[I, -h * K], [Z, I]])
    return Ec, Ac, Bc, T


@pytest.fixture(scope="module")
def small():
    model = chain_model(n=8, m=2)
    return DiscreteSystem(model)


def random_bases(nx, r, seed=0):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((nx, r)), rng.standard_normal((nx, r))


def test_pencil_identity():
    """E = T(E_c − hA_c), F = T E_c, G = h T B_c for the exact scheme (method.md §3)."""
    model = chain_model(n=8)
    Ec, Ac, Bc, T = continuous_blocks(model)
    h = model.h
    assert np.allclose(model.E().toarray(), T @ (Ec - h * Ac), atol=1e-12)
    assert np.allclose(model.F().toarray(), T @ Ec, atol=1e-12)
    assert np.allclose(model.G().toarray(), h * T @ Bc, atol=1e-14)


def test_backward_euler_projection(small):
    model = small.model
    V, W = random_bases(model.nx, 5)
    A_r, B_r, W_eff = project_backward_euler(model, V, W)
    A, B = dense_AB(model)
    assert np.allclose(W_eff.T @ V, np.eye(5), atol=1e-10)
    assert np.allclose(A_r, W_eff.T @ A @ V, atol=1e-9)
    assert np.allclose(B_r, W_eff.T @ B, atol=1e-12)


@pytest.mark.parametrize("scheme", ["exact", "paper-eq55"])
def test_continuous_recovery(scheme):
    """A_c = (I − A_r⁻¹)/h, B_c = A_r⁻¹B_r/h (exact scheme); in general the projection of the
    continuous model with V and TᵀW, for either scheme."""
    system = DiscreteSystem(chain_model(n=8, scheme=scheme))
    model = system.model
    V, W = random_bases(model.nx, 6, seed=1)
    A_c, B_c, W_eff = project_continuous(model, V, W)
    Ec, Ac, Bc, T = continuous_blocks(model)
    L = T.T @ W
    ref_A = np.linalg.solve(L.T @ Ec @ V, L.T @ Ac @ V)
    ref_B = np.linalg.solve(L.T @ Ec @ V, L.T @ Bc)
    assert np.allclose(A_c, ref_A, atol=1e-9 * np.abs(ref_A).max())
    assert np.allclose(B_c, ref_B, atol=1e-9 * np.abs(ref_B).max())
    assert np.allclose(W_eff.T @ V, np.eye(6), atol=1e-10)
    if scheme == "exact":
        A_r, B_r, _ = project_backward_euler(model, V, W)
        Ai = np.linalg.inv(A_r)
        h = model.h
        assert np.allclose(A_c, (np.eye(6) - Ai) / h, atol=1e-8 * np.abs(A_c).max())
        assert np.allclose(B_c, Ai @ B_r / h, atol=1e-8 * np.abs(B_c).max())


def test_zoh_discretize_closed_form():
    """Scalar: a = e^{λh}, b = (e^{λh} − 1)/λ · b_c."""
    lam, bc, h = -3.0, 2.0, 0.1
    A, B = zoh_discretize(np.array([[lam]]), np.array([[bc]]), h)
    assert A[0, 0] == pytest.approx(np.exp(lam * h), rel=1e-14)
    assert B[0, 0] == pytest.approx((np.exp(lam * h) - 1) / lam * bc, rel=1e-13)


def test_full_bases_zoh_is_exact_discretisation(small):
    """V = W = I: the "zoh" design is the exact ZOH discretisation of E_c ẋ = A_c x + B_c u."""
    model = small.model
    I = np.eye(model.nx)
    rm = make_reduced_model(small, I, I, "test", design="zoh", coordinates="as-is")
    Ec, Ac, Bc, _ = continuous_blocks(model)
    Acont = np.linalg.solve(Ec, Ac)
    aug = np.zeros((model.nx + model.m,) * 2)
    aug[: model.nx, : model.nx] = Acont
    aug[: model.nx, model.nx :] = np.linalg.solve(Ec, Bc)
    Phi = sla.expm(model.h * aug)
    assert np.allclose(rm.A, Phi[: model.nx, : model.nx], atol=1e-10)
    assert np.allclose(rm.B, Phi[: model.nx, model.nx :], atol=1e-12)
    assert np.allclose(rm.W, I, atol=1e-12)
    assert np.allclose(rm.C_m, model.output_matrix("measured").toarray())
    assert rm.design == "zoh" and rm.A_cont is not None


def test_modal_zoh_poles_are_continuous_poles_mapped(small):
    """For Rayleigh damping a modal basis is invariant: the zoh poles are e^{sh} with
    s = −ζω ± iω√(1 − ζ²), ζ = a_M/(2ω) + a_K ω/2."""
    model = small.model
    omega_sq, Phi = lowest_modes(model.K, model.M, 3)
    omega = np.sqrt(omega_sq)
    V = modal_basis(Phi)
    rm = make_reduced_model(small, V, V, "modal", design="zoh", coordinates="as-is")
    a_M, a_K = 0.8, 2e-3  # chain_model's defaults
    zeta = a_M / (2 * omega) + a_K * omega / 2
    s = np.r_[-zeta * omega + 1j * omega * np.sqrt(1 - zeta**2), -zeta * omega - 1j * omega * np.sqrt(1 - zeta**2)]
    assert np.allclose(np.sort_complex(np.linalg.eigvals(rm.A)), np.sort_complex(np.exp(s * model.h)), atol=1e-10)
    assert np.allclose(np.sort_complex(np.linalg.eigvals(rm.A_cont)), np.sort_complex(s), rtol=1e-9)
    # backward-Euler design: 1/(1 − sh)
    be = make_reduced_model(small, V, V, "modal", design="backward-euler", coordinates="as-is")
    assert np.allclose(np.sort_complex(np.linalg.eigvals(be.A)), np.sort_complex(1 / (1 - s * model.h)), atol=1e-10)


def test_zoh_left_basis_is_the_continuous_reduced_state(small):
    """x_r = W_rᵀx with W_r = F_eᵀW(WᵀF_eV)⁻ᵀ is the state of the continuous reduced model:
    for any V, W, W_rᵀ(E_c⁻¹A_c)V = A_c,r and W_rᵀE_c⁻¹B_c = B_c,r exactly (the modelling
    error ρ then comes only from the part of x outside span V). The backward-Euler
    W_r = EᵀW(WᵀEV)⁻ᵀ does not have this property."""
    model = small.model
    Ec, Ac, Bc, _ = continuous_blocks(model)
    Acont, Bcont = np.linalg.solve(Ec, Ac), np.linalg.solve(Ec, Bc)
    V, W = random_bases(model.nx, 5, seed=7)
    A_c, B_c, W_zoh = project_continuous(model, V, W)
    _, _, W_be = project_backward_euler(model, V, W)
    assert np.allclose(W_zoh.T @ Acont @ V, A_c, atol=1e-9 * np.abs(A_c).max())
    assert np.allclose(W_zoh.T @ Bcont, B_c, atol=1e-9 * np.abs(B_c).max())
    assert np.abs(W_be.T @ Acont @ V - A_c).max() > 1e-3 * np.abs(A_c).max()


def test_zoh_reduced_model_tracks_sampled_plant_on_invariant_subspace(small):
    """Left-invariant W (F_eᵀW spans left eigenvectors of E_c⁻¹A_c): x_r = W_rᵀx of the exactly
    sampled continuous plant obeys the zoh reduced model exactly, for any V and any input."""
    model = small.model
    nx, h = model.nx, model.h
    Ec, Ac, Bc, _ = continuous_blocks(model)
    Acont = np.linalg.solve(Ec, Ac)
    lam, Lv = np.linalg.eig(Acont.T)
    idx = np.argsort(np.abs(lam))[:4]  # the two slowest conjugate pairs
    L = np.column_stack([Lv[:, idx[0]].real, Lv[:, idx[0]].imag, Lv[:, idx[2]].real, Lv[:, idx[2]].imag])
    W = np.linalg.solve(model.F().toarray().T, L)
    V, _ = random_bases(nx, 4, seed=3)
    rm = make_reduced_model(small, V, W, "test", design="zoh", coordinates="balanced")
    aug = np.zeros((nx + model.m,) * 2)
    aug[:nx, :nx] = Acont
    aug[:nx, nx:] = np.linalg.solve(Ec, Bc)
    Phi = sla.expm(h * aug)
    Ad, Bd = Phi[:nx, :nx], Phi[:nx, nx:]
    rng = np.random.default_rng(4)
    x = rng.standard_normal(nx)
    worst = 0.0
    for _ in range(10):
        u = rng.standard_normal(model.m)
        x_new = Ad @ x + Bd @ u
        worst = max(worst, np.abs(rm.W.T @ x_new - rm.A @ rm.W.T @ x - rm.B @ u).max())
        x = x_new
    assert worst < 1e-8 * np.abs(x).max()


def test_balanced_coordinates(small):
    system = small
    model = system.model
    res = irka(system, 6, tol=1e-8)
    asis = make_reduced_model(system, res.V, res.W, "irka", design="backward-euler", coordinates="as-is")
    bal = make_reduced_model(system, res.V, res.W, "irka", design="backward-euler", coordinates="balanced")
    C = reduced_outputs(model, bal.V, "all")
    P = sla.solve_discrete_lyapunov(bal.A, bal.B @ bal.B.T)
    Q = sla.solve_discrete_lyapunov(bal.A.T, C.T @ C)
    hsv = np.array(bal.info["hankel_singular_values"])
    assert np.allclose(P, np.diag(hsv), atol=1e-10 * hsv[0])
    assert np.allclose(Q, np.diag(hsv), atol=1e-10 * hsv[0])
    assert np.all(np.diff(hsv) <= 0)
    assert np.allclose(bal.W.T @ bal.V, np.eye(6), atol=1e-9)
    # same transfer function in both coordinates, and C V consistent with stored C_m, C_t
    z = 1.3 + 0.4j
    G = lambda rm, Cr: Cr @ np.linalg.solve(z * np.eye(6) - rm.A, rm.B)
    assert np.allclose(G(bal, bal.C_m), G(asis, asis.C_m), rtol=1e-9, atol=1e-14)
    assert np.allclose(G(bal, bal.C_t), G(asis, asis.C_t), rtol=1e-9, atol=1e-14)
    # ZOH design: the continuous model is transformed consistently
    zb = make_reduced_model(system, res.V, res.W, "irka", design="zoh", coordinates="balanced")
    A_d, B_d = zoh_discretize(zb.A_cont, zb.B_cont, model.h)
    assert np.allclose(A_d, zb.A, atol=1e-10) and np.allclose(B_d, zb.B, atol=1e-12)


def test_balancing_refuses_non_minimal():
    A = np.diag([0.5, 0.2])
    B = np.array([[1.0], [0.0]])
    C = np.array([[1.0, 1.0]])
    from softtrack_cli.errors import NumericalError

    with pytest.raises(NumericalError):
        balancing_transform(A, B, C)


def test_unstable_reduced_model_refused():
    base = chain_model(n=6)
    model = DescriptorModel(M=base.M, K=base.K, D=-0.5 * base.M, H=base.H, C_m=base.C_m, C_t=base.C_t, h=base.h)
    system = DiscreteSystem(model)
    I = np.eye(model.nx)
    with pytest.raises(DesignImpossibleError):
        make_reduced_model(system, I, I, "test", design="zoh", coordinates="as-is")


def test_bad_arguments(small):
    I = np.eye(small.nx)
    with pytest.raises(InputError):
        make_reduced_model(small, I, I, "test", design="tustin")
    with pytest.raises(InputError):
        make_reduced_model(small, I[:, :3], I[:, :4], "test")


def _pair_model(rng):
    """Two identical decoupled 2-state blocks (exactly equal Hankel singular values in pairs)
    plus one distinct block: the balanced basis is free up to a rotation of each pair."""
    a = np.array([[0.9, 0.2], [-0.2, 0.85]])
    b = np.array([[1.0], [0.3]])
    c = np.array([[0.5, -0.4]])
    A = sla.block_diag(a, a, 0.5 * a)
    B = sla.block_diag(b, b, 2.0 * b)          # G ⊕ G ⊕ G₃: every σ of G twice
    C = sla.block_diag(c, c, c)
    return A, B, C


def test_balanced_coordinates_do_not_depend_on_the_realisation():
    """Any state change of the same transfer function gives the same balanced (A, B, C),
    including the free rotation within pairs of equal Hankel singular values and the signs."""
    from softtrack_cli.reduction.projection import balancing_transform, hsv_clusters

    rng = np.random.default_rng(3)
    A, B, C = _pair_model(rng)
    T, Ti, hsv = balancing_transform(A, B, C)
    ref = (T @ A @ Ti, T @ B, C @ Ti)
    assert [len(c) for c in hsv_clusters(hsv)].count(2) == 2    # the equal pairs are there
    for trial in range(5):
        S = rng.standard_normal(A.shape) + 3 * np.eye(A.shape[0])   # a general state change
        Si = np.linalg.inv(S)
        A2, B2, C2 = S @ A @ Si, S @ B, C @ Si
        T2, Ti2, hsv2 = balancing_transform(A2, B2, C2)
        np.testing.assert_allclose(hsv2, hsv, rtol=1e-9)
        for X, Y in zip((T2 @ A2 @ Ti2, T2 @ B2, C2 @ Ti2), ref):
            np.testing.assert_allclose(X, Y, atol=1e-8 * np.abs(Y).max())
    # still balanced: both Gramians diagonal and equal to diag(σ)
    Ab, Bb, Cb = ref
    P = sla.solve_discrete_lyapunov(Ab, Bb @ Bb.T)
    Q = sla.solve_discrete_lyapunov(Ab.T, Cb.T @ Cb)
    np.testing.assert_allclose(P, np.diag(hsv), atol=1e-9 * hsv[0])
    np.testing.assert_allclose(Q, np.diag(hsv), atol=1e-9 * hsv[0])
