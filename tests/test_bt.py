"""Balanced truncation of the backward-Euler model (method.md §3): low-rank Gramians against
dense Stein solves, the a-priori error bound against dense H2 / H∞ errors, exactness on a
model of low McMillan degree."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp

from softtrack_cli.errors import DesignImpossibleError, ParameterError
from softtrack_cli.model.descriptor import DescriptorModel, DiscreteSystem
from softtrack_cli.reduction import bt


# -- small synthetic mass-spring-damper models (shared with test_pod, test_modal_reduction) --
def msd_model(
    n: int = 16,
    m: int = 2,
    h: float = 0.04,
    a_M: float = 0.5,
    a_K: float = 1e-3,
    scheme: str = "exact",
    seed: int = 0,
    H: np.ndarray | None = None,
    uniform: bool = False,
) -> DescriptorModel:
    """A chain of ``n`` masses (kg) and springs (N/m), fixed at node 0's wall, Rayleigh damped.

    Masses 20-60 g and springs 100-500 N/m vary along the chain (``uniform=True``: all 40 g
    and 300 N/m, for closed forms). Inputs: ``m`` point forces (N); measured outputs: the
    positions of the last two masses and ``H q``; tracked: the last mass (m).
    """
    rng = np.random.default_rng(seed)
    mass = np.full(n, 0.04) if uniform else 0.02 + 0.04 * rng.random(n)
    k = np.full(n, 300.0) if uniform else 100.0 + 400.0 * rng.random(n)
    main = k + np.r_[k[1:], 0.0]
    K = sp.diags([main, -k[1:], -k[1:]], [0, 1, -1], format="csr")
    M = sp.diags(mass, format="csr")
    D = (a_M * M + a_K * K).tocsr()
    if H is None:
        H = np.zeros((m, n))
        for i in range(m):
            H[i, (2 * i + 1) * n // (2 * m)] = 1.0
    H = sp.csr_matrix(H)
    C_m = sp.vstack([sp.csr_matrix(np.eye(n)[[n - 1, n // 2]]), H], format="csr")
    C_t = sp.csr_matrix(np.eye(n)[[n - 1]])
    return DescriptorModel(M=M, K=K, D=D, H=H, C_m=C_m, C_t=C_t, h=h, scheme=scheme)


def dense_abc(model: DescriptorModel, which: str = "all"):
    """Dense ``A = E⁻¹F``, ``B = E⁻¹G``, ``C`` (small models only)."""
    E = model.E().toarray()
    A = np.linalg.solve(E, model.F().toarray())
    B = np.linalg.solve(E, model.G().toarray())
    return A, B, model.output_matrix(which).toarray()


def dense_h2(A, B, C) -> float:
    P = sla.solve_discrete_lyapunov(A, B @ B.T)
    return float(np.sqrt(max(np.trace(C @ P @ C.T), 0.0)))


def error_system(A, B, C, Ar, Br, Cr):
    return sla.block_diag(A, Ar), np.vstack([B, Br]), np.hstack([C, -Cr])


def hinf_sweep(A, B, C, n_points: int = 3000) -> float:
    """``max_θ ‖C (e^{iθ} I − A)⁻¹ B‖₂`` over a dense grid of [0, π] refined near its peak."""
    lam, X = np.linalg.eig(A)
    CX, XiB = C @ X, np.linalg.solve(X, B)

    def gain(theta: np.ndarray) -> np.ndarray:
        z = np.exp(1j * theta)
        G = np.einsum("pk,tk,km->tpm", CX, 1.0 / (z[:, None] - lam[None, :]), XiB)
        return np.linalg.norm(G, ord=2, axis=(1, 2))

    theta = np.linspace(0.0, np.pi, n_points)
    g = gain(theta)
    j = int(np.argmax(g))
    fine = np.linspace(theta[max(j - 1, 0)], theta[min(j + 1, n_points - 1)], 2001)
    return float(max(g.max(), gain(fine).max()))


@pytest.fixture(params=["exact", "paper-eq55"])
def system(request) -> DiscreteSystem:
    return DiscreteSystem(msd_model(scheme=request.param), backend="splu")


@pytest.fixture
def light_system() -> DiscreteSystem:
    """Lightly damped, larger: ADI needs complex shifts and several cycles."""
    return DiscreteSystem(msd_model(n=150, m=3, a_M=0.05, a_K=2e-5, seed=3), backend="splu")


# -- Gramians --------------------------------------------------------------------------
def _check_gramians(system: DiscreteSystem, tol: float) -> tuple[bt.LowRankGramian, bt.LowRankGramian]:
    mod = system.model
    A, B, C = dense_abc(mod)
    gc = bt.controllability_gramian(system)
    go = bt.observability_gramian(system, "all")
    assert gc.converged and go.converged
    Z = gc.factor
    R = mod.E().T.toarray() @ go.factor  # Q = Eᵀ L Lᵀ E
    P, Q = Z @ Z.T, R @ R.T
    BB, CC = B @ B.T, C.T @ C
    # Stein residuals, relative
    assert np.linalg.norm(A @ P @ A.T - P + BB, 2) <= tol * np.linalg.norm(BB, 2)
    assert np.linalg.norm(A.T @ Q @ A - Q + CC, 2) <= tol * np.linalg.norm(CC, 2)
    # against scipy's dense solutions
    P_ref = sla.solve_discrete_lyapunov(A, BB)
    Q_ref = sla.solve_discrete_lyapunov(A.T, CC)
    assert np.linalg.norm(P - P_ref, 2) <= 10 * tol * np.linalg.norm(P_ref, 2)
    assert np.linalg.norm(Q - Q_ref, 2) <= 10 * tol * np.linalg.norm(Q_ref, 2)
    # the ADI's own residual estimate is the descriptor Stein residual (module docstring)
    Ed, Fd, Gd = mod.E().toarray(), mod.F().toarray(), mod.G().toarray()
    desc_res = np.linalg.norm(Fd @ P @ Fd.T - Ed @ P @ Ed.T + Gd @ Gd.T, 2) / np.linalg.norm(Gd @ Gd.T, 2)
    assert desc_res <= max(10 * gc.residual, 1e-10)  # floor: rounding of the factor
    return gc, go


def test_low_rank_gramians_solve_the_stein_equations(system):
    _check_gramians(system, 1e-9)


def test_low_rank_gramians_lightly_damped_complex_shifts(light_system):
    gc, go = _check_gramians(light_system, 1e-8)
    assert np.any(gc.shifts.imag != 0) and np.any(go.shifts.imag != 0)
    # every shift in the open left half-plane, i.e. |σ| > 1 (never the DC point)
    for g in (gc, go):
        assert np.all(g.shifts.real < 0)
        # |σ| = |1 − p| / |1 + p| > 1 (p = −1 is σ = ∞, the pure E solve)
        assert np.all(np.abs(1 - g.shifts) > np.abs(1 + g.shifts))
    # the factor is genuinely low rank
    assert gc.factor.shape[1] < light_system.nx // 2


def test_adi_and_dense_hsvs_agree(system):
    adi = bt.balanced_bases(system, 4, gramians="adi")
    dense = bt.balanced_bases(system, 4, gramians="dense")
    k = 12
    assert np.allclose(adi.hsv[:k], dense.hsv[:k], rtol=1e-7, atol=1e-9 * dense.hsv[0])
    # HSVs are the square roots of the eigenvalues of PQ
    A, B, C = dense_abc(system.model)
    P = sla.solve_discrete_lyapunov(A, B @ B.T)
    Q = sla.solve_discrete_lyapunov(A.T, C.T @ C)
    ref = np.sort(np.sqrt(np.abs(np.linalg.eigvals(P @ Q))))[::-1]
    assert np.allclose(dense.hsv[:k], ref[:k], rtol=1e-6, atol=1e-9 * ref[0])


# -- balanced bases and the error bound ---------------------------------------------------
def test_square_root_bases_are_balanced(system):
    mod = system.model
    A, B, C = dense_abc(mod)
    P = sla.solve_discrete_lyapunov(A, B @ B.T)
    Q = sla.solve_discrete_lyapunov(A.T, C.T @ C)
    b = bt.balanced_bases(system, 6)
    r = 6
    assert np.allclose(b.W_effective.T @ b.V, np.eye(r), atol=1e-9)
    assert np.allclose(b.W.T @ (mod.E() @ b.V), np.eye(r), atol=1e-9)
    S = np.diag(b.hsv[:r])
    assert np.allclose(b.W_effective.T @ P @ b.W_effective, S, atol=1e-8 * b.hsv[0])
    assert np.allclose(b.V.T @ Q @ b.V, S, atol=1e-8 * b.hsv[0])


@pytest.mark.parametrize("scheme", ["exact", "paper-eq55"])
def test_bt_error_within_a_priori_bound(scheme):
    """‖G − G_r‖_H∞ ≤ 2 Σ_{i>r} σ_i, ‖G − G_r‖_H2 ≤ 2√min(m,p) Σ_{i>r} σ_i, and the H∞ error is
    at least σ_{r+1} (the Hankel-norm lower bound), for the backward-Euler design model."""
    system = DiscreteSystem(msd_model(n=14, a_M=0.2, a_K=3e-4, scheme=scheme, seed=1), backend="splu")
    A, B, C = dense_abc(system.model)
    p, m = C.shape[0], B.shape[1]
    for r in (1, 2, 3, 4, 6, 8, 10):
        rm = bt.balanced_truncation(system, r, design="backward-euler", coordinates="as-is")
        hsv = np.asarray(rm.info["hsv"])
        Cr = rm.C_m  # "all" = the measured rows here: the tracked row is among them
        assert Cr.shape[0] == p
        Ae, Be, Ce = error_system(A, B, C, rm.A, rm.B, Cr)
        hinf = hinf_sweep(Ae, Be, Ce)
        h2 = dense_h2(Ae, Be, Ce)
        tail = hsv[r:].sum()
        assert hinf <= 2 * tail * (1 + 1e-8), (r, hinf, 2 * tail)
        assert hinf >= hsv[r] * (1 - 1e-6), (r, hinf, hsv[r])
        assert h2 <= 2 * np.sqrt(min(m, p)) * tail * (1 + 1e-8)
        assert rm.info["error_bound_hinf"] == pytest.approx(2 * tail)
        assert rm.info["error_bound_h2"] == pytest.approx(2 * np.sqrt(min(m, p)) * tail)


def test_exactly_low_order_model_is_reduced_exactly():
    """Only the 3 lowest modes are forced (Hᵀ = MΦ₃c): McMillan degree 6, so BT at r = 6 is
    exact (error at rounding level) and HSVs beyond the 6th vanish."""
    base = msd_model(n=30, m=2, a_M=0.3, a_K=5e-4, seed=2)
    w, Phi = sla.eigh(base.K.toarray(), base.M.toarray())
    c = np.random.default_rng(5).standard_normal((3, 2))
    H = (base.M.toarray() @ Phi[:, :3] @ c).T
    mod = msd_model(n=30, m=2, a_M=0.3, a_K=5e-4, seed=2, H=H)
    system = DiscreteSystem(mod, backend="splu")
    A, B, C = dense_abc(mod)
    full = dense_h2(A, B, C)
    b = bt.balanced_bases(system, 6)
    assert b.hsv[5] > 1e-6 * b.hsv[0]
    assert np.all(b.hsv[6:] < 1e-10 * b.hsv[0])
    rm = bt.balanced_truncation(system, 6, design="backward-euler", coordinates="as-is")
    Ae, Be, Ce = error_system(A, B, C, rm.A, rm.B, rm.C_m)
    assert dense_h2(Ae, Be, Ce) <= 1e-8 * full
    # the reduced poles are the discrete poles of the 3 forced modes
    h = mod.h
    s = 1 + h * (0.3 + 5e-4 * w[:3]) + h * h * w[:3]
    # A restricted to span{(φ,0),(0,φ)}: [[1/s, −hω²/s], [h/s, 1 − h²ω²/s]]
    ref = np.concatenate(
        [np.linalg.eigvals(np.array([[1 / si, -h * wi / si], [h / si, 1 - h * h * wi / si]])) for si, wi in zip(s, w[:3])]
    )
    got = np.linalg.eigvals(rm.A)
    assert np.allclose(np.sort_complex(got), np.sort_complex(ref), atol=1e-8)
    with pytest.raises(DesignImpossibleError):
        bt.balanced_bases(system, 6 + min(b.info["controllability_rank"], b.info["observability_rank"]))


def test_zoh_design_and_info(system):
    rm = bt.balanced_truncation(system, 6)  # defaults: zoh design, balanced coordinates
    assert rm.method == "bt" and rm.design == "zoh" and rm.r == 6
    assert rm.A_cont is not None and np.max(np.linalg.eigvals(rm.A_cont).real) < 0
    assert np.allclose(rm.W.T @ rm.V, np.eye(6), atol=1e-9)
    for key in ("hsv", "error_bound_hinf", "controllability_residual", "adi_steps"):
        assert key in rm.info
    assert rm.info["controllability_residual"] <= bt.ADI_RESIDUAL_TOL


def test_bad_parameters_are_refused(system):
    for name, args, kwargs in (("order", (0,), {}), ("gramians", (2,), {"gramians": "exact"}),
                               ("output", (2,), {"output": np.ones((1, 3))})):
        with pytest.raises(ParameterError) as err:
            bt.balanced_bases(system, *args, **kwargs)
        assert err.value.name == name


def test_progress_is_reported(system):
    seen: list[tuple[str, float]] = []
    bt.balanced_bases(system, 2, progress=lambda msg, f: seen.append((msg, f)))
    assert seen and all(0.0 <= f <= 1.0 for _, f in seen)
    assert any("controllability" in msg for msg, _ in seen) and any("observability" in msg for msg, _ in seen)


def test_hsvs_agree_with_pymor(system):
    """Independent cross-check: pyMOR's discrete-time Hankel singular values (dense)."""
    from pymor.models.iosys import LTIModel

    A, B, C = dense_abc(system.model)
    ref = LTIModel.from_matrices(A, B, C, sampling_time=system.model.h).hsv()
    b = bt.balanced_bases(system, 2)
    k = 10
    assert np.allclose(b.hsv[:k], ref[:k], rtol=1e-7, atol=1e-10 * ref[0])
