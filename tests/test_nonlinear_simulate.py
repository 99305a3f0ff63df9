"""Stage simulate on the nonlinear robot (``simulate.nonlinear``, method.md §10), end to end.

The small beam of ``configs/beam.yaml`` (10 cm, 540 free DOFs), its linear model the tangent
at the equilibrium under the pretension (``assemble.linearisation: equilibrium``), so that the
linear and the nonlinear plant are the same robot for small motions about the same point; both
plants at 20 substeps. Targets and push of 1e-6 of the length, where what separates the two
plants is the corotational nonlinearity (of the order of the amplitude, 1e-6) and the
nonlinear plant's filtered input jump (method.md §10; 4e-7 of a step response at 20
substeps); and the beyond-the-workspace scenario (Fig. 10–11), where the tip is deflected by
8 % of the length and the plants part.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from softtrack_cli.artifacts import open_artifact
from softtrack_cli.cli import main

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
BYO = Path(__file__).resolve().parent / "data" / "byo"

LENGTH = 0.1  # m, the beam's
TINY = 1e-6 * LENGTH  # m: targets and push response of 1e-6 of the length

#: How far the nonlinear tip may leave the linear one in the tiny scenarios, relative to the
#: linear tip's largest excursion: the nonlinearity (~1e-6) and the filtered input jump of
#: the nonlinear plant (~4e-7 of a step at 20 substeps) and the Newton tolerance (3e-5 of the
#: motion, on a nearly linear problem far less). Measured: 4e-6 (point to point), 1.1e-5
#: (push). With the linear model at rest instead, the plants differ by 1.5e-2 (the pretension's
#: tangent is not the rest one): the check can fail.
SMALL_MOTION_RTOL = 5e-5


def beam_config(**simulate) -> dict:
    data = yaml.safe_load((CONFIGS / "beam.yaml").read_text())
    data["assemble"]["linearisation"] = "equilibrium"
    # a lighter design than beam.yaml's (the loop, not the order search, is under test)
    data["reduce"].update(order=8, table_orders=[8], table_methods=["irka"])
    data["bound"].update(duration=3.0, n_random=4, n_chirp=2)
    data["simulate"] = {
        "nonlinear": True,
        "nonlinear_substeps": 20,  # the linear plant's (plant.substeps)
        "open_loop_baseline": False,
        "point_to_point": {"targets": [[0.0, TINY, 0.0], [0.0, 0.0, TINY]], "hold": 2.0},
        "push": {"target": [0.0, TINY, 0.0], "force": [0.0, 0.0, 1e-7], "settle": 2.0, "after": 2.0},
        "sinusoid": None,
        "beyond_workspace": {"direction": [0.0, 1.0, 0.0], "factor": 1.5, "hold": 2.0},
        **simulate,
    }
    return data


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The beam's pipeline with the nonlinear plant on: (simulation data, metrics, stdout)."""
    tmp = tmp_path_factory.mktemp("nonlinear")
    config = tmp / "beam.yaml"
    config.write_text(yaml.safe_dump(beam_config(), sort_keys=False))
    out = tmp / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-m", "softtrack_cli.cli", "run", str(config), "--out", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    art = open_artifact(out / "simulation.h5", "simulate")
    metrics = yaml.safe_load((out / "metrics.yaml").read_text())
    return art.read_all(), metrics, proc.stdout, out


def _tip(signals) -> np.ndarray:
    return np.asarray(signals["y_t"])[:, :3]  # tip.x, tip.y, tip.z come first in beam.yaml


@pytest.mark.slow  # the beam pipeline with the nonlinear plant, about 30 s
@pytest.mark.parametrize("name", ["point-to-point", "push"])
def test_small_motions_on_the_nonlinear_plant_are_the_linear_plant(run, name):
    data, metrics, _, _ = run
    sc = data["scenarios"][name]
    linear, nonlinear = _tip(sc["closed_loop"]), _tip(sc["nonlinear"])
    scale = np.abs(linear).max()
    assert scale == pytest.approx(TINY, rel=0.1)  # the loop took the tip to its tiny target
    np.testing.assert_array_equal(sc["nonlinear"]["t"], sc["closed_loop"]["t"])
    assert np.abs(nonlinear - linear).max() <= SMALL_MOTION_RTOL * scale
    # the same in the metrics: the nonlinear tip's RMS error is the linear one's
    cmp = metrics[name]["nonlinear_vs_linear"]
    assert cmp["relative"] <= 2 * SMALL_MOTION_RTOL
    cl, nl = metrics[name]["closed_loop"], metrics[name]["nonlinear"]
    assert nl["tip_reach"] == pytest.approx(cl["tip_reach"], rel=SMALL_MOTION_RTOL)
    # a nearly linear problem: the matrix at the equilibrium serves throughout
    assert metrics[name]["nonlinear_solver"]["refactorisations"] == 0


@pytest.mark.slow  # the beam pipeline with the nonlinear plant, about 30 s
def test_beyond_the_workspace_the_nonlinear_robot_parts_from_the_linear_one(run):
    data, metrics, _, _ = run
    entry = metrics["beyond-workspace"]
    cl, nl = entry["closed_loop"], entry["nonlinear"]
    # both saturate at the edge of their workspace; the corotational arm shortens and reaches
    # less far than the linear one (at 8 % of its length, by more than a tenth of the reach)
    assert cl["tip_reach"] > 0.05 * LENGTH
    assert entry["nonlinear_vs_linear"]["relative"] > 0.05
    assert nl["tip_reach"] < cl["tip_reach"]
    assert max(nl["peak_tension"]) == pytest.approx(0.5, abs=1e-9)  # the cable at its tension_max
    sc = data["scenarios"]["beyond-workspace"]
    assert np.all(np.isfinite(sc["nonlinear"]["y_t"]))


@pytest.mark.slow  # the beam pipeline with the nonlinear plant, about 30 s
def test_the_nonlinear_metrics_are_in_the_artifact_metrics_and_table(run):
    data, metrics, stdout, out = run
    nl = data["nonlinear"]
    assert nl["plant"] == "corotational" and int(nl["substeps"]) == 20 and int(nl["dofs"]) == 540
    for name in ("point-to-point", "push", "beyond-workspace"):
        sc = data["scenarios"][name]
        assert set(sc) == {"closed_loop", "nonlinear"}
        assert set(sc["nonlinear"]) == set(sc["closed_loop"])
        entry = metrics[name]
        assert set(entry["nonlinear"]) == set(entry["closed_loop"])
        assert len(entry["nonlinear"]["peak_tension"]) == 4
        assert entry["nonlinear"]["tip_rms_error"] is not None
        assert (out / f"simulate_{name}.png").stat().st_size > 1000
    push = metrics["push"]["nonlinear"]["push"]
    assert push is not None and push["recovered"]
    # the second column of the terminal tables, and the push line of the nonlinear robot
    for text in ("nonlinear RMS (mm)", "nonlinear steady (mm)", "nonlinear tip − wanted (mm)",
                 "simulate: push: nonlinear robot: push peak", "the corotational plant"):
        assert text in stdout, text


def test_a_model_from_files_is_refused_with_the_key_before_any_work(tmp_path, capsys):
    from softtrack_cli.config import load_config
    from softtrack_cli.preflight import refusals

    data = yaml.safe_load((CONFIGS / "beam.yaml").read_text())
    del data["mesh"]
    data["assemble"].update(source="files", files={
        "format": "sofa", "mass": str(BYO / "M.mtx"), "system_matrix": str(BYO / "S_h0.04.csv"),
        "cables": str(BYO / "H.mtx"), "outputs": str(BYO / "C.mtx"), "output_names": ["tip.x", "tip.y", "tip.z"]})
    data["assemble"].update(measured=["tip.x", "tip.y", "tip.z", "cable1", "cable2"],
                            tracked=["tip.x", "tip.y"])
    data["reduce"].update(order=8, candidate_orders=[8])
    config = tmp_path / "byo.yaml"
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    # without the key the config alone refuses nothing about the plant
    assert not [r for r in refusals(load_config(config)[0]) if r.key.startswith("simulate -> nonlinear")]
    data["simulate"] = {"nonlinear": True}
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as info:
        main(["run", str(config), "--out", str(out)])
    err = capsys.readouterr().err
    assert info.value.code == 2
    assert "[simulate -> nonlinear]" in err and "mesh" in err and "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())  # refused before any stage wrote anything
    # the stage alone refuses it too
    with pytest.raises(SystemExit) as info:
        main(["simulate", str(config), "--out", str(out)])
    assert info.value.code == 2
    assert "[simulate -> nonlinear]" in capsys.readouterr().err


def test_nonlinear_substeps_need_the_nonlinear_plant(tmp_path, capsys):
    data = yaml.safe_load((CONFIGS / "beam.yaml").read_text())
    data["simulate"]["nonlinear_substeps"] = 10
    config = tmp_path / "beam.yaml"
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(SystemExit) as info:
        main(["mesh", str(config), "--out", str(tmp_path / "out")])
    assert info.value.code == 2
    assert "nonlinear_substeps" in capsys.readouterr().err


def newton_fails_in_the_third_step(monkeypatch, column: int) -> None:
    """Make the corotational stepper's third call raise its own :class:`NewtonFailure`
    (at that step's time, residual 0.25, element 7, the given column); the calls before it
    step as usual."""
    from softtrack_cli.simulate import nonlinear_plant
    from softtrack_cli.simulate.nonlinear_plant import NewtonFailure

    step = nonlinear_plant.CorotationalStepper.step
    calls = {"n": 0}

    def failing(self, state, inputs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise NewtonFailure(state.t, 0.25, 7, column, "nodes [1, 2, 3, 4], det F = 0.01, largest strain 0.9")
        return step(self, state, inputs)

    monkeypatch.setattr(nonlinear_plant.CorotationalStepper, "step", failing)


@pytest.mark.slow  # the beam pipeline with the nonlinear plant, about 30 s
def test_a_newton_failure_names_the_scenario_and_time_and_writes_nothing(run, tmp_path, monkeypatch, capsys):
    """The stepper's own failure (tests/test_corotational.py provokes a real one) raised in the
    third period of the first scenario: the stage stops with the scenario, the time and the
    residual (exit 3), and the previous simulation.h5 is left as it was."""
    import shutil

    _, _, _, out = run
    work = tmp_path / "out"
    shutil.copytree(out, work)
    config = tmp_path / "beam.yaml"
    config.write_text(yaml.safe_dump(beam_config(), sort_keys=False))
    before = (work / "simulation.h5").read_bytes()
    newton_fails_in_the_third_step(monkeypatch, column=0)
    with pytest.raises(SystemExit) as info:
        main(["simulate", str(config), "--out", str(work), "--force"])
    err = capsys.readouterr().err
    assert info.value.code == 3
    assert "scenario 'point-to-point'" in err and "t = 0.0800 s" in err and "residual 2.500e-01" in err
    assert "Traceback" not in err
    assert (work / "simulation.h5").read_bytes() == before
    assert not [p for p in work.iterdir() if p.name.startswith(".") or p.suffix == ".tmp"]
