"""The designed loop on a plant (method.md §8): wiring, integral action, limits, push, noise.

Test model: a clamped silicone beam 10 cm × 1 cm × 1 cm (8 cells, n = 96 DOFs) with two
cables at ±y; measured tip.x, tip.y and both cable displacements, tracked tip.x and tip.y
(a square tracking problem). Reduced by balanced truncation of the *continuous* model
(dense, the model is small) to r = 8 and discretised exactly by zero-order hold at
h = 0.04 s (reduce, then discretise: method.md §8); observer, decoupled reference model
and controller from the lmi modules with their defaults.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from softtrack_cli.errors import InputError, NumericalError, ParameterError
from softtrack_cli.fem.build import build_mechanical_model
from softtrack_cli.fem.modal import rayleigh_for_modes
from softtrack_cli.lmi.certificate import certify_iss
from softtrack_cli.lmi.controller import design_controller
from softtrack_cli.lmi.loop import loop_design
from softtrack_cli.lmi.observer import design_observer, orthonormal_complement
from softtrack_cli.lmi.reference import decoupled_reference, zoh
from softtrack_cli.mesh.box import beam_body
from softtrack_cli.reduction.types import ReducedModel
from softtrack_cli.model.loads import Push, point_load, region_load
from softtrack_cli.simulate.closed_loop import (
    ActuatorLimits,
    anti_windup_gain,
    simulate_closed_loop,
    simulate_open_loop,
)
from softtrack_cli.simulate.loop_plants import FullOrderPlant, ImpulseResponsePlant, ReducedPlant
from softtrack_cli.simulate.metrics import scenario_metrics
from softtrack_cli.simulate.scenarios import (
    beyond_workspace,
    point_to_point,
    push_on_target,
    run_baseline,
    run_scenario,
    static_gain,
)

H = 0.04  # s
TENSIONS = dict(pretension=0.05, tension_min=0.0, tension_max=0.5)  # N
PUSH_RADIUS = 0.008  # m: the four nodes of the beam's free end face


def beam(stiffness_factor: float = 1.0, cells=(8, 1, 1)):
    """(mesh, MechanicalModel) of the test beam; Young's modulus scaled by the factor."""
    mesh = beam_body(0.1, 0.01, 0.01, cells, n_cables=2, cable_points=4)
    kw = dict(young_modulus=450e3 * stiffness_factor, poisson_ratio=0.45, density=1070.0,
              lumped_mass=False, measured=["tip.x", "tip.y", "cable1", "cable2"],
              tracked=["tip.x", "tip.y"], **TENSIONS)
    m0 = build_mechanical_model(mesh, rayleigh_mass=0.0, rayleigh_stiffness=0.0, **kw)
    a_M, a_K, _ = rayleigh_for_modes(m0.K, m0.M, 0.07)
    return mesh, build_mechanical_model(mesh, rayleigh_mass=a_M, rayleigh_stiffness=a_K, **kw)


def continuous_bt(mech, r: int, h: float = H) -> ReducedModel:
    """Dense balanced truncation of the continuous model on x = (v, q), then exact ZOH.

    ``x_r = Wᵀx`` with ``WᵀV = I``: the reduced state of the plant is ``Wᵀ x``.
    """
    n = mech.n
    M, K, D = (X.toarray() for X in (mech.M, mech.K, mech.D))
    Mi = np.linalg.inv(M)
    Ac = np.block([[-Mi @ D, -Mi @ K], [np.eye(n), np.zeros((n, n))]])
    Bc = np.vstack([Mi @ mech.H.T.toarray(), np.zeros((n, mech.m))])
    Cm = np.hstack([np.zeros((mech.C_m.shape[0], n)), mech.C_m.toarray()])
    Ct = np.hstack([np.zeros((mech.C_t.shape[0], n)), mech.C_t.toarray()])
    C = np.vstack([Cm, Ct])

    def factor(P):
        w, U = np.linalg.eigh((P + P.T) / 2)
        return U * np.sqrt(np.clip(w, 0.0, None))

    Lc = factor(sla.solve_continuous_lyapunov(Ac, -Bc @ Bc.T))
    Lo = factor(sla.solve_continuous_lyapunov(Ac.T, -C.T @ C))
    U, s, Vt = np.linalg.svd(Lo.T @ Lc)
    S = np.diag(s[:r] ** -0.5)
    V, W = Lc @ Vt[:r].T @ S, Lo @ U[:, :r] @ S
    Ar, Br = W.T @ Ac @ V, W.T @ Bc
    A, B = zoh(Ar, Br, h)
    return ReducedModel(A=A, B=B, C_m=Cm @ V, C_t=Ct @ V, V=V, W=W, h=h, method="bt",
                        design="zoh", A_cont=Ar, B_cont=Br)


def build_loop(r: int = 8):
    """(mesh, mech, reduced, LoopDesign) of the test beam."""
    mesh, mech = beam()
    red = continuous_bt(mech, r)
    obs = design_observer(red)
    ref = decoupled_reference(red)
    ctl = design_controller(red, ref)
    return mesh, mech, red, loop_design(red, obs, ctl, ref)


def with_feedforward(design):
    """The same gains plus ``N_ff = B_r⁺ B_r*`` (the feedforward does not change stability)."""
    N = np.linalg.lstsq(design.reduced.B, design.B_s, rcond=None)[0]
    return dataclasses.replace(design, feedforward=N)


@pytest.fixture(scope="module")
def loop():
    return build_loop()


@pytest.fixture(scope="module")
def plant(loop):
    mesh, mech, red, _ = loop
    load = region_load(mesh.nodes, mech.free_dofs, mesh.markers[0].point, PUSH_RADIUS)
    return FullOrderPlant.accurate(mech, H, load=load, W=red.W)


@pytest.fixture(scope="module")
def stiffer_plant(loop):
    """The robot 15 % stiffer than the model the loop was designed on (a model error)."""
    _, mech2 = beam(stiffness_factor=1.15)
    return FullOrderPlant.accurate(mech2, H, W=loop[2].W)


@pytest.fixture(scope="module")
def limits(loop):
    return ActuatorLimits.from_mechanical(loop[1])


# ----------------------------------------------------------------------------------------
# Wiring: the reduced model as the plant is the linear loop (21)–(24) exactly
# ----------------------------------------------------------------------------------------
def stacked_loop(design, feedforward: bool):
    """Closed loop on ζ = (x_r, ξ, x_r*, x_i) with the reduced model as the plant, by blocks."""
    red = design.reduced
    A, B, Cm, Ct = red.A, red.B, red.C_m, red.C_t
    r, m, p_t = design.r, design.m, design.p_t
    n_o = design.n_observer
    ms = design.B_s.shape[1]
    # u = F ζ + N s
    F = np.hstack([np.zeros((m, r)),
                   -np.hstack([design.L, np.eye(m), np.zeros((m, n_o - r - m))]),
                   -design.L_star, -design.L_i])
    N = design.feedforward if feedforward else np.zeros((m, ms))
    Z = np.zeros
    Acl = np.block([
        [A, Z((r, n_o)), Z((r, r)), Z((r, p_t))],
        [design.K_o @ Cm, design.A_o - design.K_o @ design.C_o, Z((n_o, r)), Z((n_o, p_t))],
        [Z((r, r)), Z((r, n_o)), design.A_s, Z((r, p_t))],
        [Ct, Z((p_t, n_o)), -design.C_s, np.eye(p_t)],
    ])
    Bu = np.vstack([B, design.B_o, Z((r, m)), Z((p_t, m))])
    Bs = np.vstack([Z((r + n_o, ms)), design.B_s, Z((p_t, ms))])
    return Acl + Bu @ F, Bu @ N + Bs


@pytest.mark.parametrize("feedforward", [False, True])
def test_reduced_plant_matches_the_linear_loop_exactly(loop, feedforward):
    """On ReducedPlant without limits the run is the stacked linear recursion to rounding,
    and the observer reproduces the plant's state exactly (no modelling error, e_o ≡ 0)."""
    design = with_feedforward(loop[3]) if feedforward else loop[3]
    rng = np.random.default_rng(3)
    T = 120
    s_star = np.repeat(rng.uniform(-1e-3, 1e-3, (4, design.p_t)), T // 4, axis=0)
    res = simulate_closed_loop(design, ReducedPlant(design.reduced), s_star,
                               ActuatorLimits.unlimited(design.m), feedforward=feedforward)
    Acl, Bcl = stacked_loop(design, feedforward)
    r, n_o = design.r, design.n_observer
    zeta = np.zeros(Acl.shape[0])
    scale = np.abs(res.y_t).max()
    for k in range(T + 1):
        np.testing.assert_allclose(res.x_r[k], zeta[:r], rtol=0, atol=1e-11 * np.abs(res.x_r).max())
        np.testing.assert_allclose(res.y_t[k], design.reduced.C_t @ zeta[:r], rtol=0, atol=1e-11 * scale)
        np.testing.assert_allclose(res.x_i[k], zeta[r + n_o + r:], rtol=0, atol=1e-11 * np.abs(res.x_i).max())
        if k < T:
            zeta = Acl @ zeta + Bcl @ s_star[k]
    np.testing.assert_allclose(res.x_hat, res.x_r, rtol=0, atol=1e-11 * np.abs(res.x_r).max())
    assert np.abs(res.d_hat).max() < 1e-11 * np.abs(res.u).max()
    assert res.y_t.shape == (T + 1, 2) and res.u.shape == (T, 2)


# ----------------------------------------------------------------------------------------
# Integral action and static error
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["accurate", "backward-euler"])
def test_point_to_point_on_a_linear_plant_has_zero_steady_state_error(loop, kind):
    """No limits, a plant 15 % stiffer than the design model: the integrator (20) removes
    the static error to rounding (the open loop keeps it)."""
    mesh, mech, red, design = loop
    _, mech2 = beam(stiffness_factor=1.15)
    plant = (FullOrderPlant.accurate(mech2, H) if kind == "accurate"
             else FullOrderPlant.backward_euler(mech2, H))
    sc = point_to_point(mech.tracked_names, [[0, 5e-4, 0], [2e-5, -3e-4, 0]], H, hold=6.0)
    res = run_scenario(sc, design, plant, ActuatorLimits.unlimited(2))
    m = scenario_metrics(res, sc.wanted, mech.tracked_names)
    for axis in m.axes:
        assert axis.steady_state_error < 1e-3 * 5e-4, axis
    # and it converges to zero: geometric decay over the last 3 s of the hold, at least at
    # the designed rate ρ < √(1 − α_c) per period (0.15 over 3 s; 0.011–0.028 measured over
    # five solver settings and three sparse backends: the rate itself moves with where the
    # controller's solver stops)
    err = np.abs(res.y_t - sc.wanted).max(axis=1)
    k = int(round(3.0 / H))
    assert err[-5:].max() < (1.0 - design.alpha_c) ** (k / 2) * err[-k - 5:-k].max()
    # the open loop (static inverse of the *design* plant) misses by the model error
    G = static_gain(mech)
    ol = run_baseline(sc, plant, ActuatorLimits.unlimited(2), G)
    ol_m = scenario_metrics(ol, sc.wanted, mech.tracked_names)
    assert ol_m.axis("tip.y").steady_state_error > 0.05 * 3e-4


def test_step_is_damped_faster_and_the_static_error_removed(loop, stiffer_plant, limits):
    """Fig. 8's claim on the accurate plant with a model error: the open loop rings (≥ 30 %
    overshoot) and keeps a static error; the closed loop follows its reference model without
    ringing and ends on target."""
    mech = loop[1]
    sc = point_to_point(mech.tracked_names, [[0, 5e-4, 0]], H, hold=6.0)
    G = static_gain(mech)
    ol = scenario_metrics(run_baseline(sc, stiffer_plant, limits, G), sc.wanted, mech.tracked_names)
    res = run_scenario(sc, loop[3], stiffer_plant, limits)
    cl = scenario_metrics(res, sc.wanted, mech.tracked_names)
    ol_y, cl_y = ol.axis("tip.y"), cl.axis("tip.y")
    assert ol_y.overshoot > 0.3 and cl_y.overshoot < 0.05
    assert ol_y.steady_state_error > 0.1 * 5e-4
    # ends on target: 1e-3 of the move, as in the unlimited test above (the integrator's
    # residual 6 s after the step depends on the slowest closed-loop mode, which moves with
    # where the solver stops on the nearly flat optimum of (33''), lmi/controller.py)
    assert cl_y.steady_state_error < 1e-3 * 5e-4
    # the plant follows the reference model: its error against y_t* is a few % of the move
    assert cl_y.rms_error_reference < 0.05 * 5e-4
    assert cl_y.settling_time is not None and ol_y.settling_time is None  # OL never within 2 %


# ----------------------------------------------------------------------------------------
# Tension limits and anti-windup
# ----------------------------------------------------------------------------------------
def test_tension_limits_are_respected_at_every_step(loop, plant, limits):
    mech = loop[1]
    G = static_gain(mech)
    sc = beyond_workspace(mech.tracked_names, G, limits, [0, 1, 0], H, factor=2.0, hold=3.0)
    res = run_scenario(sc, loop[3], plant, limits)
    lam = res.tension
    assert np.all(lam >= limits.tension_min - 1e-15) and np.all(lam <= limits.tension_max + 1e-15)
    # the command went beyond the limits, and the flags say exactly when
    beyond_hi = res.u_command > limits.u_max + 1e-12
    beyond_lo = res.u_command < limits.u_min - 1e-12
    assert beyond_hi.any() or beyond_lo.any()
    np.testing.assert_array_equal(res.saturation == 1, beyond_hi)
    np.testing.assert_array_equal(res.saturation == -1, beyond_lo)
    inside = res.saturation == 0
    np.testing.assert_array_equal(res.u[inside], res.u_command[inside])
    m = scenario_metrics(res, sc.wanted, mech.tracked_names)
    assert max(m.saturation_fraction) > 0.2 and m.finite
    # beyond the workspace the tip stops short: at most the static reach along y
    assert res.y_t[-1, 1] <= sc.info["reach"] * 1.001


def test_back_calculation_gain_and_conditional_increment(loop):
    """−L_i K_aw = k_aw Π (Π = I for the square problem); conditional integration hides the
    increment from the cables it would drive further into saturation."""
    from softtrack_cli.simulate.closed_loop import _conditional_increment

    L_i = loop[3].L_i
    np.testing.assert_allclose(-L_i @ anti_windup_gain(L_i, 0.7), 0.7 * np.eye(2), atol=1e-12)
    delta = np.array([1.0, -2.0])
    du = -L_i @ delta
    flags = np.zeros(2, dtype=np.int8)
    flags[0] = int(np.sign(du[0]))  # cable 0 saturated on the side the increment pushes to
    new = _conditional_increment(delta, L_i, flags)
    assert abs((L_i @ new)[0]) < 1e-12 * np.abs(L_i @ delta).max()
    flags[0] = -flags[0]  # the increment pulls it back inside: keep it whole
    np.testing.assert_array_equal(_conditional_increment(delta, L_i, flags), delta)


@pytest.mark.parametrize("feedforward", [False, True])
def test_push_is_rejected_with_the_limits_on(loop, plant, limits, feedforward):
    """A 1.5 s push of the tip region (about 7 mm) once on target, limits on: the integral
    action pulls the tip back while the force acts, and after the release the error returns
    below 2 % of the peak and the target is held again; limits hold throughout."""
    mech, design = loop[1], loop[3]
    design = with_feedforward(design) if feedforward else design
    # 8 s after the release: the slowest designed mode (ρ ≈ 0.95, 0.8 s) takes ~5 s to bring
    # the 7 mm peak below 1e-5 m, so 5 s measured the design's rate, not "the target is held"
    sc = push_on_target(mech.tracked_names, [0, 5e-4, 0], [0, 0.02, 0], H, settle=3.0,
                        duration=1.5, after=8.0)
    res = run_scenario(sc, design, plant, limits, feedforward=feedforward)
    m = scenario_metrics(res, sc.wanted, mech.tracked_names, push=sc.push)
    assert m.push.peak_deviation > 5e-3
    # back below 2 % of the peak in the time the designed rate ρ < √(1 − α_c) per period
    # promises, ln 50 / −ln √(1 − α_c) periods (6.1 s; 3.1–3.4 s measured over five solver
    # settings and three sparse backends)
    promised = np.log(50.0) / -np.log(np.sqrt(1.0 - design.alpha_c)) * H
    assert m.push.recovered and m.push.recovery_time < promised
    assert m.axis("tip.y").steady_state_error < 1e-5  # m: 0.01 mm, 0.15 % of the peak
    assert np.all(res.tension >= limits.tension_min) and np.all(res.tension <= limits.tension_max)
    assert max(m.saturation_fraction) > 0  # the limits were active during the push


def test_closed_loop_removes_a_held_push_the_open_loop_keeps(loop, plant, limits):
    """A push the cables can balance (no cable saturates), held for 6 s on target: the open
    loop keeps the push's whole static deflection, the integral action removes it.

    A constant load, an integrator on every tracked output and a stable loop give zero
    static error whatever the gains (the internal-model principle), so this holds for any
    valid design. How fast the error goes moves with where the controller's solver stops on
    the flat optimum of (33') (lmi/controller.py), so the bounds are far outside that
    spread: over six designs (three solvers and condition bounds, α_c from 0.01 to 0.1) on
    three sparse backends, the closed loop ended at 3e-5 to 0.045 of the static deflection,
    had fallen to 0.004–0.49 of its error 3 s earlier, and its RMS error while the force
    acted was 0.23–0.29 of the open loop's.
    """
    mesh, mech, design = loop[0], loop[1], loop[3]
    force = np.array([0.0, 0.002, 0.0])  # N: about 0.42 mm of static deflection
    sc = push_on_target(mech.tracked_names, [0, 5e-4, 0], force, H, settle=3.0, duration=6.0,
                        after=0.5)
    cl = run_scenario(sc, design, plant, limits)
    ol = run_baseline(sc, plant, limits, static_gain(mech))
    assert not cl.saturation.any() and not ol.saturation.any()  # the loop is linear
    # the static tip deflection of the held force with the cables at pretension, C_t K⁻¹ L F
    load = region_load(mesh.nodes, mech.free_dofs, mesh.markers[0].point, PUSH_RADIUS)
    deflection = np.linalg.norm(mech.C_t @ spla.spsolve(mech.K.tocsc(), load @ force))
    k0, k_end = int(round(sc.push.start / H)), int(round(sc.push.end / H))
    k_before = k_end - int(round(3.0 / H))
    err_cl = np.linalg.norm(cl.y_t - sc.wanted, axis=1)
    err_ol = np.linalg.norm(ol.y_t - sc.wanted, axis=1)
    # the open loop has settled on the whole deflection (it rings for about a second)
    assert abs(err_ol[k_end] - deflection) < 0.02 * deflection
    # the closed loop has removed it, and its error keeps falling (not a static offset)
    assert err_cl[k_end] < 0.1 * deflection
    assert err_cl[k_end - 3:k_end + 1].max() < 0.7 * err_cl[k_before - 3:k_before + 1].max()
    rms = [np.sqrt(np.mean(e[k0:k_end] ** 2)) for e in (err_cl, err_ol)]
    assert rms[0] < 0.5 * rms[1]


def test_anti_windup_limits_the_command_and_speeds_recovery(loop, plant, limits):
    """A large push saturates the cables: without anti-windup the command winds up further
    and the recovery after the release is slower than with back-calculation."""
    mech, design = loop[1], loop[3]
    sc = push_on_target(mech.tracked_names, [0, 5e-4, 0], [0, 0.1, 0], H, settle=3.0,
                        duration=0.2, after=5.0)
    runs = {aw: run_scenario(sc, design, plant, limits, anti_windup=aw)
            for aw in ("back-calculation", "conditional", "none")}
    metrics = {aw: scenario_metrics(r, sc.wanted, mech.tracked_names, push=sc.push)
               for aw, r in runs.items()}
    wind = {aw: np.abs(r.u_command).max() for aw, r in runs.items()}
    assert wind["back-calculation"] < 0.8 * wind["none"]
    assert metrics["back-calculation"].push.recovery_time < metrics["none"].push.recovery_time
    for m in metrics.values():
        assert m.push.recovered


# ----------------------------------------------------------------------------------------
# The certified manifold
# ----------------------------------------------------------------------------------------
def test_reduced_state_stays_within_the_certified_manifold(loop, plant, limits):
    """η measured on the full-order plant (ε = B_r⊥ᵀρ, ρ from (7)) over a run inside the
    workspace; the certificate's radius (41) and the ℓ1 bound (start at rest) for that η and
    s̄ contain the simulated ‖x_r‖²."""
    mech, red, design = loop[1], loop[2], loop[3]
    sc = point_to_point(mech.tracked_names, [[0, 5e-4, 0], [0, -5e-4, 0], [1e-5, 2e-4, 0]], H,
                        hold=3.0)
    res = run_scenario(sc, design, plant, limits)
    assert not res.saturation.any()
    rho = res.x_r[1:] - res.x_r[:-1] @ red.A.T - res.u @ red.B.T
    eps = rho @ orthonormal_complement(red.B)
    eta = float(np.linalg.norm(eps, axis=1).max())
    s_bar = float(np.linalg.norm(res.s_star, axis=1).max())
    cert = certify_iss(design, eta, s_bar)
    assert cert.feasible
    m = scenario_metrics(res, sc.wanted, mech.tracked_names, manifold_radius_sq=cert.radius_sq)
    assert m.within_manifold
    assert m.max_reduced_state_sq > 0.05 * cert.radius_sq  # the bound is not vacuous
    if cert.l1 is not None:
        assert m.max_reduced_state_sq <= cert.l1.radius_sq


# ----------------------------------------------------------------------------------------
# Noise, loads, options
# ----------------------------------------------------------------------------------------
def test_measurement_noise_is_seeded_and_consistent(loop, plant, limits):
    design = loop[3]
    T = 400
    s_star = np.zeros((T, 2))
    std = np.array([1e-5, 1e-5, 2e-5, 2e-5])
    a = simulate_closed_loop(design, plant, s_star, limits, noise_std=std, seed=7)
    b = simulate_closed_loop(design, plant, s_star, limits, noise_std=std, seed=7)
    c = simulate_closed_loop(design, plant, s_star, limits, noise_std=std, seed=8)
    np.testing.assert_array_equal(a.y_m_sensed, b.y_m_sensed)
    assert not np.array_equal(a.y_m_sensed, c.y_m_sensed)
    noise = a.y_m_sensed - a.y_m
    np.testing.assert_allclose(noise.std(axis=0), std, rtol=0.15)
    assert np.all(np.abs(noise.mean(axis=0)) < 4 * std / np.sqrt(T + 1))
    # the loop stays near rest: the noise moves the tip by far less than a millimetre
    assert np.abs(a.y_t).max() < 1e-4
    clean = simulate_closed_loop(design, plant, s_star, limits)
    assert np.abs(clean.y_t).max() == 0.0 and np.abs(clean.u).max() == 0.0


def test_loads_transmit_the_force(loop):
    mesh, mech = loop[0], loop[1]
    L = region_load(mesh.nodes, mech.free_dofs, mesh.markers[0].point, PUSH_RADIUS)
    F = np.array([0.1, -0.2, 0.3])
    f = L @ F
    np.testing.assert_allclose(f.reshape(-1, 3).sum(axis=0), F, rtol=1e-14)  # resultant
    assert L.shape == (mech.n, 3) and L.nnz == 12
    with pytest.raises(InputError, match="no free node"):
        region_load(mesh.nodes, mech.free_dofs, mesh.markers[0].point, 1e-4)
    with pytest.raises(InputError, match="tip.z"):
        point_load(mech)  # the test model has no tip.z row


def test_point_load_is_the_marker_rows_transposed():
    mesh = beam_body(0.1, 0.01, 0.01, (6, 1, 1), n_cables=2, cable_points=2)
    mech = build_mechanical_model(
        mesh, young_modulus=450e3, poisson_ratio=0.45, density=1070.0, rayleigh_mass=1.0,
        rayleigh_stiffness=1e-3, lumped_mass=False, measured=["tip.x", "tip.y", "tip.z"],
        tracked=["tip.y"], **TENSIONS)
    L = point_load(mech)
    np.testing.assert_array_equal(L.toarray(), mech.C_m.toarray().T)
    # static response to a tip force from the load: the tip moves along the force (K SPD)
    q = np.linalg.solve(mech.K.toarray(), L @ np.array([0.0, 1.0, 0.0]))
    assert (mech.C_m @ q)[1] > 0


def test_open_loop_and_options_are_checked(loop, plant, limits):
    design = loop[3]
    with pytest.raises(ParameterError, match="no feedforward matrix") as err:
        simulate_closed_loop(design, plant, np.zeros((3, 2)), limits, feedforward=True)
    assert err.value.name == "feedforward"
    with pytest.raises(InputError, match="anti_windup"):
        simulate_closed_loop(design, plant, np.zeros((3, 2)), limits, anti_windup="clamp")
    with pytest.raises(InputError, match="s_star"):
        simulate_closed_loop(design, plant, np.zeros((3, 3)), limits)
    with pytest.raises(InputError, match="load matrix"):
        simulate_closed_loop(design, FullOrderPlant.accurate(loop[1], H), np.zeros((3, 2)), limits,
                             push=Push([0, 1, 0], 0.0, 0.04))
    with pytest.raises(InputError, match="tension_min"):
        ActuatorLimits(np.array([0.1]), np.array([0.2]), np.array([1.0]))
    with pytest.raises(InputError, match="h ="):
        simulate_closed_loop(design, FullOrderPlant.accurate(loop[1], 0.02), np.zeros((3, 2)), limits)
    # the open loop applies the clipped input
    U = np.array([[1.0, -1.0]] * 5)
    ol = simulate_open_loop(plant, U, limits)
    np.testing.assert_allclose(ol.tension, np.tile([0.5, 0.0], (5, 1)))
    np.testing.assert_array_equal(ol.saturation, np.tile([1, -1], (5, 1)))


def test_push_series_is_held_over_its_window():
    p = Push([0, 1.0, 0], start=0.08, duration=0.12)
    f = p.series(10, 0.04)
    np.testing.assert_array_equal(f[:, 1], [0, 0, 1, 1, 1, 0, 0, 0, 0, 0])
    with pytest.raises(InputError):
        Push([0, 1.0], 0.0, 1.0)
    with pytest.raises(InputError):
        Push([0, 1.0, 0], 0.0, 0.0)


def test_backward_euler_plant_is_the_descriptor_model(loop):
    """The design-model option steps E x⁺ = F x + G u: compare with the sparse formula."""
    mech = loop[1]
    p = FullOrderPlant.backward_euler(mech, H)
    u = np.array([0.1, 0.02])
    x = p.step(p.initial(), u)
    S = (mech.M + H * mech.D + H * H * mech.K).toarray()
    v = np.linalg.solve(S, H * (mech.H.T @ u))
    np.testing.assert_allclose(p.sampled(x), np.concatenate([v, H * v]), rtol=1e-10, atol=1e-18)
    y_m, y_t = p.outputs(x)
    np.testing.assert_allclose(y_t, mech.C_t @ (H * v), rtol=1e-12)
    assert sp.issparse(p.C_m)


@pytest.mark.parametrize("kind", ["accurate", "backward-euler"])
def test_impulse_response_plant_reproduces_the_stepped_plant(loop, limits, kind):
    """The convolution with the sampled impulse responses is the stepped full-order plant
    (push, saturation and all) to the truncation tolerance."""
    mesh, mech, red, design = loop
    load = region_load(mesh.nodes, mech.free_dofs, mesh.markers[0].point, PUSH_RADIUS)
    make = FullOrderPlant.accurate if kind == "accurate" else FullOrderPlant.backward_euler
    stepped = make(mech, H, load=load, W=red.W)
    fast = ImpulseResponsePlant.from_plant(stepped, tol=1e-10)
    assert fast.tail < 1e-9 * np.abs(fast.markov).max() * 10
    sc = push_on_target(mech.tracked_names, [0, 5e-4, 0], [0, 0.05, 0], H, settle=2.0,
                        duration=0.5, after=2.0)
    a = run_scenario(sc, design, stepped, limits)
    b = run_scenario(sc, design, fast, limits)
    assert a.saturation.any()
    np.testing.assert_allclose(b.y_t, a.y_t, rtol=0, atol=1e-8 * np.abs(a.y_t).max())
    np.testing.assert_allclose(b.x_r, a.x_r, rtol=0, atol=1e-8 * np.abs(a.x_r).max())
    np.testing.assert_array_equal(b.saturation, a.saturation)
    with pytest.raises(NumericalError, match="not decayed"):
        ImpulseResponsePlant.from_plant(stepped, max_periods=5)


def _bound_prefix(mech, red, periods: int, **plant_options):
    """The cable columns' impulse response as stage bound computes it (method "impulse")."""
    from softtrack_cli.bound.residual import simulate_projected
    from softtrack_cli.model.plant import AccuratePlant

    sim = AccuratePlant.from_mechanical(mech, H, **plant_options)
    U = np.random.default_rng(3).uniform(0.0, 0.1, size=(periods, mech.m, mech.m + 2))
    projected = simulate_projected(sim, U, red, mech.C_m, mech.C_t, method="impulse")
    assert projected.impulse is not None and projected.impulse.periods == periods
    return projected.impulse


@pytest.mark.parametrize("prefix_periods", [7, "longer"])
def test_impulse_response_continued_from_bounds_prefix_is_the_same(loop, prefix_periods):
    """Continuing the cable columns from bound's prefix (its Markov rows, energies and final
    plant state) gives the impulse responses computed from rest, to rounding: the same
    number of periods, every column, whether the prefix ends before or after the cut."""
    mesh, mech, red, _ = loop
    load = region_load(mesh.nodes, mech.free_dofs, mesh.markers[0].point, PUSH_RADIUS)
    stepped = FullOrderPlant.accurate(mech, H, load=load, W=red.W)
    ref = ImpulseResponsePlant.from_plant(stepped, tol=1e-10)
    J0 = ref.periods + 5 if prefix_periods == "longer" else prefix_periods
    prefix = _bound_prefix(mech, red, J0)
    cont = ImpulseResponsePlant.from_plant(stepped, tol=1e-10, start=prefix)
    assert cont.periods == ref.periods
    scale = np.abs(ref.markov).max()
    np.testing.assert_allclose(cont.markov, ref.markov, rtol=0, atol=1e-12 * scale)
    assert cont.tail == pytest.approx(ref.tail, rel=1e-6)
    # the prefix itself is the plant's response: its first rows are the reference's cable columns
    np.testing.assert_allclose(prefix.markov[:min(J0, ref.periods)], ref.markov[:min(J0, ref.periods), :, :mech.m],
                               rtol=0, atol=1e-12 * scale)


@pytest.mark.parametrize("with_prefix", [False, True])
def test_impulse_responses_sampled_to_the_scenarios_horizons_give_the_same_runs(loop, limits, with_prefix):
    """Sampled only as far as the scenarios use them (the longest run for every column, the
    push's window to the end of its run for the load columns), the responses equal the full
    ones there, the runs are the same, and a run beyond the horizons is refused."""
    from softtrack_cli.simulate.scenarios import impulse_horizons

    mesh, mech, red, design = loop
    load = region_load(mesh.nodes, mech.free_dofs, mesh.markers[0].point, PUSH_RADIUS)
    stepped = FullOrderPlant.accurate(mech, H, load=load, W=red.W)
    full = ImpulseResponsePlant.from_plant(stepped, tol=1e-10)
    sc = push_on_target(mech.tracked_names, [0, 5e-4, 0], [0, 0.05, 0], H, settle=1.0,
                        duration=0.2, after=1.0)
    horizon, load_horizon = impulse_horizons([sc])
    k0 = int(round(1.2 / H))  # the push starts after the 0.2 s lead and the settle time
    assert (horizon, load_horizon) == (sc.T, sc.T - k0)
    assert horizon < full.periods  # the horizon, not the decay, cuts the cables
    start = _bound_prefix(mech, red, 12) if with_prefix else None
    cut = ImpulseResponsePlant.from_plant(stepped, tol=1e-10, horizon=horizon, load_horizon=load_horizon,
                                          start=start)
    assert cut.periods == horizon and cut.tail == 0.0
    scale = np.abs(full.markov).max()
    m = mech.m
    np.testing.assert_allclose(cut.markov[:, :, :m], full.markov[:horizon, :, :m], rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(cut.markov[:load_horizon, :, m:], full.markov[:load_horizon, :, m:],
                               rtol=0, atol=1e-12 * scale)
    assert not cut.markov[load_horizon:, :, m:].any()
    a, b = run_scenario(sc, design, full, limits), run_scenario(sc, design, cut, limits)
    np.testing.assert_allclose(b.y_t, a.y_t, rtol=0, atol=1e-9 * np.abs(a.y_t).max())
    longer = push_on_target(mech.tracked_names, [0, 5e-4, 0], [0, 0.05, 0], H, settle=1.0,
                            duration=0.2, after=1.2)
    with pytest.raises(InputError, match="longer than"):
        run_scenario(longer, design, cut, limits)
    earlier = push_on_target(mech.tracked_names, [0, 5e-4, 0], [0, 0.05, 0], H, settle=0.8,
                             duration=0.2, after=1.2)
    assert earlier.T == sc.T
    with pytest.raises(InputError, match="load acts"):
        run_scenario(earlier, design, cut, limits)


def test_a_prefix_from_another_plant_is_refused(loop):
    mesh, mech, red, _ = loop
    stepped = FullOrderPlant.accurate(mech, H, W=red.W)
    with pytest.raises(InputError, match="substeps"):
        ImpulseResponsePlant.from_plant(stepped, start=_bound_prefix(mech, red, 4, substeps=5))
    with pytest.raises(InputError, match="rows"):  # no basis W: the rows differ
        ImpulseResponsePlant.from_plant(FullOrderPlant.accurate(mech, H), start=_bound_prefix(mech, red, 4))
    with pytest.raises(InputError, match="accurate plant only"):
        ImpulseResponsePlant.from_plant(FullOrderPlant.backward_euler(mech, H, W=red.W),
                                        start=_bound_prefix(mech, red, 4))
