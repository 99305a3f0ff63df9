"""Exact reference shaping (method.md §6b, lmi/shaping.py): the reference model driven by the
shaped s* reproduces the wanted trajectory to rounding, from its first sample to the end of the
horizon; the stated bound (S3) on s* holds; the tension limits are met with the internal rows;
what cannot be reproduced is said.

Models: the decoupled chains of lmi/reference.py (direct: no finite zeros; zero-order hold:
sampling zeros outside the unit circle), the zero-order-hold design model of the test beam
(test_closed_loop.py), and small systems with a known zero.
"""

from __future__ import annotations

import numpy as np
import pytest

from softtrack_cli.errors import DesignImpossibleError, InputError
from softtrack_cli.lmi.reference import decoupled_reference, plant_reference
from softtrack_cli.lmi.shaping import (
    exact_inverse,
    first_violation,
    inverse_bound,
    inverse_system,
    relative_degree,
    shape,
)
from softtrack_cli.simulate.trajectories import figure8_path, lead_in, move_path
from test_closed_loop import H, beam, continuous_bt  # noqa: E402


@pytest.fixture(scope="module")
def beam_model():
    _, mech = beam()
    return continuous_bt(mech, 8)


def smooth_wanted(p_t: int, n_rest: int = 5, T: float = 4.0, h: float = H) -> np.ndarray:
    """A figure-8 on the first two outputs after a C² lead-in from rest, others 0."""
    path, (p0, v0, a0) = figure8_path((2e-3, 1e-3), 2.0, T / 2.0, h)
    full = np.vstack([np.zeros((n_rest, 2)), lead_in(p0, v0, a0, 0.5, h), path])
    W = np.zeros((full.shape[0], p_t))
    W[:, :2] = full
    return W


def replay(A, B, C, S):
    x = np.zeros(A.shape[0])
    out = [C @ x]
    for s in S:
        x = A @ x + B @ s
        out.append(C @ x)
    return np.array(out)


@pytest.mark.parametrize("discretisation, kappa", [("direct", 4)])
def test_the_direct_chains_are_inverted_exactly_with_k_samples_of_preview(beam_model, discretisation, kappa):
    ref = decoupled_reference(beam_model, discretisation=discretisation)
    inv = inverse_system(ref.A_s, ref.B_s, ref.C_s)
    assert inv.kappa == kappa == beam_model.r // 2
    # no finite zeros: A_z is nilpotent (its computed eigenvalues are ~ε^(1/k), so check A_z^k)
    Az_k = np.linalg.matrix_power(inv.A_z, kappa)
    assert np.linalg.norm(Az_k) <= 1e-10 * max(np.linalg.norm(inv.A_z), 1.0) ** kappa
    W = smooth_wanted(2)
    S, X = exact_inverse(ref.A_s, ref.B_s, ref.C_s, W, inv)
    Y = replay(ref.A_s, ref.B_s, ref.C_s, S)
    scale = np.abs(W).max()
    assert np.abs(Y - W).max() <= 1e-12 * scale           # every sample, first and last included
    assert np.abs(Y[-1] - W[-1]).max() <= 1e-12 * scale and np.abs(Y[:kappa]).max() == 0.0


def test_the_zoh_chains_have_a_sampling_zero_outside_the_unit_circle(beam_model):
    ref = decoupled_reference(beam_model, discretisation="zoh")
    inv = inverse_system(ref.A_s, ref.B_s, ref.C_s)
    assert inv.zero_radius > 1.5 and not inv.bounded      # about 9.9 for four lags: the inverse diverges
    sh = shape(ref.A_s, ref.B_s, ref.C_s, smooth_wanted(2))
    assert sh.method == "least-squares" and not sh.exact


def test_the_design_model_is_inverted_exactly_from_the_first_sample(beam_model):
    ref = plant_reference(beam_model, "model-following")
    inv = inverse_system(ref.A_s, ref.B_s, ref.C_s)
    assert inv.kappa == 1 and inv.bounded
    W = smooth_wanted(2)
    sh = shape(ref.A_s, ref.B_s, ref.C_s, W)
    assert sh.exact and sh.method == "exact" and sh.preview == 1
    Y = replay(ref.A_s, ref.B_s, ref.C_s, sh.s_star)
    assert np.abs(Y - W).max() <= 1e-12 * np.abs(W).max()
    np.testing.assert_allclose(sh.y_ref, Y, rtol=0, atol=1e-14 * np.abs(W).max())


def test_the_stated_bound_of_s_star_holds_and_the_identity_behind_it(beam_model):
    ref = plant_reference(beam_model, "model-following")
    inv = inverse_system(ref.A_s, ref.B_s, ref.C_s)
    for W in (smooth_wanted(2), smooth_wanted(2, T=1.0)):
        S, _ = exact_inverse(ref.A_s, ref.B_s, ref.C_s, W, inv)
        s_max = np.linalg.norm(S, axis=1).max()
        fine = inverse_bound(inv, W)
        coarse = (inv.dc_inverse_norm * np.linalg.norm(W, axis=1).max()
                  + inv.difference_gain * np.linalg.norm(np.diff(W, axis=0), axis=1).max())
        assert s_max <= fine <= coarse * (1 + 1e-12)
        # (S2): s*_k = G(1)⁻¹ w_{k+1} − Σ_i R_i Δw_{k−i} (κ = 1), tails summed to their end
        k = W.shape[0] // 2
        dW = np.diff(W, axis=0)
        rhs = inv.dc_inverse @ W[k + 1] - sum(inv.tails[i] @ dW[k - i] for i in range(min(k + 1, len(inv.tails))))
        np.testing.assert_allclose(S[k], rhs, rtol=1e-8, atol=1e-10 * np.abs(S).max())


def test_a_trajectory_that_does_not_start_at_rest_is_refused(beam_model):
    ref = decoupled_reference(beam_model, discretisation="direct")
    W = smooth_wanted(2, n_rest=0)
    W[1:3, 0] += 1e-4                                   # moving within the preview window
    with pytest.raises(InputError, match="at rest for its first 4"):
        shape(ref.A_s, ref.B_s, ref.C_s, W)


def test_internal_rows_keep_the_tensions_within_the_limits():
    """Three cables, two outputs wanted and one internal row: a fast move that needs a cable to
    release more than its pretension is reshaped through the internal row, exactly."""
    rng = np.random.default_rng(3)
    r, m = 9, 3
    A = np.diag([0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1]) + 0.01 * rng.standard_normal((r, r))
    B = rng.standard_normal((r, m))
    C = rng.standard_normal((m, r))
    inv = inverse_system(A, B, C)
    assert inv.bounded                       # this seed gives a minimum-phase system
    W = np.zeros((58, m))
    W[5:, :2] = move_path(np.zeros(2), [1.0, -0.5], 2 * 0.04, 2.0, 0.04)
    S0, _ = exact_inverse(A, B, C, W, inv)
    lo = np.full(m, -0.8 * np.abs(S0).max())
    hi = np.full(m, 3 * np.abs(S0).max())
    assert first_violation(S0, (lo, hi)) is not None
    sh = shape(A, B, C, W, internal=(2,), limits=(lo, hi), margin=0.01)
    assert sh.method == "exact, internal rows within the limits" and sh.violation is None
    assert np.all(sh.s_star >= lo + 0.01 - 1e-9) and np.all(sh.s_star <= hi - 0.01 + 1e-9)
    Y = replay(A, B, C, sh.s_star)
    assert np.abs(Y[:, :2] - W[:, :2]).max() <= 1e-10 * np.abs(W).max()   # the wanted rows exactly
    # impossible without internal rows: the first violation is named
    sh2 = shape(A, B, C, W, limits=(lo, hi))
    k, j, excess = sh2.violation
    assert excess > 0 and (S0[k, j] < lo[j] or S0[k, j] > hi[j])
    assert first_violation(S0[:k], (lo, hi)) is None


def test_a_non_minimum_phase_model_is_shaped_by_least_squares_and_says_so():
    # x⁺ = A x + B u, y = C x with a transmission zero at z = 2
    A = np.array([[0.5, 0.0], [0.0, 0.3]])
    B = np.array([[1.0], [1.0]])
    # G(z) = c1/(z−0.5) + c2/(z−0.3); zero where c1 (z−0.3) + c2 (z−0.5) = 0
    c1, c2 = 1.0, -(2 - 0.3) / (2 - 0.5)
    C = np.array([[c1, c2]])
    inv = inverse_system(A, B, C)
    assert abs(inv.zero_radius - 2.0) < 1e-12 and not inv.bounded
    W = np.zeros((80, 1))
    W[5:, 0] = move_path(np.zeros(1), [1.0], 0.4, 3.0, 0.04)[:75, 0]
    sh = shape(A, B, C, W, limits=(np.array([-50.0]), np.array([50.0])))
    assert sh.method == "least-squares" and not sh.exact
    assert "transmission zero" in sh.info["why"]


def test_relative_degree_and_no_inverse():
    A = np.diag([0.5, 0.2])
    B = np.array([[1.0], [0.0]])
    C = np.array([[0.0, 1.0]])            # the output never sees the input
    assert relative_degree(A, B, C) is None
    with pytest.raises(DesignImpossibleError, match="relative degree"):
        inverse_system(A, B, C)
