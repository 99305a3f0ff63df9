"""Stage synth-observer (method.md §5): detectability, LMI (29), re-checks, observer behaviour.

Test models: a chain of masses and springs with Rayleigh damping, forces as inputs and mass
positions as outputs, reduced by balanced truncation of the continuous model and discretised
by zero-order hold at h = 0.04 s (the tool's default design path, method.md §8).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from softtrack_cli.errors import DesignImpossibleError, NumericalError
from softtrack_cli.lmi.observer import (
    check_detectability,
    design_observer,
    extended_model,
    orthonormal_complement,
    verify_observer,
)
from softtrack_cli.reduction.types import ReducedModel

from chain_models import mass_chain

H = 0.04




@pytest.fixture(scope="module")
def model() -> ReducedModel:
    return mass_chain(4, inputs=(1, 3), meas=(0, 2, 3), track=(1, 3), r=6)


@pytest.fixture(scope="module")
def design(model):
    return design_observer(model, alpha_o=0.15)


# ---------------------------------------------------------------------------------------
def test_extended_model_structure():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((5, 5)) * 0.3
    B, C = rng.standard_normal((5, 2)), rng.standard_normal((3, 5))
    A_o, B_o, C_o = extended_model(A, B, C, q_d=2)
    assert A_o.shape == (11, 11) and B_o.shape == (11, 2) and C_o.shape == (3, 11)
    assert np.array_equal(A_o[:5, 5:7], B) and not np.any(A_o[:5, 7:])
    J = A_o[5:, 5:]
    assert np.array_equal(J, np.kron(np.eye(3) + np.eye(3, k=1), np.eye(2)))
    assert np.array_equal(C_o[:, :5], C) and not np.any(C_o[:, 5:])
    # eigenvalues: those of A and 1 with multiplicity (q_d + 1) m
    lam = np.linalg.eigvals(A_o)
    assert np.sum(np.abs(lam - 1) < 1e-4) == 6


def test_complement_is_orthonormal(model):
    Bp = orthonormal_complement(model.B)
    assert Bp.shape == (6, 4)
    assert np.allclose(Bp.T @ model.B, 0, atol=1e-14)
    assert np.allclose(Bp.T @ Bp, np.eye(4), atol=1e-14)


def test_fewer_measurements_than_cables_is_refused_before_any_lmi():
    four_cables = mass_chain(5, inputs=(0, 1, 3, 4), meas=(1, 2, 4), track=(4,), r=8)
    with pytest.raises(DesignImpossibleError, match=r"3 < m = 4") as info:
        check_detectability(four_cables.A, four_cables.B, four_cables.C_m)
    assert "cable displacements" in str(info.value)
    # the design refuses it before touching a solver: an unknown solver name would
    # otherwise raise ConfigError at the first LMI
    with pytest.raises(DesignImpossibleError, match="DC gain"):
        design_observer(four_cables, solver="no-such-solver")


def test_rank_deficient_dc_gain_is_refused_by_conditioning(model):
    C = model.C_m.copy()
    C[1] = C[0] * (1 + 1e-9)               # three outputs, but only two independent ones ...
    C[2] = C[0] * (1 - 1e-9)               # ... nearly: rank 3 exactly, not by conditioning
    with pytest.raises(DesignImpossibleError, match="conditioning"):
        check_detectability(model.A, model.B, C)


def test_unobservable_unstable_mode_is_refused(model):
    r = model.r
    A = sla.block_diag(model.A, [[1.05]])
    B = np.vstack([model.B, np.zeros((1, model.m))])
    C = np.hstack([model.C_m, np.zeros((model.C_m.shape[0], 1))])
    with pytest.raises(DesignImpossibleError, match=r"λ = 1\.05"):
        check_detectability(A, B, C)
    # observable, it passes
    C2 = C.copy()
    C2[0, r] = 1.0
    rep = check_detectability(A, B, C2)
    assert np.any(np.isclose(rep.modes_checked, 1.05))


def test_design_is_reverified_from_its_stored_matrices(design):
    for check in verify_observer(design):
        assert check.eigenvalue.passed, check
        assert check.rump.passed, check
        assert check.rump.margin_proved >= check.rump.margin_required > 0
    assert design.verified and design.status == "optimal"
    A_cl = design.A_o - design.K_o @ design.C_o
    rho = np.max(np.abs(np.linalg.eigvals(A_cl)))
    assert rho == pytest.approx(design.spectral_radius, rel=1e-12)
    assert rho < np.sqrt(1 - design.alpha_o)


def test_gain_bound_holds(design):
    kappa = design.kappa
    Kd, Pd = design.K_o_design, design.P_o_design
    assert np.linalg.eigvalsh(Pd)[0] >= 1 - 1e-6                       # normalisation P' ⪰ I
    assert np.linalg.eigvalsh(Kd.T @ Pd @ Kd)[-1] < kappa              # K'ᵀP'K' ≺ κI
    assert np.linalg.norm(Kd, 2) < np.sqrt(kappa)
    # the same bound in the model's coordinates (a congruence of it)
    K, P = design.K_o, design.P_o
    assert np.linalg.eigvalsh(K.T @ P @ K)[-1] < kappa


def test_iss_inequality_on_random_vectors(design):
    """V = eᵀPe satisfies V(e⁺) − (1−α)V(e) − γ‖ε‖² < 0 along (14), from the LMI's meaning."""
    rng = np.random.default_rng(1)
    A_cl = design.A_o - design.K_o @ design.C_o
    P, E = design.P_o, design.E
    for _ in range(200):
        e = rng.standard_normal(P.shape[0]) * rng.uniform(0.01, 10)
        eps = rng.standard_normal(E.shape[1]) * rng.uniform(0.01, 10)
        ep = A_cl @ e + E @ eps
        assert ep @ P @ ep - (1 - design.alpha_o) * e @ P @ e - design.gamma_o * eps @ eps < 0


def test_coordinates_change_is_exact(design):
    R = design.d_basis
    T = sla.block_diag(np.eye(design.A_o.shape[0] - R.shape[0]), R)
    assert np.allclose(T @ design.K_o, design.K_o_design, rtol=1e-10, atol=1e-12)
    assert np.allclose(T.T @ design.P_o_design @ T, design.P_o, rtol=1e-10)
    # the design-coordinate loop has the same spectrum
    r = design.A_o.shape[0] - R.shape[0]
    Q = np.linalg.qr(design.B_o[:r])[0]
    A_od, _, C_od = extended_model(design.A_o[:r, :r], Q, design.C_o[:, :r])
    lam1 = np.sort_complex(np.linalg.eigvals(design.A_o - design.K_o @ design.C_o))
    lam2 = np.sort_complex(np.linalg.eigvals(A_od - design.K_o_design @ C_od))
    assert np.allclose(lam1, lam2, atol=1e-9)


def test_tie_breaker_trades_gamma_for_gain(model):
    """Scalarised bi-objective: a larger weight gives a smaller ‖K̃'‖ and a larger γ_o."""
    lo = design_observer(model, alpha_o=0.15, gain_weight=1e-2)
    hi = design_observer(model, alpha_o=0.15, gain_weight=1.0)

    def kt_norm(d):
        return np.linalg.norm(d.P_o_design @ d.K_o_design, "fro")

    assert kt_norm(hi) < kt_norm(lo)
    assert hi.gamma_o > lo.gamma_o * (1 - 1e-6)
    assert lo.gamma_o >= 1 - 1e-6                      # γ_o ≥ 1 with P' ⪰ I, orthonormal E


def test_constant_disturbance_is_reconstructed(model, design):
    """q_d = 0: a constant unknown input d_u is estimated exactly in steady state."""
    A, B, C = model.A, model.B, model.C_m
    d = np.array([0.3, -0.2])
    x = np.zeros(model.r)
    xh = np.zeros(design.A_o.shape[0])
    for k in range(400):
        u = 0.1 * np.sin(0.3 * k) * np.ones(model.m)
        y = C @ x
        xh = design.A_o @ xh + design.B_o @ u + design.K_o @ (y - design.C_o @ xh)
        x = A @ x + B @ (u + d)
    assert np.allclose(xh[model.r:], d, atol=1e-8)
    assert np.allclose(xh[:model.r], x, atol=1e-8)


def test_ramp_disturbance_needs_q_d_1(model):
    obs = design_observer(model, alpha_o=0.15, q_d=1)
    assert obs.verified and obs.A_o.shape[0] == model.r + 2 * model.m
    A, B, C = model.A, model.B, model.C_m
    x = np.zeros(model.r)
    xh = np.zeros(obs.A_o.shape[0])
    slope = np.array([0.01, 0.02])
    for k in range(500):
        d = slope * k
        y = C @ x
        xh = obs.A_o @ xh + obs.B_o @ np.zeros(model.m) + obs.K_o @ (y - obs.C_o @ xh)
        x = A @ x + B @ d
    # the estimate of d at step k+1 is d̂ + d̂' (the state of the integrator chain)
    assert np.allclose(xh[model.r:model.r + 2], slope * 500, rtol=1e-6)
    assert np.allclose(xh[model.r + 2:], slope, rtol=1e-6)


def test_alpha_search_finds_the_feasibility_edge(model):
    obs = design_observer(model, alpha_o=None, alpha_backoff=0.8)
    assert obs.alpha_o_max is not None and 0 < obs.alpha_o_max < 1
    assert obs.alpha_o == pytest.approx(0.8 * obs.alpha_o_max)
    assert obs.verified
    assert obs.spectral_radius < np.sqrt(1 - obs.alpha_o)
    # beyond the edge (plus the bisection tolerance) the LMI has no solution
    with pytest.raises((DesignImpossibleError, NumericalError)):
        design_observer(model, alpha_o=min(obs.alpha_o_max + 5e-3, 0.999))


def test_the_structured_solver_reaches_the_same_optimum_and_its_design_verifies(model):
    """(29) through lmi/structured.py (the Kronecker Schur complement, the Frobenius tie-break
    as a second-order-cone epigraph) against CVXOPT through cvxpy: the same problem, so the
    same optimum γ_o + w‖K̃‖_F to the solvers' tolerance, and a design that passes every
    re-check from its stored matrices."""
    a = design_observer(model, alpha_o=0.15, solver="cvxopt")
    b = design_observer(model, alpha_o=0.15, solver="structured")
    assert b.solver == "structured" and b.verified
    obj = lambda d: d.gamma_o + d.gain_weight * np.linalg.norm(d.P_o_design @ d.K_o_design, "fro")  # noqa: E731
    assert abs(obj(b) - obj(a)) <= 1e-3 * obj(a)
    assert b.spectral_radius < np.sqrt(1 - b.alpha_o)
