"""Scenarios, the static inverse, the reference input and the metrics (method.md §8).

Metrics are checked on synthetic responses with closed forms (first- and second-order
steps); the scenario builders on their definitions; the static inverse against the KKT
conditions of bounded least squares and a brute-force search; the reach against an LP.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from softtrack_cli.errors import InputError
from softtrack_cli.model.loads import Push
from softtrack_cli.simulate.closed_loop import ActuatorLimits, ClosedLoopResult
from softtrack_cli.simulate.metrics import (
    constant_segments,
    scenario_metrics,
    settling_time,
)
from softtrack_cli.simulate.scenarios import (
    beyond_workspace,
    linear_reach,
    point_to_point,
    push_on_target,
    reference_input,
    reference_kind,
    run_baseline,
    run_scenario,
    sinusoid,
    static_gain,
    static_inverse,
    tip_rows,
)
from test_closed_loop import H, PUSH_RADIUS, build_loop  # noqa: E402

NAMES = ("tip.x", "tip.y", "tip.z", "saddle")


def synthetic_result(y: np.ndarray, h: float, u: np.ndarray | None = None,
                     sat: np.ndarray | None = None, x_r: np.ndarray | None = None) -> ClosedLoopResult:
    T = y.shape[0] - 1
    u = np.zeros((T, 2)) if u is None else u
    return ClosedLoopResult(
        t=np.arange(T + 1) * h, y_t=y, y_m=y, y_m_sensed=y, y_ref=y.copy(), s_star=None,
        u_command=u, u=u, tension=u, saturation=np.zeros(u.shape, np.int8) if sat is None else sat,
        x_i=None, x_hat=None, d_hat=None, x_r=x_r, force=np.zeros((T, 3)), h=h)


# ----------------------------------------------------------------------------------------
# Builders
# ----------------------------------------------------------------------------------------
def test_point_to_point_holds_each_target():
    sc = point_to_point(NAMES, [[1e-3, 0, 0], [0, 2e-3, -1e-3]], 0.04, hold=1.0, lead=0.2)
    assert sc.wanted.shape == (5 + 25 + 25 + 1, 4)
    np.testing.assert_array_equal(sc.wanted[:5], 0.0)
    np.testing.assert_array_equal(sc.wanted[5:30], np.tile([1e-3, 0, 0, 0], (25, 1)))
    np.testing.assert_array_equal(sc.wanted[30:], np.tile([0, 2e-3, -1e-3, 0], (26, 1)))
    assert constant_segments(sc.wanted) == [(0, 5), (5, 30), (30, 56)]
    assert tip_rows(NAMES) == [0, 1, 2]
    assert tip_rows(("tip.y", "saddle")) == [None, 0, None]
    with pytest.raises(InputError, match="tip.x is not a tracked output"):
        point_to_point(("tip.y",), [[1e-3, 0, 0]], 0.04)


def test_push_and_sinusoid_definitions():
    sc = push_on_target(NAMES, [0, 1e-3, 0], [0.5, 0, 0], 0.04, settle=1.0, duration=0.2,
                        after=1.0, lead=0.2)
    assert sc.push.start == pytest.approx(1.2) and sc.push.end == pytest.approx(1.4)
    assert sc.T == round(2.4 / 0.04)
    f = sc.push.series(sc.T, 0.04)
    assert np.count_nonzero(f[:, 0]) == 5 and f[30, 0] == 0.5 and f[35, 0] == 0.0
    si = sinusoid(NAMES, 2e-3, 0.5, 0.04, duration=4.0, axis="x", lead=0.0)  # the sine from t = 0
    t = si.t
    np.testing.assert_allclose(si.wanted[:, 0], 2e-3 * np.sin(np.pi * t), atol=1e-18)
    np.testing.assert_array_equal(si.wanted[:, 1:], 0.0)  # y = 0 (and z, saddle)
    with pytest.raises(InputError, match="Nyquist"):
        sinusoid(NAMES, 1e-3, 13.0, 0.04)


# ----------------------------------------------------------------------------------------
# Static inverse and reach
# ----------------------------------------------------------------------------------------
def test_static_inverse_satisfies_the_bounded_least_squares_kkt():
    rng = np.random.default_rng(0)
    G = rng.standard_normal((4, 4)) * 1e-2
    lo, hi = np.full(4, -0.1), np.full(4, 1.4)
    # interior: the exact inverse
    u_in = np.array([0.2, 0.5, 0.1, 0.3])
    np.testing.assert_allclose(static_inverse(G, G @ u_in, lo, hi), u_in, rtol=1e-9)
    # beyond the box: KKT of min ‖Gu − y‖² on a box (gradient sign at active bounds)
    y = G @ np.array([3.0, -2.0, 0.5, 0.4])
    u = static_inverse(G, y, lo, hi)
    grad = G.T @ (G @ u - y)
    at_lo, at_hi = np.isclose(u, lo), np.isclose(u, hi)
    free = ~(at_lo | at_hi)
    assert at_lo.any() or at_hi.any()
    assert np.all(np.abs(grad[free]) < 1e-9 * np.abs(G).max() * np.abs(y).max() + 1e-15)
    assert np.all(grad[at_lo] >= -1e-15) and np.all(grad[at_hi] <= 1e-15)
    # and no random point of the box does better
    U = rng.uniform(lo, hi, (4000, 4))
    assert np.min(np.linalg.norm(U @ G.T - y, axis=1)) >= np.linalg.norm(G @ u - y) - 1e-15


def test_linear_reach_matches_a_linear_program():
    rng = np.random.default_rng(1)
    G = rng.standard_normal((4, 4)) * 1e-2
    lim = ActuatorLimits(np.full(4, 0.1), np.zeros(4), np.full(4, 1.5))
    d = np.array([1.0, 0.5, 0.0])
    reach = linear_reach(G, lim, d, NAMES)
    dn = d / np.linalg.norm(d)
    lp = linprog(-(G[:3].T @ dn), bounds=list(zip(lim.u_min, lim.u_max)), method="highs")
    assert reach == pytest.approx(-lp.fun, rel=1e-10)
    sc = beyond_workspace(NAMES, G, lim, d, 0.04, factor=1.5)
    np.testing.assert_allclose(sc.wanted[-1, :3], 1.5 * reach * dn, rtol=1e-12)
    # the target is out of reach: the bounded inverse leaves a residual
    u = static_inverse(G, sc.wanted[-1], lim.u_min, lim.u_max)
    assert np.linalg.norm(G @ u - sc.wanted[-1]) > 0.1 * reach


# ----------------------------------------------------------------------------------------
# Metrics against closed forms
# ----------------------------------------------------------------------------------------
def test_metrics_of_a_first_order_step():
    """y = 1 − e^{−t/τ}: 2 % settling at τ ln 50, no overshoot, RMS error √(τ/(2T))."""
    h, tau, T = 1e-3, 0.1, 3000
    t = np.arange(T + 1) * h
    y = np.column_stack([1 - np.exp(-t / tau), np.zeros_like(t)])
    w = np.column_stack([np.ones_like(t), np.zeros_like(t)])
    w[0] = 0.0  # at rest before the step
    y[0] = 0.0
    m = scenario_metrics(synthetic_result(y, h), w, ("tip.x", "tip.y"))
    a = m.axis("tip.x")
    assert a.settling_time == pytest.approx(tau * np.log(50), abs=2 * h)
    assert a.overshoot == 0.0
    assert a.rms_error == pytest.approx(np.sqrt(tau / (2 * T * h)), rel=0.01)
    assert a.steady_state_error == pytest.approx(np.exp(-2.9 / tau), rel=0.5)  # e^-29
    assert m.axis("tip.y").overshoot is None and m.axis("tip.y").settling_time == 0.0


def test_metrics_of_a_second_order_step():
    """Overshoot exp(−ζπ/√(1−ζ²)) of an underdamped step; saturation and manifold."""
    h, zeta, wn, T = 1e-3, 0.2, 2 * np.pi * 2.0, 6000
    t = np.arange(T + 1) * h
    wd = wn * np.sqrt(1 - zeta ** 2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / np.sqrt(1 - zeta ** 2) * np.sin(wd * t))
    w = np.ones_like(t)
    w[0] = 0.0
    sat = np.zeros((T, 2), np.int8)
    sat[: T // 4, 1] = -1
    x_r = np.outer(np.exp(-t), [3.0, 4.0])  # ‖x_r‖² ≤ 25
    res = synthetic_result(y[:, None], h, sat=sat, x_r=x_r)
    m = scenario_metrics(res, w[:, None], ("tip.x",), manifold_radius_sq=25.0 + 1e-12)
    assert m.axis("tip.x").overshoot == pytest.approx(np.exp(-zeta * np.pi / np.sqrt(1 - zeta ** 2)), rel=1e-4)
    # envelope bound: settled by ln(50 / √(1−ζ²)) / (ζ ω_n)
    assert m.axis("tip.x").settling_time <= np.log(50 / np.sqrt(1 - zeta ** 2)) / (zeta * wn) + h
    assert m.saturation_fraction == (0.0, 0.25)
    assert m.within_manifold and m.max_reduced_state_sq == pytest.approx(25.0)
    assert not scenario_metrics(res, w[:, None], ("tip.x",), manifold_radius_sq=24.0).within_manifold
    d = m.to_dict()
    assert d["axes"]["tip.x"]["overshoot"] == m.axis("tip.x").overshoot


def test_settling_time_and_push_metrics_on_synthetic_data():
    assert settling_time(np.array([1.0, 0.5, 0.01, 0.0]), 0.1, 0.5) == 1.0
    assert settling_time(np.array([1.0, 0.5, 0.01, 0.2]), 0.1, 0.5) is None
    h, T = 0.01, 400
    t = np.arange(T + 1) * h
    push = Push([0, 1.0, 0], start=1.0, duration=0.5)
    dev = np.where(t < 1.0, 0.0, np.where(t < 1.5, 1e-2, 1e-2 * np.exp(-(t - 1.5) / 0.2)))
    y = np.column_stack([np.zeros_like(t), dev])
    m = scenario_metrics(synthetic_result(y, h), np.zeros_like(y), ("tip.x", "tip.y"), push=push)
    assert m.push.peak_deviation == pytest.approx(1e-2)
    assert m.push.recovery_time == pytest.approx(0.2 * np.log(50), abs=h)
    m = scenario_metrics(synthetic_result(y, h), np.zeros_like(y), ("tip.x", "tip.y"), push=push,
                         recovery_tolerance=1e-3)
    assert m.push.recovery_time == pytest.approx(0.2 * np.log(10), abs=h)


# ----------------------------------------------------------------------------------------
# On the beam: reference input, sinusoid, open-loop baseline
# ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def beam_loop():
    from softtrack_cli.model.loads import region_load
    from softtrack_cli.simulate.loop_plants import FullOrderPlant

    mesh, mech, red, design = build_loop()
    load = region_load(mesh.nodes, mech.free_dofs, mesh.markers[0].point, PUSH_RADIUS)
    plant = FullOrderPlant.accurate(mech, H, load=load, W=red.W)
    return mech, design, plant, ActuatorLimits.from_mechanical(mech)


def test_reference_input_of_both_reference_kinds(beam_loop):
    import dataclasses

    mech, design, _, lim = beam_loop
    assert reference_kind(design) == "decoupled"
    sc = point_to_point(mech.tracked_names, [[0, 5e-4, 0]], H, hold=1.0)
    np.testing.assert_array_equal(reference_input(design, sc.wanted, lim), sc.wanted[:-1])
    red = design.reduced
    plant_ref = dataclasses.replace(design, A_s=red.A, B_s=red.B, C_s=red.C_t)
    assert reference_kind(plant_ref) == "plant"
    s = reference_input(plant_ref, sc.wanted, lim)
    dc = red.C_t @ np.linalg.solve(np.eye(red.r) - red.A, red.B)
    np.testing.assert_allclose(s[-1] @ dc.T, sc.wanted[-1], atol=1e-12)  # feasible: exact
    assert np.all(s >= lim.u_min - 1e-15) and np.all(s <= lim.u_max + 1e-15)


def test_static_gain_is_the_full_model_dc_gain(beam_loop):
    mech = beam_loop[0]
    G = static_gain(mech)
    dense = mech.C_t.toarray() @ np.linalg.solve(mech.K.toarray(), mech.H.T.toarray())
    np.testing.assert_allclose(G, dense, rtol=1e-9)


def test_open_loop_baseline_reaches_a_feasible_target_on_the_nominal_plant(beam_loop):
    mech, _, plant, lim = beam_loop
    G = static_gain(mech)
    sc = point_to_point(mech.tracked_names, [[0, 4e-4, 0]], H, hold=6.0)
    ol = run_baseline(sc, plant, lim, G)
    m = scenario_metrics(ol, sc.wanted, mech.tracked_names)
    assert m.axis("tip.y").steady_state_error < 1e-6 * 4e-4  # exact static inverse
    assert m.axis("tip.y").overshoot > 0.3  # and the lightly damped robot rings (Fig. 5)


def test_sinusoid_tracking_follows_the_reference_model(beam_loop):
    """Fig. 9 on the beam: tip.y follows 0.4 mm at 0.2 Hz with tip.x = 0; after the start,
    the plant stays within a few % of the amplitude of the reference model's output."""
    mech, design, plant, lim = beam_loop
    sc = sinusoid(mech.tracked_names, 4e-4, 0.2, H, duration=10.0, axis="y", lead=0.0)  # no constant segment
    res = run_scenario(sc, design, plant, lim)
    k0 = int(round(5.0 / H))
    err_ref = np.abs(res.y_t[k0:, 1] - res.y_ref[k0:, 1]).max()
    assert err_ref < 0.1 * 4e-4
    assert np.abs(res.y_t[k0:, 1]).max() > 0.5 * 4e-4  # it does move
    m = scenario_metrics(res, sc.wanted, mech.tracked_names)
    assert m.axis("tip.y").settling_time is None and m.finite  # no constant segments
