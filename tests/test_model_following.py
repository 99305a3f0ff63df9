"""The model-following law (method.md §6b): its error dynamics are undriven, its LMI and its
certificate are re-proved from the stored matrices, and it tracks on the full-order plant.

Test model: the beam of test_closed_loop.py (two cables, tip.x and tip.y tracked, r = 8, ZOH).
"""

from __future__ import annotations

import numpy as np
import pytest

from softtrack_cli.lmi.certificate import certify_iss
from softtrack_cli.lmi.closed_loop import build_closed_loop, reference_state_gain
from softtrack_cli.lmi.controller import design_controller, verify_controller
from softtrack_cli.lmi.iss_verify import verify_iss
from softtrack_cli.lmi.loop import loop_design
from softtrack_cli.lmi.observer import design_observer
from softtrack_cli.lmi.reference import plant_reference
from softtrack_cli.simulate.closed_loop import ActuatorLimits, simulate_closed_loop
from softtrack_cli.simulate.loop_plants import FullOrderPlant, ReducedPlant
from softtrack_cli.simulate.scenarios import shape_reference
from softtrack_cli.simulate.trajectories import figure8_path
from softtrack_cli.simulate.scenarios import trajectory_scenario
from test_closed_loop import H, beam, continuous_bt  # noqa: E402


@pytest.fixture(scope="module")
def mf_loop():
    _, mech = beam()
    red = continuous_bt(mech, 8)
    obs = design_observer(red)
    ref = plant_reference(red, "model-following")
    ctl = design_controller(red, ref, alpha_c=0.3)
    return mech, red, ctl, loop_design(red, obs, ctl, ref)


def figure8(names):
    path, start = figure8_path((4e-4, 2e-4), 2.0, 2.0, H)
    return trajectory_scenario(names, ["tip.x", "tip.y"], path, H, start_state=start, lead=0.2,
                               lead_in=0.6, name="f8")


def test_the_law_is_error_feedback_with_the_shaped_feedforward(mf_loop):
    mech, red, ctl, design = mf_loop
    assert design.follows_model
    np.testing.assert_array_equal(design.L_star, -design.L)
    np.testing.assert_array_equal(design.feedforward, np.eye(red.m))
    np.testing.assert_array_equal(design.A_s, red.A)
    assert ctl.omega_t == 0.0 and ctl.loop.B_s.shape[1] == 0    # no s* in the error loop
    lmi, gain = verify_controller(ctl)
    assert lmi.passed and gain.passed
    assert ctl.spectral_radius < np.sqrt(1 - ctl.alpha_c)


def test_on_the_design_model_the_tip_is_the_reference_output_to_rounding(mf_loop):
    mech, red, _, design = mf_loop
    sc = figure8(mech.tracked_names)
    sh = shape_reference(design, sc.wanted, ActuatorLimits.unlimited(red.m))
    assert sh.exact
    res = simulate_closed_loop(design, ReducedPlant(red), sh.s_star, ActuatorLimits.unlimited(red.m))
    scale = np.abs(sc.wanted).max()
    assert np.abs(res.y_ref - sc.wanted).max() <= 1e-12 * scale          # the shaping
    assert np.abs(res.y_t - res.y_ref).max() <= 1e-12 * scale            # the undriven error
    np.testing.assert_allclose(res.x_i, 0.0, atol=1e-12 * scale)         # the integrator never moves
    np.testing.assert_allclose(res.u_command, sh.s_star, rtol=0, atol=1e-10 * np.abs(sh.s_star).max())


def test_the_certificate_is_reproved_from_the_stored_matrices(mf_loop):
    mech, red, _, design = mf_loop
    sc = figure8(mech.tracked_names)
    sh = shape_reference(design, sc.wanted, ActuatorLimits.unlimited(red.m))
    x_bar = float(np.max(np.linalg.norm(sh.x_star, axis=1)))
    s_bar = float(np.max(np.linalg.norm(sh.s_star, axis=1)))
    eta = 0.02
    cert = certify_iss(design, eta, s_bar, workspace_level=10.0, reference_state_bound=x_bar)
    assert cert.proved
    # the error loop: ξ = (e_t, x_i, e_o), no reference input, ρ(G) < 1
    loop = build_closed_loop(design)
    assert loop.G.shape[0] == red.r + design.p_t + design.n_observer and loop.B_tilde.shape[1] == 0
    # re-verified from the stored P, Q, α, γ with the stated κ
    ver = verify_iss(design, cert.P, cert.alpha, cert.gamma, cert.omega, cert.kappa_tight,
                     cert.kappa_paper, Q=cert.Q)
    assert ver.passed("tight")
    r_e = cert.info["error_radius_sq"]["tight"]
    assert np.isclose(cert.radius_sq_tight, (x_bar + np.sqrt(r_e)) ** 2, rtol=1e-12)
    # the error radius is the (35) radius γη²/(κα) and does not depend on s̄
    cert0 = certify_iss(design, eta, 10 * s_bar, workspace_level=10.0, reference_state_bound=0.0)
    assert np.isclose(cert0.radius_sq_tight, r_e, rtol=1e-9)
    # any reference with ‖s*‖ ≤ s̄ stays within s̄ Σ‖A_r^j B_r‖
    assert x_bar <= s_bar * reference_state_gain(design) * (1 + 1e-12)


def test_the_feedback_removes_what_the_feedforward_gets_wrong_on_the_full_order_plant(mf_loop):
    """On the accurate plant (and on one 15 % stiffer than the design model) the feedforward
    alone misses the figure-8 by the design model's own error; closing the loop reduces it, and
    the integrator removes the static error of the final hold."""
    from softtrack_cli.simulate.closed_loop import simulate_open_loop

    mech, red, _, design = mf_loop
    sc = figure8(mech.tracked_names)
    limits = ActuatorLimits.unlimited(red.m)
    hold = np.zeros((60, sc.wanted.shape[1]))            # 2.4 s at rest after the figure
    wanted = np.vstack([sc.wanted, hold + sc.wanted[-1]])
    s_star = shape_reference(design, wanted, limits).s_star
    for factor in (1.0, 1.15):
        _, m2 = beam(stiffness_factor=factor)
        plant = FullOrderPlant.accurate(m2, H)
        cl = simulate_closed_loop(design, plant, s_star, limits)
        ol = simulate_open_loop(plant, s_star, limits)
        err = lambda r: float(np.sqrt(np.mean(np.sum((r.y_t[sc.start:] - wanted[sc.start:]) ** 2, axis=1))))  # noqa: E731
        assert err(cl) < err(ol)


def test_the_integrator_removes_the_static_error_of_a_stiffer_robot(mf_loop):
    from softtrack_cli.simulate.closed_loop import simulate_open_loop
    from softtrack_cli.simulate.scenarios import point_to_point

    mech, red, _, design = mf_loop
    limits = ActuatorLimits.unlimited(red.m)
    sc = point_to_point(mech.tracked_names, [[0.0, 4e-4, 0.0]], H, hold=6.0, move_time=0.2)
    s_star = shape_reference(design, sc.wanted, limits).s_star
    _, m2 = beam(stiffness_factor=1.15)
    plant = FullOrderPlant.accurate(m2, H)
    cl = simulate_closed_loop(design, plant, s_star, limits)
    ol = simulate_open_loop(plant, s_star, limits)
    static_ol = np.abs(ol.y_t[-1] - sc.wanted[-1]).max()
    assert static_ol > 0.05 * 4e-4                        # the feedforward alone: the stiffness error
    assert np.abs(cl.y_t[-1] - sc.wanted[-1]).max() < 1e-3 * 4e-4
