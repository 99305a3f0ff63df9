"""Stage synth-controller (method.md §6): reference models (9), checks, LMI (33'), the literal
(33), re-checks and the tracking loop (21).

Test models: the mass chain of test_observer (balanced truncation, ZOH at h = 0.04 s),
built again here so that each test file stands alone.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from softtrack_cli.errors import DesignImpossibleError, InputError
from softtrack_cli.lmi.controller import check_integral_action, design_controller, verify_controller
from softtrack_cli.lmi.controller_lmi import (
    controller_lmi_matrix,
    integrator_witness,
    literal_lmi_matrix,
    literal_witness_value,
    loop_matrices,
)
from softtrack_cli.lmi.reference import (
    continuous_poles,
    decoupled_reference,
    plant_reference,
    reference_model,
)
from softtrack_cli.lmi.verify import check_lmi
from softtrack_cli.reduction.types import ReducedModel

from chain_models import mass_chain

H = 0.04




@pytest.fixture(scope="module")
def model() -> ReducedModel:
    return mass_chain(4, inputs=(1, 3), meas=(0, 2, 3), track=(1, 3), r=6)


@pytest.fixture(scope="module")
def reference(model):
    return decoupled_reference(model)


@pytest.fixture(scope="module")
def design(model, reference):
    return design_controller(model, reference)


# ---------------------------------------------------------------------------------------
# reference models (9)
# ---------------------------------------------------------------------------------------
def test_decoupled_reference_rule(model, reference):
    r, p_t = model.r, model.C_t.shape[0]
    k = r // p_t
    assert reference.kind == "decoupled" and reference.A_s.shape == (r, r)
    assert np.allclose(reference.dc_gain, np.eye(p_t), atol=1e-12)         # unit DC gain
    # poles: 1.5 × the k slowest distinct real parts of the continuous poles
    re = np.unique(np.round(np.real(np.linalg.eigvals(model.A_cont)), 9))[::-1][:k]
    assert np.allclose(np.sort(reference.poles_cont), np.sort(1.5 * re), rtol=1e-8)
    z = np.sort(np.real(np.linalg.eigvals(reference.A_s)))
    assert np.allclose(z, np.sort(np.tile(np.exp(reference.poles_cont * model.h), p_t)),
                       rtol=1e-6)
    # decoupled: every Markov parameter C A^j B is diagonal
    Aj = np.eye(r)
    for _ in range(6):
        G = reference.C_s @ Aj @ reference.B_s
        assert np.allclose(G - np.diag(np.diag(G)), 0, atol=1e-14)
        Aj = Aj @ reference.A_s


def test_fastest_rule_and_order_check(model):
    # p_t = 3 → chains of k = 2 lags, from 3 distinct real parts: the two rules differ
    re = 1.5 * np.unique(np.round(np.real(np.linalg.eigvals(model.A_cont)), 9))
    assert re.size == 3
    fast = decoupled_reference(model, p_t=3, pole_choice="fastest")
    slow = decoupled_reference(model, p_t=3)
    assert np.allclose(np.sort(fast.poles_cont), re[:2], rtol=1e-8)
    assert np.allclose(np.sort(slow.poles_cont), re[1:], rtol=1e-8)
    with pytest.raises(DesignImpossibleError, match="multiple"):
        decoupled_reference(model, p_t=4)                                  # 6 % 4 ≠ 0


def test_continuous_poles_from_discrete_models(model):
    lam = np.sort_complex(np.linalg.eigvals(model.A_cont))
    zoh = ReducedModel(A=model.A, B=model.B, C_m=model.C_m, C_t=model.C_t, V=model.V,
                       W=model.W, h=model.h, method="bt", design="zoh")
    # ZOH: real parts are exact; a mode above Nyquist (here 15.3 Hz > 12.5 Hz) aliases
    assert np.allclose(np.sort(continuous_poles(zoh).real), np.sort(lam.real), rtol=1e-9)
    assert np.max(np.abs(lam.imag)) > np.pi / model.h
    assert np.max(np.abs(continuous_poles(zoh).imag)) <= np.pi / model.h
    A_be = np.linalg.inv(np.eye(model.r) - model.h * model.A_cont)        # backward Euler
    be = ReducedModel(A=A_be, B=model.B, C_m=model.C_m, C_t=model.C_t, V=model.V, W=model.W,
                      h=model.h, method="bt", design="backward-euler")
    assert np.allclose(np.sort_complex(continuous_poles(be)), lam, rtol=1e-9)


def test_plant_reference(model):
    ref = reference_model(model, "plant")
    assert ref.kind == "plant"
    assert np.array_equal(ref.A_s, model.A) and np.array_equal(ref.B_s, model.B)
    assert np.array_equal(ref.C_s, model.C_t)
    with pytest.raises(InputError):
        reference_model(model, "nonsense")


# ---------------------------------------------------------------------------------------
# checks before any LMI
# ---------------------------------------------------------------------------------------
def test_integral_action_checks(model):
    check_integral_action(model.A, model.B, model.C_t)
    C3 = np.vstack([model.C_t, model.C_m[:1]])
    with pytest.raises(DesignImpossibleError, match="p_t = 3"):
        check_integral_action(model.A, model.B, C3)
    C2 = np.vstack([model.C_t[0], model.C_t[0]])                          # the same output twice
    with pytest.raises(DesignImpossibleError, match="not stabilisable"):
        check_integral_action(model.A, model.B, C2)


def test_decay_rate_beyond_the_reference_model_is_refused(model, reference):
    rho_s = np.max(np.abs(np.linalg.eigvals(reference.A_s)))
    with pytest.raises(DesignImpossibleError, match="reference model"):
        design_controller(model, reference, alpha_c=1 - rho_s ** 2 + 1e-3,
                          solver="no-such-solver")                       # refused before any LMI


# ---------------------------------------------------------------------------------------
# (33'): re-checks, decay rate, gain bound, ISS meaning, tracking
# ---------------------------------------------------------------------------------------
def test_design_is_reverified_from_its_stored_matrices(design):
    lmi, gain = verify_controller(design)
    for check in (lmi, gain):
        assert check.eigenvalue.passed and check.rump.passed, check
        assert check.rump.margin_proved >= check.rump.margin_required > 0
    assert design.verified and design.status == "optimal"
    G = design.loop.A_c - design.loop.B_bar @ design.K_c
    assert np.max(np.abs(np.linalg.eigvals(G))) < np.sqrt(1 - design.alpha_c)


def test_gain_blocks_and_bound(model, design):
    r = model.r
    assert np.array_equal(design.K_c[:, :r], design.L)
    assert np.allclose(design.K_c[:, r:2 * r], design.L + design.L_star, rtol=0, atol=1e-12)
    assert np.array_equal(design.K_c[:, 2 * r:], design.L_i)
    assert np.linalg.eigvalsh(design.X_t)[0] >= 1 - 1e-6                 # normalisation X ⪰ I
    BK = model.B @ design.K_c
    assert np.linalg.norm(BK, 2) < np.sqrt(design.kappa_c)               # ‖B_r K_c‖ < √κ_c


def test_iss_inequality_on_random_vectors(design):
    """ΔV ≤ −α V − ‖C̃z‖²/μ + β‖w‖² + ω‖s‖² + γ‖ε‖² with V = zᵀX⁻¹z, from (33')'s meaning."""
    lp = design.loop
    P = np.linalg.inv(design.X_t)
    G = lp.A_c - lp.B_bar @ design.K_c
    rng = np.random.default_rng(3)
    for _ in range(200):
        z = rng.standard_normal(G.shape[0]) * rng.uniform(0.01, 10)
        w = rng.standard_normal(lp.B_bar.shape[1]) * rng.uniform(0.01, 10)
        s = rng.standard_normal(lp.B_s.shape[1]) * rng.uniform(0.01, 10)
        e = rng.standard_normal(lp.B_eps.shape[1]) * rng.uniform(0.01, 10)
        zp = G @ z + lp.B_bar @ w + lp.B_s @ s + lp.B_eps @ e
        ey = lp.C_tilde @ z
        lhs = zp @ P @ zp - (1 - design.alpha_c) * z @ P @ z + ey @ ey / design.mu
        assert lhs < design.beta_t * w @ w + design.omega_t * s @ s + design.gamma_t * e @ e


def test_integral_action_tracks_the_reference_exactly(model, reference, design):
    """Constant s*: the nominal loop's steady state has y_t = y_t* = s* (unit DC gain)."""
    lp = design.loop
    G = lp.A_c - lp.B_bar @ design.K_c
    s = np.array([0.01, -0.004])
    z_ss = np.linalg.solve(np.eye(G.shape[0]) - G, lp.B_s @ s)
    r = model.r
    x_r = z_ss[:r] + z_ss[r:2 * r]
    assert np.allclose(lp.C_tilde @ z_ss, 0, atol=1e-14)
    assert np.allclose(model.C_t @ x_r, s, rtol=1e-9)
    # and the loop gets there: simulate 20 s
    z = np.zeros(G.shape[0])
    for _ in range(500):
        z = G @ z + lp.B_s @ s
    assert np.allclose(model.C_t @ (z[:r] + z[r:2 * r]), s, rtol=1e-6)


def test_loop_matrices_of_21(model, reference):
    lp = loop_matrices(model.A, model.B, model.C_t, reference)
    r, p = model.r, model.C_t.shape[0]
    # one step of (21) against the definitions: e_t = x_r − x_r*, x_i⁺ = x_i + y_t − y_t*
    rng = np.random.default_rng(4)
    x, xs, xi = rng.standard_normal(r), rng.standard_normal(r), rng.standard_normal(p)
    u, s = rng.standard_normal(model.m), rng.standard_normal(p)
    eps = rng.standard_normal(r - model.m)
    Bp = lp.B_eps[:r]
    x1 = model.A @ x + model.B @ u + Bp @ eps
    xs1 = reference.A_s @ xs + reference.B_s @ s
    xi1 = xi + model.C_t @ x - reference.C_s @ xs
    z = np.concatenate([x - xs, xs, xi])
    z1 = lp.A_c @ z + lp.B_bar @ u + lp.B_s @ s + lp.B_eps @ eps
    assert np.allclose(z1, np.concatenate([x1 - xs1, xs1, xi1]), atol=1e-13)
    assert np.allclose(lp.C_tilde @ z, model.C_t @ x - reference.C_s @ xs, atol=1e-14)
    full = loop_matrices(model.A, model.B, model.C_t, reference, uncertainty="full")
    assert np.array_equal(full.B_eps[:r], np.eye(r)) and not np.any(full.B_eps[r:])


def test_options_effort_penalty_full_uncertainty_feedforward(model):
    ref = plant_reference(model)
    d = design_controller(model, ref, rho_u=1e-3, uncertainty="full", feedforward=True)
    assert d.verified
    assert np.array_equal(d.feedforward, np.eye(model.m))
    assert not np.any(d.loop.B_s[:model.r])           # B_r N − B_r* = 0 for the plant model
    lmi, gain = verify_controller(d)
    assert lmi.passed and gain.passed
    n_no_effort = controller_lmi_matrix(d.loop, d.X_t, d.K_c, alpha_c=d.alpha_c,
                                        beta_t=d.beta_t, omega_t=d.omega_t,
                                        gamma_t=d.gamma_t, mu=d.mu).shape[0]
    assert lmi.eigenvalue.size == n_no_effort + model.m   # the ρ_u Y rows and their −μI block


# ---------------------------------------------------------------------------------------
# the paper's literal (33): infeasible with the integrator
# ---------------------------------------------------------------------------------------
def test_block_diagonal_33_has_a_witness_of_infeasibility(model, reference):
    lp = loop_matrices(model.A, model.B, model.C_t, reference)
    r, p = model.r, model.C_t.shape[0]
    rng = np.random.default_rng(5)
    v = integrator_witness(lp)
    x_i = v[2 * r:2 * r + p]
    for alpha in (0.0, 0.05, 0.3):
        for _ in range(20):
            blocks = []
            for n in (r, r, p):
                F = rng.standard_normal((n, n))
                blocks.append(F @ F.T + rng.uniform(0.01, 10) * np.eye(n))
            X = sla.block_diag(*blocks)
            K = rng.standard_normal((model.m, 2 * r + p)) * rng.uniform(0.1, 1e3)
            scal = dict(beta_t=rng.uniform(0.1, 50), omega_t=rng.uniform(0.1, 50),
                        gamma_t=rng.uniform(0.1, 50), mu=rng.uniform(0.1, 50))
            val = literal_witness_value(lp, X, K, alpha_c=alpha, **scal)
            expected = alpha * x_i @ blocks[2] @ x_i
            assert val == pytest.approx(expected, rel=1e-9, abs=1e-9 * np.abs(X).max())
            assert val >= -1e-9 * np.abs(X).max()
            M = literal_lmi_matrix(lp, X, K, alpha_c=alpha, **scal)
            assert not check_lmi("(33)", M, 0.0).eigenvalue.passed


def test_block_diagonal_33_is_refused(model, reference):
    with pytest.raises(DesignImpossibleError, match="block-diagonal"):
        design_controller(model, reference, structure="block-diagonal")


def test_an_infeasible_33_says_what_to_relax(model, reference):
    """X_t held at t I (condition bound 1.01) leaves (33'') infeasible; the default
    (structured) solver proves it and its refusal names the parameters to relax, as the
    cvxpy path's does."""
    with pytest.raises(DesignImpossibleError, match="infeasible.*lower α_c .* raise κ_c .*condition_bound, now 1.01"):
        design_controller(model, reference, condition_bound=1.01)
