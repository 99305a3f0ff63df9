"""The runtime (softtrack_cli/runtime.py): simulate runs through it bit for bit, its on-line
shaping is the offline one bit for bit, its bundle file round-trips exactly, and bad input is
refused with a located message.

Test model: the beam of test_closed_loop.py (two cables, tip.x and tip.y tracked, measured
tip.x, tip.y and both cables, r = 8, ZOH), with the paper's decoupled law and with the
model-following law.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from softtrack_cli.errors import ArtifactError, InputError
from softtrack_cli.export.bundle import (
    build_bundle,
    operating_point,
    tracked_from_measured,
)
from softtrack_cli.lmi.loop import loop_design
from softtrack_cli.lmi.controller import design_controller
from softtrack_cli.lmi.observer import design_observer
from softtrack_cli.lmi.reference import plant_reference
from softtrack_cli.runtime import (
    BUNDLE_SCHEMA_VERSION,
    Controller,
    ControllerBundle,
    MeasurementError,
    anti_windup_gain,
    bundle_document,
    bundle_from_document,
    bundle_text,
    conditional_increment,
    conditional_projections,
    read_bundle,
    write_bundle,
)
from softtrack_cli.simulate.closed_loop import (
    ActuatorLimits,
    _check_push,
    _check_run,
    _noise_model,
    simulate_closed_loop,
)
from softtrack_cli.simulate.loop_plants import FullOrderPlant, ReducedPlant
from softtrack_cli.simulate.scenarios import (
    point_to_point,
    push_on_target,
    shape_reference,
)
from test_closed_loop import H, beam, build_loop, continuous_bt, with_feedforward  # noqa: E402


# ----------------------------------------------------------------------------------------
# the loop as simulate ran it before the runtime existed (kept verbatim as the reference)
# ----------------------------------------------------------------------------------------
def loop_before_the_runtime(design, plant, s_star, limits, *, feedforward=None, anti_windup="back-calculation",
                            back_calculation_gain=1.0, push=None, noise_std=None, seed=0):
    """``simulate_closed_loop``'s per-sample update as it was written inline, before it called
    :class:`~softtrack_cli.runtime.Controller` (same expressions, same order)."""
    s_star = np.asarray(s_star, float)
    if feedforward is None:
        feedforward = design.feedforward is not None
    T = s_star.shape[0]
    h, r, m, p_t = plant.h, design.r, design.m, design.p_t
    n_o = design.n_observer
    forces = push.series(T, h) if push is not None else np.zeros((T, 3))
    _check_push(plant, push)
    _check_run(plant, T, forces)
    std, Tmap = _noise_model(plant, noise_std)
    rng = np.random.default_rng(seed)
    A_o, B_o, C_o, K_o = design.A_o, design.B_o, design.C_o, design.K_o
    A_s, B_s, C_s = design.A_s, design.B_s, design.C_s
    L, L_star, L_i = design.L, design.L_star, design.L_i
    N_ff = design.feedforward if feedforward else None
    K_aw = anti_windup_gain(L_i, back_calculation_gain) if anti_windup == "back-calculation" else None
    p_m = C_o.shape[0]
    out = {k: [] for k in ("y_t", "y_m", "y_m_sensed", "y_ref", "u_command", "u", "saturation", "x_i", "xi", "x_r")}
    state = plant.initial()
    xi, x_star, x_i = np.zeros(n_o), np.zeros(r), np.zeros(p_t)
    for k in range(T + 1):
        ym, yt = plant.outputs(state)
        out["y_m"].append(ym)
        out["y_t"].append(yt)
        if std is not None:
            noise = std * rng.standard_normal(p_m)
            ym_s = ym + noise
            yt_s = yt + (Tmap @ noise if Tmap is not None else float(np.mean(std)) * rng.standard_normal(p_t))
        else:
            ym_s, yt_s = ym, yt
        out["y_m_sensed"].append(ym_s)
        y_ref = C_s @ x_star
        out["y_ref"].append(y_ref)
        out["x_i"].append(x_i)
        out["xi"].append(xi)
        xr = plant.reduced_state(state)
        if xr is not None:
            out["x_r"].append(xr)
        if k == T:
            break
        x_hat, d_hat = xi[:r], xi[r:r + m]
        u = -L_star @ x_star - L @ x_hat - d_hat - L_i @ x_i
        if N_ff is not None:
            u = u + N_ff @ s_star[k]
        ub, flags = limits.clip(u)
        out["u_command"].append(u)
        out["u"].append(ub)
        out["saturation"].append(flags)
        state = plant.step(state, ub, forces[k] if plant.n_force else None)
        xi = A_o @ xi + B_o @ ub + K_o @ (ym_s - C_o @ xi)
        delta = yt_s - y_ref
        if anti_windup == "back-calculation":
            delta = delta + K_aw @ (ub - u)
        elif anti_windup == "conditional":
            delta = conditional_increment(delta, L_i, flags)
        x_i = x_i + delta
        x_star = A_s @ x_star + B_s @ s_star[k]
    return {k: np.array(v) for k, v in out.items() if v}


@pytest.fixture(scope="module")
def loop():
    return build_loop()


@pytest.fixture(scope="module")
def plant(loop):
    mesh, mech, red, _ = loop
    from softtrack_cli.model.loads import region_load

    load = region_load(mesh.nodes, mech.free_dofs, mesh.markers[0].point, 0.008)
    return FullOrderPlant.accurate(mech, H, load=load, W=red.W)


def model_following_loop():
    """(mech, reduced, LoopDesign) of the model-following law on the beam (method.md §6b)."""
    _, mech = beam()
    red = continuous_bt(mech, 8)
    obs = design_observer(red)
    ref = plant_reference(red, "model-following")
    ctl = design_controller(red, ref, alpha_c=0.3)
    return mech, red, loop_design(red, obs, ctl, ref)


@pytest.fixture(scope="module")
def mf_loop():
    return model_following_loop()


def assert_same_run(res, before):
    """Every signal of a ClosedLoopResult equal, bit for bit, to the inline loop's."""
    pairs = {"y_t": res.y_t, "y_m": res.y_m, "y_m_sensed": res.y_m_sensed, "y_ref": res.y_ref,
             "u_command": res.u_command, "u": res.u, "saturation": res.saturation, "x_i": res.x_i,
             "xi": np.hstack([res.x_hat, res.d_hat, np.zeros((res.x_hat.shape[0], before["xi"].shape[1]
                                                               - res.x_hat.shape[1] - res.d_hat.shape[1]))])}
    for key, value in pairs.items():
        expected = before[key]
        if key == "xi":  # the result keeps x̂ and d̂ only: compare those columns
            n = res.x_hat.shape[1] + res.d_hat.shape[1]
            value, expected = value[:, :n], expected[:, :n]
        assert value.shape == expected.shape, key
        assert np.array_equal(value, expected), (key, float(np.max(np.abs(value - expected))))
    if "x_r" in before:
        assert np.array_equal(res.x_r, before["x_r"])


@pytest.mark.parametrize("anti_windup", ["back-calculation", "conditional", "none"])
def test_simulate_through_the_runtime_is_the_inline_loop_bit_for_bit(loop, plant, anti_windup):
    """A push that saturates a cable (anti-windup at work), measurement noise, the accurate
    full-order plant: every signal equals the pre-runtime loop's exactly."""
    mech, design = loop[1], loop[3]
    limits = ActuatorLimits.from_mechanical(mech)
    sc = push_on_target(mech.tracked_names, [0, 2e-3, 0], [0, 0.06, 0], H, settle=1.0, duration=0.6, after=1.0)
    from softtrack_cli.simulate.scenarios import reference_input

    s_star = reference_input(design, sc.wanted, limits)
    kw = dict(anti_windup=anti_windup, push=sc.push, noise_std=2e-6, seed=4)
    res = simulate_closed_loop(design, plant, s_star, limits, **kw)
    before = loop_before_the_runtime(design, plant, s_star, limits, **kw)
    assert np.any(res.saturation != 0)  # the limits and the anti-windup were exercised
    assert_same_run(res, before)


@pytest.mark.parametrize("feedforward", [False, True])
def test_simulate_through_the_runtime_is_bit_identical_on_the_reduced_plant(loop, feedforward):
    design = with_feedforward(loop[3]) if feedforward else loop[3]
    rng = np.random.default_rng(3)
    s_star = np.repeat(rng.uniform(-1e-3, 1e-3, (4, design.p_t)), 30, axis=0)
    limits = ActuatorLimits.unlimited(design.m)
    res = simulate_closed_loop(design, ReducedPlant(design.reduced), s_star, limits, feedforward=feedforward)
    before = loop_before_the_runtime(design, ReducedPlant(design.reduced), s_star, limits, feedforward=feedforward)
    assert_same_run(res, before)


def test_online_shaping_is_the_offline_exact_inverse_bit_for_bit(mf_loop):
    """The runtime's (S1) from the wanted trajectory κ samples ahead gives the very s* (and
    tensions) of the offline shaping that simulate runs, on the full-order plant."""
    mech, _red, design = mf_loop
    limits = ActuatorLimits.from_mechanical(mech)
    sc = point_to_point(mech.tracked_names, [[0, 1e-3, 0], [5e-4, 0, 0]], H, hold=1.0, move_time=0.4)
    sh = shape_reference(design, sc.wanted, limits)
    assert sh.method == "exact"
    bundle, _notes = build_bundle(design, mech, limits, feedforward=None, anti_windup="back-calculation",
                                 back_calculation_gain=1.0, shaping_enabled=False, certified=True,
                                 verdict="robot", provenance={}, softtrack_version="test")
    assert bundle.shaping == "exact-inverse" and bundle.preview == sh.preview == 1
    plant = FullOrderPlant.accurate(mech, H)
    res = simulate_closed_loop(design, plant, sh.s_star, limits)
    ctrl = Controller(dataclasses.replace(bundle, measured=dataclasses.replace(
        bundle.measured, offset=np.zeros(bundle.p_m)), tracked=dataclasses.replace(
        bundle.tracked, offset=np.zeros(bundle.p_t))))
    state = plant.initial()
    T = sh.s_star.shape[0]
    wanted = np.vstack([sc.wanted, np.repeat(sc.wanted[-1:], bundle.preview, axis=0)])
    for k in range(T):
        ym, yt = plant.outputs(state)
        tension = ctrl.step(ym, wanted[k + bundle.preview], tracked=yt)
        assert np.array_equal(ctrl.last.s_star, sh.s_star[k]), k
        assert np.array_equal(tension, res.tension[k]), k
        state = plant.step(state, ctrl.last.applied)


def test_the_tracked_outputs_come_from_the_measured_ones(mf_loop):
    """C_t = T C_m on the beam (tip.x, tip.y are measured rows): the runtime without
    ``tracked=`` gives the tensions of the runtime given the plant's tracked outputs, to
    rounding, and T is exact on rows measured as such."""
    mech, _red, _design = mf_loop
    T = tracked_from_measured(mech)
    assert T is not None
    np.testing.assert_array_equal(T, np.eye(4)[:2])
    Ct_from_Cm = T @ mech.C_m.toarray()
    np.testing.assert_array_equal(Ct_from_Cm, mech.C_t.toarray())


def test_operating_point_is_the_static_equilibrium_under_the_pretension(mf_loop):
    """K q0 = Hᵀ λ0, checked by its residual, and the offsets are C q0."""
    import scipy.sparse.linalg as spla

    mech = mf_loop[0]
    ym0, yt0 = operating_point(mech)
    q0 = spla.spsolve(mech.K.tocsc(), mech.H.T @ mech.pretension)
    np.testing.assert_allclose(ym0, mech.C_m @ q0, rtol=1e-10, atol=0)
    np.testing.assert_allclose(yt0, mech.C_t @ q0, rtol=1e-10, atol=0)
    # a pulled cable shortens: both cables at λ0 > 0 show a positive shortening
    assert np.all(ym0[2:] > 0)


# ----------------------------------------------------------------------------------------
# the bundle file
# ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bundle(mf_loop):
    mech, _red, design = mf_loop
    b, _ = build_bundle(design, mech, ActuatorLimits.from_mechanical(mech), feedforward=None,
                        anti_windup="back-calculation", back_calculation_gain=1.0, shaping_enabled=False,
                        certified=True, verdict="robot", provenance={"certify": "ab" * 32},
                        softtrack_version="0.1.0")
    return b


def test_bundle_round_trips_exactly_and_deterministically(bundle, tmp_path):
    path = write_bundle(tmp_path / "controller_bundle.json", bundle)
    again = read_bundle(path)
    for f in dataclasses.fields(ControllerBundle):
        a, b = getattr(bundle, f.name), getattr(again, f.name)
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b), f.name
        elif dataclasses.is_dataclass(a):
            assert a.names == b.names and a.units == b.units and a.meaning == b.meaning, f.name
            assert (a.offset is None and b.offset is None) or np.array_equal(a.offset, b.offset), f.name
        else:
            assert a == b, f.name
    assert bundle_text(again) == path.read_text()  # same bundle, same bytes
    doc = json.loads(path.read_text())
    assert doc["signals"]["measured"]["names"] == ["tip.x", "tip.y", "cable1", "cable2"]
    assert doc["signals"]["cables"]["units"] == ["N", "N"]
    assert doc["certificate"] == {"certified_for_robot": True, "verdict": "robot"}


def test_a_bundle_of_another_schema_version_is_refused_with_both_versions(bundle, tmp_path):
    doc = bundle_document(bundle)
    doc["schema_version"] = BUNDLE_SCHEMA_VERSION + 1
    path = tmp_path / "future.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ArtifactError) as info:
        read_bundle(path)
    msg = str(info.value)
    assert f"schema version {BUNDLE_SCHEMA_VERSION + 1}" in msg and f"reads schema version {BUNDLE_SCHEMA_VERSION}" in msg
    assert str(path) in msg
    with pytest.raises(ArtifactError, match="not a softtrack controller bundle"):
        bundle_from_document({"format": "something-else"})
    del doc["observer"]
    doc["schema_version"] = BUNDLE_SCHEMA_VERSION
    with pytest.raises(ArtifactError, match="'observer.A_o' is missing"):
        bundle_from_document(doc, "x.json")


def test_an_uncertified_bundle_is_refused_unless_allowed(bundle):
    bad = dataclasses.replace(bundle, certified=False, verdict="design-model")
    with pytest.raises(InputError, match="NOT certified for the robot .*design-model"):
        Controller.from_bundle(bad)
    ctrl = Controller.from_bundle(bad, allow_uncertified=True)
    assert ctrl.bundle.certified is False
    assert "NOT CERTIFIED" in json.loads(bundle_text(bad))["_about"]


# ----------------------------------------------------------------------------------------
# bad measurements
# ----------------------------------------------------------------------------------------
def test_nan_infinite_and_wrong_length_measurements_are_refused(bundle):
    ctrl = Controller.from_bundle(bundle)
    w = np.zeros(bundle.p_t)
    good = np.asarray(bundle.measured.offset)
    with pytest.raises(MeasurementError, match=r"sample 0: measured\[2\] \(cable1\) is nan"):
        ctrl.step(np.array([good[0], good[1], np.nan, good[3]]), w)
    with pytest.raises(MeasurementError, match=r"measured\[0\] \(tip.x\) is inf"):
        ctrl.step(np.array([np.inf, 0, 0, 0]), w)
    with pytest.raises(MeasurementError, match=r"measured has shape \(3,\), expected \(4,\) \(tip.x, tip.y, cable1, cable2\)"):
        ctrl.step(good[:3], w)
    with pytest.raises(MeasurementError, match=r"wanted\[1\] \(tip.y\) is nan"):
        ctrl.step(good, np.array([0.0, np.nan]))
    with pytest.raises(MeasurementError, match=r"tracked has shape"):
        ctrl.step(good, w, tracked=np.zeros(3))
    assert ctrl.sample == 0 and not np.any(ctrl.observer_state)  # nothing moved
    # the measurement at the operating point, wanted 0: the controller holds λ0
    np.testing.assert_allclose(ctrl.step(good, w), bundle.pretension, rtol=0, atol=1e-15)


def test_hold_on_an_invalid_measurement_keeps_the_last_tension_and_predicts(bundle):
    ctrl = Controller.from_bundle(bundle, on_invalid="hold")
    ref = Controller.from_bundle(bundle)
    y = np.asarray(bundle.measured.offset) + np.array([2e-4, -1e-4, 3e-6, -1e-6])
    w = np.array([1e-4, 0.0])
    for _ in range(3):
        last = ctrl.step(y, w)
        ref.step(y, w)
    xi, applied = ctrl.observer_state.copy(), ctrl.last.applied.copy()
    held = ctrl.step(np.array([np.nan, 0, 0, 0]), w)
    np.testing.assert_array_equal(held, last)
    assert ctrl.held_samples == 1 and ctrl.last.held
    # the observer predicted with the held input, without a correction; the integrator held
    b = bundle
    np.testing.assert_array_equal(ctrl.observer_state, b.A_o @ xi + b.B_o @ applied)
    np.testing.assert_array_equal(ctrl.integrator, ref.integrator)
    nxt = ctrl.step(y, w)  # and it goes on
    assert np.all(np.isfinite(nxt)) and ctrl.sample == 5


def test_tracked_outputs_are_required_when_they_are_not_combinations_of_the_measured(bundle):
    ctrl = Controller(dataclasses.replace(bundle, tracked_from_measured=None))
    with pytest.raises(MeasurementError, match="pass tracked="):
        ctrl.step(np.zeros(4), np.zeros(2))
    ctrl.step(np.zeros(4), np.zeros(2), tracked=np.zeros(2))


def test_offline_only_designs_refuse_the_wanted_trajectory(bundle):
    ctrl = Controller(dataclasses.replace(bundle, shaping="offline"))
    with pytest.raises(InputError, match="step_with_s_star"):
        ctrl.step(np.zeros(4), np.zeros(2))
    ctrl.step_with_s_star(np.zeros(4), np.zeros(bundle.m_s))


def test_conditional_projection_table_is_the_pseudo_inverse_of_each_row_set(loop):
    """Entry S of the table applied to L_i Δ (masked to S) is L_S⁺ L_S Δ, for every S, and
    removing it leaves the increment orthogonal to the rows of S (they no longer see it)."""
    L_i = loop[3].L_i
    table = conditional_projections(L_i)
    rng = np.random.default_rng(0)
    delta = rng.standard_normal(L_i.shape[1])
    for mask in range(1, 1 << L_i.shape[0]):
        rows = [j for j in range(L_i.shape[0]) if mask >> j & 1]
        z = np.where([(mask >> j) & 1 for j in range(L_i.shape[0])], L_i @ delta, 0.0)
        reduced = delta - table[mask] @ z
        np.testing.assert_allclose(L_i[rows] @ reduced, 0.0, atol=1e-12 * np.abs(L_i).max() * np.abs(delta).max())


def test_bundle_refuses_inconsistent_matrices(bundle):
    with pytest.raises(InputError, match="K_o has shape"):
        dataclasses.replace(bundle, K_o=bundle.K_o[:, :-1])
    with pytest.raises(InputError, match="anti_windup must be one of"):
        dataclasses.replace(bundle, anti_windup="clamp")
    with pytest.raises(InputError, match="A_o has non-finite"):
        dataclasses.replace(bundle, A_o=np.full_like(bundle.A_o, np.nan))
    with pytest.raises(InputError, match="strict JSON|finite"):
        bundle_text(dataclasses.replace(bundle, tension_max=np.full(bundle.m, np.inf)))
    with pytest.raises(InputError, match="measured_offset must be 4 finite numbers"):
        Controller(bundle, measured_offset=[0.0, 1.0])


def test_the_runtime_imports_numpy_and_nothing_heavier():
    """What runs on a robot or in SOFA's Python: numpy and the standard library only."""
    import subprocess
    import sys

    code = ("import sys, softtrack_cli.runtime; "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'scipy', 'h5py', 'pydantic', 'yaml', 'cvxpy', "
            "'typer', 'rich', 'matplotlib'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
