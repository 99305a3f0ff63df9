"""Two-step reduction: mass-POD pre-reduction of the impulse response, then IRKA (method.md §3, (56))."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp

from softtrack_cli.errors import InputError
from softtrack_cli.model.descriptor import DescriptorModel, DiscreteSystem
from softtrack_cli.reduction import norms
from softtrack_cli.reduction.bt import balanced_bases
from softtrack_cli.reduction.irka import irka
from softtrack_cli.reduction.prereduce import (
    PREREDUCE_AUTO_MIN_STATES,
    lift_irka,
    mass_pod_basis,
    prereduce,
    use_prereduction,
)
from softtrack_cli.reduction.projection import (
    make_reduced_model,
    project_backward_euler,
    project_continuous,
    reduced_outputs,
)

from test_descriptor import dense_AB


def consistent_chain(n: int = 30, m: int = 2, h: float = 0.04, scheme: str = "exact", seed: int = 1,
                     a_M: float = 6.0) -> DescriptorModel:
    """A fixed-free chain with a *consistent* (tridiagonal, non-diagonal) mass matrix, so that
    the mass inner product differs from the Euclidean one, and Rayleigh damping."""
    rng = np.random.default_rng(seed)
    k = 200.0 + 300.0 * rng.random(n)
    K = sp.diags([k + np.r_[k[1:], 0.0], -k[1:], -k[1:]], [0, 1, -1], format="csr")
    mass = 0.05 + 0.05 * rng.random(n)
    M = sp.diags([mass * 2.0 / 3.0 + np.r_[mass[1:], 0.0] / 3.0, mass[1:] / 6.0, mass[1:] / 6.0], [0, 1, -1], format="csr")
    D = (a_M * M + 2e-3 * K).tocsr()
    H = np.zeros((m, n))
    for i in range(m):
        j = (i + 1) * n // (m + 1)
        H[i, j], H[i, min(j + 3, n - 1)] = 1.0, -0.5
    C_m = sp.vstack([sp.csr_matrix(np.eye(n)[[-1, n // 2]]), sp.csr_matrix(H)], format="csr")
    C_t = sp.csr_matrix(np.eye(n)[[-1]])
    return DescriptorModel(M=M, K=K, D=D, H=sp.csr_matrix(H), C_m=C_m, C_t=C_t, h=h, scheme=scheme)


def dense_error(model: DescriptorModel, A_r, B_r, C_r, which: str = "all") -> tuple[float, float]:
    """Relative H2 error and full norm from dense Stein equations of the error system."""
    A, B = dense_AB(model)
    C = model.output_matrix(which).toarray()
    r = A_r.shape[0]
    Ae = sla.block_diag(A, A_r)
    Be = np.vstack([B, B_r])
    Ce = np.hstack([C, -C_r])
    Pe = sla.solve_discrete_lyapunov(Ae, Be @ Be.T)
    P = sla.solve_discrete_lyapunov(A, B @ B.T)
    full = np.sqrt(np.trace(C @ P @ C.T))
    assert r == C_r.shape[1]
    return float(np.sqrt(max(np.trace(Ce @ Pe @ Ce.T), 0.0)) / full), float(full)


def markov(A, B, C, T):
    X, out = B, []
    for _ in range(T):
        out.append(C @ X)
        X = A @ X
    return np.asarray(out)


def _setup(scheme: str, max_steps: int = norms.IMPULSE_MAX_STEPS):
    system = DiscreteSystem(consistent_chain(scheme=scheme), backend="splu")
    snaps: list = []
    full = norms.impulse_response(system, "all", tol=norms.IMPULSE_TAIL_RTOL if max_steps > 100 else 0.5,
                                  max_steps=max_steps, snapshots=snaps)
    return system, full, snaps


@pytest.fixture(scope="module")
def setup():
    return _setup("exact")


@pytest.fixture(scope="module", params=["exact", "paper-eq55"])
def short_setup(request):
    """40 impulse steps only (the paper's (55) damps little: its full response is long)."""
    return _setup(request.param, max_steps=40)


def test_snapshots_are_the_displacements_of_the_impulse_response(setup):
    """q_k = [0, I] A^k B (dense), one (n, m) block per impulse step."""
    system, full, snaps = setup
    A, B = dense_AB(system.model)
    n = system.n
    assert len(snaps) == full.steps
    X = B
    for k in range(full.steps):
        assert np.allclose(snaps[k], X[n:], rtol=0, atol=1e-12 * np.abs(B[n:]).max())
        X = A @ X


def test_basis_is_mass_orthonormal(setup):
    """ΦᵀMΦ = I (M consistent, not diagonal), and Φ spans the snapshots' dominant directions."""
    system, full, snaps = setup
    M = system.model.M
    assert sp.triu(M, 1).nnz > 0
    X = np.hstack(snaps)
    Phi, sv, k = mass_pod_basis(X.copy(), M, rtol=1e-6)
    assert Phi.shape == (system.n, k) and 0 < k < X.shape[1]
    assert np.max(np.abs(Phi.T @ (M @ Phi) - np.eye(k))) < 1e-12
    # Euclidean orthonormality is *not* what is asked (a check that the inner product matters)
    assert np.max(np.abs(Phi.T @ Phi - np.eye(k))) > 1e-3
    # singular values: Σσ² = trace(XᵀMX), and the M-orthogonal residual of X is the dropped part
    assert np.isclose(np.sum(sv**2), np.trace(X.T @ (M @ X)), rtol=1e-10)
    R = X - Phi @ (Phi.T @ (M @ X))
    assert np.isclose(np.trace(R.T @ (M @ R)), np.sum(sv[k:] ** 2), rtol=1e-3, atol=1e-14 * np.sum(sv**2))


def test_enough_snapshots_reproduce_the_impulse_response(setup):
    """Untruncated, span Φ ⊇ {q_k}: the pre-reduced model has the full Markov parameters
    Y_0 … Y_{T−1} (to rounding); from the first 3 steps only, exactly Y_0, Y_1, Y_2."""
    system, full, snaps = setup
    Y = full.markov
    scale = np.abs(Y).max()
    pre = prereduce(system, full, [s.copy() for s in snaps], rtol=1e-15)
    A0, B0 = dense_AB(pre.model)
    C0 = pre.model.output_matrix("all").toarray()
    Y0 = markov(A0, B0, C0, full.steps)
    assert np.max(np.abs(Y0 - Y)) < 1e-10 * scale
    assert pre.h2_error.relative < 1e-7

    few = norms.impulse_response(system, "all", max_steps=3, tol=0.5, snapshots=(s3 := []))
    assert few.steps == 3
    pre3 = prereduce(system, full, s3, rtol=1e-15)
    A3, B3 = dense_AB(pre3.model)
    Y3 = markov(A3, B3, pre3.model.output_matrix("all").toarray(), full.steps)
    assert np.max(np.abs(Y3[:3] - Y[:3])) < 1e-10 * scale
    assert np.max(np.abs(Y3[3:] - Y[3:])) > 1e-6 * scale  # not beyond: the test can fail


def test_lifted_bases_project_the_full_model_to_the_small_models_projection(short_setup):
    """(V_0V_1, W_0W_1) on the full model gives the small model's (A_r, B_r, C_r), for the
    backward-Euler and the continuous (ZOH design) projections, under both schemes."""
    system, full, snaps = short_setup
    pre = prereduce(system, full, [s.copy() for s in snaps], rtol=1e-8)
    rng = np.random.default_rng(0)
    V1, W1 = rng.standard_normal((2, pre.system.nx, 6))
    V, W = pre.lift(V1, W1)
    for project in (project_backward_euler, project_continuous):
        A_s, B_s, _ = project(pre.model, V1, W1)
        A_f, B_f, W_eff = project(system.model, V, W)
        assert np.allclose(A_f, A_s, rtol=1e-9, atol=1e-9 * np.abs(A_s).max())
        assert np.allclose(B_f, B_s, rtol=1e-9, atol=1e-9 * np.abs(B_s).max())
        assert np.allclose(W_eff.T @ V, np.eye(6), atol=1e-9)
    assert np.allclose(reduced_outputs(system.model, V), reduced_outputs(pre.model, V1), atol=1e-12)
    with pytest.raises(InputError):
        pre.lift(V1[:-1], W1)


@pytest.mark.parametrize("r", [4, 6])
def test_prereduced_irka_error_matches_full_irka_and_dense_stein(setup, r):
    """IRKA on a truncated pre-reduction (rtol 1e-6): its H2 error against the full model is
    close to full-size IRKA's, and the reported error equals a dense Stein computation."""
    system, full, snaps = setup
    pre = prereduce(system, full, [s.copy() for s in snaps], rtol=1e-6)
    assert pre.k < system.n
    res_full = irka(system, r, full=full)
    res_pre = lift_irka(pre, irka(pre.system, r, full=full))
    eps = pre.h2_error.relative
    assert abs(res_pre.h2_error - res_full.h2_error) <= 1e-6 * res_full.h2_error + 2 * eps
    # the reported error (impulse response of the error system) against dense Stein
    rm = make_reduced_model(system, res_pre.V, res_pre.W, "irka", design="backward-euler", coordinates="as-is")
    C_r = reduced_outputs(system.model, rm.V, "all")
    dense, _ = dense_error(system.model, rm.A, rm.B, C_r)
    reported = norms.h2_error(system, rm, full, "all").relative
    assert abs(reported - dense) <= 1e-8 * dense
    assert abs(res_pre.h2_error - dense) <= 1e-8 * dense


def test_prereduction_own_error_matches_dense_stein(setup):
    """The pre-reduced model's own H2 error (56), truncated so that it is not negligible."""
    system, full, snaps = setup
    pre = prereduce(system, full, [s.copy() for s in snaps], rtol=1e-3)
    A0, B0 = dense_AB(pre.model)
    dense, _ = dense_error(system.model, A0, B0, pre.model.output_matrix("all").toarray())
    assert 1e-6 < dense < 0.5
    assert abs(pre.h2_error.relative - dense) <= 1e-8 * dense


def test_prereduced_bt_close_to_full_bt(setup):
    """Balanced truncation of the pre-reduced model, lifted: the same H2 error as BT of the
    full model (dense Gramians on both), to the pre-reduction's error."""
    system, full, snaps = setup
    pre = prereduce(system, full, [s.copy() for s in snaps], rtol=1e-10)
    for r in (4, 8):
        bf = balanced_bases(system, r, gramians="dense")
        bp = balanced_bases(pre.system, r, gramians="dense")
        V, W = pre.lift(bp.V, bp.W)
        errs = [norms.h2_error(system, make_reduced_model(system, v, w, "bt", design="backward-euler",
                                                          coordinates="as-is"), full).relative
                for v, w in ((bf.V, bf.W), (V, W))]
        assert abs(errs[0] - errs[1]) <= 1e-6 * errs[0] + 2 * pre.h2_error.relative


def test_prereduced_model_is_a_stable_second_order_model(setup):
    """Galerkin keeps M_0, K_0 SPD, D_0 PSD; the backward-Euler model is then stable."""
    system, full, snaps = setup
    pre = prereduce(system, full, [s.copy() for s in snaps], rtol=1e-10)
    for name in ("M", "K"):
        assert np.linalg.eigvalsh(getattr(pre.model, name).toarray()).min() > 0
    assert np.linalg.eigvalsh(pre.model.D.toarray()).min() > -1e-12 * np.abs(pre.model.D.toarray()).max()
    A0, _ = dense_AB(pre.model)
    assert np.max(np.abs(np.linalg.eigvals(A0))) < 1.0


def test_prereduce_modes_and_bad_input(setup):
    system, full, snaps = setup
    assert use_prereduction("on", 10) is True and use_prereduction("off", 10**7) is False
    assert use_prereduction("auto", PREREDUCE_AUTO_MIN_STATES) is True
    assert use_prereduction("auto", PREREDUCE_AUTO_MIN_STATES - 1) is None
    with pytest.raises(InputError):
        use_prereduction("sometimes", 10)
    with pytest.raises(InputError):
        prereduce(system, full, [s[:-1] for s in snaps])
    with pytest.raises(InputError):
        mass_pod_basis(np.hstack(snaps), system.model.M, rtol=0.0)


def test_config_option():
    from pydantic import ValidationError

    from softtrack_cli.config import ReduceSection

    assert ReduceSection().prereduce == "auto"
    assert ReduceSection(prereduce="off", prereduce_rtol=1e-10).prereduce_rtol == 1e-10
    # YAML 1.1 reads unquoted on/off as booleans
    assert ReduceSection(prereduce=False).prereduce == "off" and ReduceSection(prereduce=True).prereduce == "on"
    with pytest.raises(ValidationError):
        ReduceSection(prereduce="maybe")
    with pytest.raises(ValidationError):
        ReduceSection(prereduce_max_basis=1)
