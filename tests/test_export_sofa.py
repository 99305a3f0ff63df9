"""The SOFA export: the generated SofaPython3 controller on a stand-in SoftRobots scene in mm,
kg, s, driven by softtrack's own full-order plant.

SOFA is not on PyPI: tests/sofa_standin/Sofa mirrors SofaPython3's API (here
``Sofa.Core.Controller``, ``node.addObject(controller)``, ``Sofa.Simulation.animate`` with
its event dictionaries). Each control period the test puts the plant's outputs into the
scene (the tip marker's position, each cable's attached point so that the cable is as much
shorter as the plant says), animates the scene for the ``h / dt`` SOFA steps of one period,
reads back each ``CableConstraint``'s ``value`` and steps the plant with the tension it
means (SOFA's convention: an impulse, force × dt, in mN). A Python runtime given the plant's
outputs directly, in SI, must command the same tensions.

Test model: the beam of test_closed_loop.py with the model-following law.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from softtrack_cli.export.bundle import build_bundle
from softtrack_cli.export.sofa import write_sofa
from softtrack_cli.runtime import Controller, write_bundle
from softtrack_cli.simulate.closed_loop import ActuatorLimits
from softtrack_cli.simulate.loop_plants import FullOrderPlant
from softtrack_cli.simulate.scenarios import point_to_point, shape_reference
from test_closed_loop import H  # noqa: E402
from test_runtime import model_following_loop  # noqa: E402

STANDIN = Path(__file__).resolve().parent / "sofa_standin"
MM = 1e-3   # m per scene length unit
MN = 1e-3   # N per scene force unit (mm, kg, s)


@pytest.fixture(scope="module")
def mf_loop():
    return model_following_loop()


@pytest.fixture()
def sofa(monkeypatch):
    monkeypatch.syspath_prepend(str(STANDIN))
    for name in [m for m in sys.modules if m == "Sofa" or m.startswith("Sofa.") or m == "softtrack_cli.sofa.controller"]:
        monkeypatch.delitem(sys.modules, name)
    import Sofa.Core
    import Sofa.Simulation

    return Sofa


@pytest.fixture(scope="module")
def exported(mf_loop, tmp_path_factory):
    mech, _red, design = mf_loop
    bundle, _ = build_bundle(design, mech, ActuatorLimits.from_mechanical(mech), feedforward=None,
                             anti_windup="back-calculation", back_calculation_gain=1.0, shaping_enabled=False,
                             certified=True, verdict="robot", provenance={}, softtrack_version="0.1.0")
    folder = tmp_path_factory.mktemp("sofa")
    write_bundle(folder / "controller_bundle.json", bundle)
    (path,) = write_sofa(bundle, folder, "certified for the robot (test)", length_unit="mm", mass_unit="kg",
                         length_to_m=MM, force_to_N=MN)
    return mech, design, bundle, path


def load_module(path: Path):
    spec = importlib.util.spec_from_file_location("softtrack_sofa_generated", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class Scene:
    """A SoftRobots-like scene in mm: each cable a pull point and one attached point, the tip
    a mapped point. ``show(y_m)`` puts measured outputs (m, from the undeformed rest) into it."""

    PULL = {"cable1": [0.0, 4.0, 0.0], "cable2": [0.0, -4.0, 0.0]}
    ATTACHED = {"cable1": [100.0, 4.0, 0.0], "cable2": [100.0, -4.0, 0.0]}
    TIP = [100.0, 0.0, 5.0]

    def __init__(self, Sofa, dt: float) -> None:
        self.root = Sofa.Core.Node("root", dt=dt, gravity=[0.0, 0.0, -9810.0])
        robot = self.root.addChild("robot")
        self.cables, self.cable_states = [], []
        for name in ("cable1", "cable2"):
            node = robot.addChild(name)
            self.cable_states.append(node.addObject("MechanicalObject", position=[self.ATTACHED[name]]))
            self.cables.append(node.addObject("CableConstraint", name="cable", indices=[0],
                                              pullPoint=self.PULL[name], hasPullPoint=True,
                                              valueType="displacement", value=[0.0]))
        self.tip = robot.addChild("tip").addObject("MechanicalObject", position=[self.TIP])
        Sofa.Simulation.init(self.root)

    def show(self, y_m: np.ndarray) -> None:
        tip = np.array(self.TIP, float)
        tip[:2] += y_m[:2] / MM
        self.tip.findData("position").value = tip[None, :]
        for j, name in enumerate(("cable1", "cable2")):
            P, X0 = np.array(self.PULL[name]), np.array(self.ATTACHED[name])
            L0 = np.linalg.norm(X0 - P)
            shortening = y_m[2 + j] / MM
            self.cable_states[j].findData("position").value = (P + (L0 - shortening) * (X0 - P) / L0)[None, :]

    def tensions(self, dt: float) -> np.ndarray:
        """What the cables' values mean: impulse (mN·s) / dt → N."""
        return np.array([float(c.findData("value").value[0]) * MN / dt for c in self.cables])


def closed_loop(sofa, module, bundle, mech, steps_per_period: int, T: int, **controller_kwargs):
    """The scene and a reference runtime on one plant; returns (scene tensions, runtime tensions)."""
    dt = H / steps_per_period
    scene = Scene(sofa, dt)
    ctrl = module.add_controller(scene.root, cables=scene.cables, markers={"tip": scene.tip}, **controller_kwargs)
    opts = {k: v for k, v in controller_kwargs.items() if k in ("on_invalid",)}
    reference = Controller.from_bundle(bundle, **opts)
    plant = FullOrderPlant.accurate(mech, H)
    state = plant.initial()
    wanted, s_star = controller_kwargs.get("wanted"), controller_kwargs.get("s_star")
    got, expected = [], []
    for k in range(T):
        y, _ = plant.outputs(state)
        y_sensors = y + bundle.measured.offset  # from the undeformed rest
        scene.show(y_sensors)
        for i in range(steps_per_period):
            sofa.Simulation.animate(scene.root, dt)
            if i == 0:
                lam = scene.tensions(dt)
            else:  # held over the period, as an impulse per SOFA step
                np.testing.assert_allclose(scene.tensions(dt), lam, rtol=1e-15, atol=0)
        if s_star is None:
            expected.append(reference.step(y_sensors, wanted[min(k + bundle.preview, len(wanted) - 1)]))
        else:
            expected.append(reference.step_with_s_star(y_sensors, s_star[k]))
        got.append(lam)
        state = plant.step(state, lam - bundle.pretension)
    assert [str(c.findData("valueType").value) for c in scene.cables] == ["force", "force"]
    return np.array(got), np.array(expected), ctrl


def test_the_sofa_controller_drives_the_scene_as_the_runtime_does(sofa, exported):
    mech, _design, bundle, path = exported
    module = load_module(path)
    assert module.CABLES == ("cable1", "cable2") and module.LENGTH_TO_M == MM and module.FORCE_TO_N == MN
    sc = point_to_point(mech.tracked_names, [[0, 1e-3, 0]], H, hold=1.5, move_time=0.4)
    got, expected, ctrl = closed_loop(sofa, module, bundle, mech, 2, sc.T, wanted=sc.wanted)
    # the scene round trip (m → mm → a cable length → a shortening → m) costs the cancellation
    # of L0 − L (100 mm against micrometres): about 1e-16 × 1e5 relative
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9 * float(np.max(bundle.tension_max)))
    assert len(ctrl.tensions) == sc.T  # one control sample per period of two SOFA steps
    # the loop tracks: the last tensions hold the tip near the target (model-following, exact shaping)
    assert np.all(np.abs(got[-1] - bundle.pretension) > 1e-4)


def test_the_sofa_controller_takes_a_reference_series_and_the_first_sample_as_operating_point(sofa, exported):
    mech, design, bundle, path = exported
    module = load_module(path)
    limits = ActuatorLimits.from_mechanical(mech)
    sc = point_to_point(mech.tracked_names, [[5e-4, 0, 0]], H, hold=0.8, move_time=0.4)
    s_star = shape_reference(design, sc.wanted, limits).s_star
    got, expected, _ = closed_loop(sofa, module, bundle, mech, 1, s_star.shape[0], s_star=s_star,
                                   operating_point="first")
    # at rest the first sample is the bundle's operating point, to the scene's rounding
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-8 * float(np.max(bundle.tension_max)))


def test_the_sofa_controller_refuses_what_it_cannot_read(sofa, exported):
    _mech, _design, _bundle, path = exported
    module = load_module(path)
    scene = Scene(sofa, H)
    with pytest.raises(ValueError, match="'tip.x' is neither a cable .* nor a coordinate of a given marker"):
        module.add_controller(scene.root, cables=scene.cables, markers={}, wanted=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="exactly one of wanted= .* and s_star="):
        module.add_controller(scene.root, cables=scene.cables, markers={"tip": scene.tip})
    ctrl = module.add_controller(scene.root, cables={"cable1": scene.cables[0], "cable2": scene.cables[1]},
                                 markers={"tip": scene.tip}, wanted=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="does not divide the control period"):
        ctrl.onAnimateBeginEvent({"type": "AnimateBeginEvent", "isHandled": False, "dt": 0.03})


def test_the_generated_file_states_the_convention_and_the_verdict(exported):
    _, _, _bundle, path = exported
    text = path.read_text()
    assert text.startswith('"""softtrack controller for a SOFA scene: certified for the robot (test).')
    assert 'valueType "force"' in text and "value = tension × dt" in text
    doc = json.loads((path.parent / "controller_bundle.json").read_text())
    assert doc["certificate"]["certified_for_robot"] is True


@pytest.mark.parametrize("has_pull_point", [True, False])
def test_a_cable_is_measured_as_softrobots_measures_it(sofa, has_pull_point):
    """CableModel's length: from the pull point (or, without one, from the first point)
    through the points at ``indices``; the shortening is the initial length minus it, the
    initial length ``cableInitialLength`` when the scene sets it."""
    from softtrack_cli.sofa.controller import CableSensor

    root = sofa.Core.Node("root")
    node = root.addChild("cable")
    rest = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 10.0], [3.0, 0.0, 14.0], [3.0, 0.0, 20.0]])
    node.addObject("MechanicalObject", position=rest)
    cable = node.addObject("CableConstraint", indices=[1, 2, 3], pullPoint=[0.0, 0.0, -5.0],
                           hasPullPoint=has_pull_point)
    sofa.Simulation.init(root)
    sensor = CableSensor(cable)
    first = np.array([0.0, 0.0, -5.0]) if has_pull_point else rest[1]
    length0 = np.linalg.norm(rest[1] - first) + 5.0 + 6.0
    assert sensor.initial_length == pytest.approx(length0, rel=1e-15)
    moved = rest.copy()
    moved[3] = [3.0, 0.0, 18.5]           # the last point pulled 1.5 back along the cable
    node.getMechanicalState().findData("position").value = moved
    assert sensor.shortening() == pytest.approx(1.5, rel=1e-14)
    set_length = node.addObject("CableConstraint", name="c2", indices=[1, 2, 3], pullPoint=[0.0, 0.0, -5.0],
                                hasPullPoint=has_pull_point, cableInitialLength=100.0)
    assert CableSensor(set_length).shortening() == pytest.approx(100.0 - (length0 - 1.5), rel=1e-14)
