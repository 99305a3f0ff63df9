"""Stage bound on the nonlinear robot (``bound.plant: nonlinear``), ε against the reach, and the
verdict's words (method.md §4, §7, §10).

The small beam of ``configs/beam.yaml`` (540 free DOFs), its linear model the tangent at the
equilibrium under the pretension (``assemble.linearisation: equilibrium``), so that for small
motions the linear and the nonlinear plant are the same robot about the same point.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from softtrack_cli.artifacts import open_artifact
from softtrack_cli.bound.reach import eps_against_reach
from softtrack_cli.cli import main
from softtrack_cli.errors import InputError
from softtrack_cli.lmi.certificate import Verdict
from softtrack_cli.lmi.coverage import coverage

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
BYO = Path(__file__).resolve().parent / "data" / "byo"
LENGTH = 0.1  # m, the beam's

#: Relative agreement of η on the two plants at a tip motion of 1e-6 of the length. What
#: separates them there: the corotational terms (of the order of the amplitude, 1e-6) and the
#: Newton tolerance (3e-5 of the motion on the last correction; on a nearly linear problem the
#: predictor is exact to far less). With the linear model at rest instead, the tangent of the
#: pretension is missing and η differs at the per cent level: the check can fail.
SMALL_MOTION_RTOL = 1e-4


def beam_data(**bound) -> dict:
    data = yaml.safe_load((CONFIGS / "beam.yaml").read_text())
    data["assemble"]["linearisation"] = "equilibrium"
    data["reduce"].update(order=8, table_orders=[8], table_methods=["irka"])
    data["bound"].update(duration=1.0, n_random=2, n_chirp=2, max_corners=2, **bound)
    return data


@pytest.fixture(scope="module")
def beam(tmp_path_factory):
    """The beam's mesh, linear model and reduced model (artifacts in a folder)."""
    tmp = tmp_path_factory.mktemp("nlbound")
    config = tmp / "beam.yaml"
    config.write_text(yaml.safe_dump(beam_data(), sort_keys=False))
    out = tmp / "out"
    with pytest.raises(SystemExit) as info:
        main(["run", str(config), "--out", str(out), "--until", "reduce", "-q"])
    assert info.value.code == 0
    return config, out


def _models(config: Path, out: Path):
    from softtrack_cli.bound.sampling import TensionBox, workspace_inputs
    from softtrack_cli.config import load_config
    from softtrack_cli.fem.corotational import solve_equilibrium
    from softtrack_cli.codecs.model import sampled_from_artifact
    from softtrack_cli.codecs.reduced import reduced_from_payload
    from softtrack_cli.codecs.mesh import body_from_payload as body_from_artifact
    from softtrack_cli.stages.nonlinear_setup import nonlinear_body

    cfg = load_config(config)[0]
    sampled = sampled_from_artifact(open_artifact(out / "model.h5", "assemble"))
    mech, h = sampled.mech, sampled.h
    reduced = reduced_from_payload(open_artifact(out / "reduced.h5", "reduce"))
    body = nonlinear_body(cfg, body_from_artifact(open_artifact(out / "mesh.h5", "mesh")), mech)
    eq = solve_equilibrium(body, mech.pretension, start=mech.equilibrium)
    b = cfg.bound
    box = TensionBox(mech.tension_min, mech.tension_max, mech.pretension)
    exc = workspace_inputs(box, h, b.duration, corners=b.corners, max_corners=b.max_corners, n_random=b.n_random,
                           hold_time=b.hold_time, n_chirp=b.n_chirp, f_min=b.f_min, f_max=b.f_max, seed=b.seed)
    return mech, h, reduced, body, eq, exc.inputs


# -- ε against the reach ---------------------------------------------------------------------


def test_eps_against_reach_bins_a_hand_made_sequence():
    # one trajectory, 6 steps; the tip's distance at the 7 samples (mm → m)
    d = 1e-3 * np.array([0.0, 1.0, 3.0, 2.0, 4.0, 4.0, 0.5])[:, None]
    eps = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])[:, None]
    # step distances max(d_k, d_k+1): 1, 3, 3, 4, 4, 4 mm; two bins of [0, 4] mm: [0, 2) and [2, 4]
    r = eps_against_reach(eps, d, n_bins=2)
    np.testing.assert_allclose(r.edges, [0.0, 2e-3, 4e-3])
    np.testing.assert_array_equal(r.count, [1, 5])
    np.testing.assert_array_equal(r.eps_max, [1.0, 6.0])
    # 95th percentile of 2, 3, 4, 5, 6 with linear interpolation: 5 + 0.8 · (6 − 5)
    np.testing.assert_allclose(r.eps_p95, [1.0, 5.8])
    assert r.distance_max == pytest.approx(4e-3)
    # four bins: an empty bin has NaN, the largest distance lands in the last bin
    r4 = eps_against_reach(eps, d, n_bins=4)
    np.testing.assert_array_equal(r4.count, [0, 1, 0, 5])
    assert np.isnan(r4.eps_max[0]) and np.isnan(r4.eps_p95[2])
    np.testing.assert_allclose(r4.centres, 1e-3 * np.array([0.5, 1.5, 2.5, 3.5]))


def test_eps_against_reach_pools_trajectories_and_checks_shapes():
    d = 1e-3 * np.array([[0.0, 0.0], [1.0, 3.0], [1.0, 3.0]])
    eps = np.array([[1.0, 10.0], [2.0, 20.0]])
    r = eps_against_reach(eps, d, n_bins=3)  # steps at 1, 1 mm and 3, 3 mm; bins of 1 mm
    np.testing.assert_array_equal(r.count, [0, 2, 2])
    np.testing.assert_array_equal(r.eps_max[1:], [2.0, 20.0])
    still = eps_against_reach(eps, np.zeros((3, 2)), n_bins=3)  # the tip never moved
    np.testing.assert_array_equal(still.count, [4, 0, 0])
    with pytest.raises(InputError):
        eps_against_reach(eps, d[:2], n_bins=3)
    with pytest.raises(InputError):
        eps_against_reach(eps, -d, n_bins=3)
    with pytest.raises(InputError):
        eps_against_reach(eps, d, n_bins=0)


# -- the verdict's words ---------------------------------------------------------------------

ROBOT = Verdict("robot", True, ())
DESIGN = Verdict("design-model", False, ("certified on the design model only",
                                         "the sampled-data loop on the accurate plant is unstable"))
NONE = Verdict("none", False, ("ISS certificate not established",))


def test_the_nonlinear_robot_is_named_only_with_eta_from_it_and_a_verdict_for_the_robot():
    c = coverage(ROBOT, "nonlinear", 0.0612, 0.961, ["finer", "bent"])
    assert c.nonlinear_robot
    assert c.statement.startswith("CERTIFIED for the nonlinear robot within level c = 0.0612")
    assert "0.96100 < 1 on the accurate linear plant" in c.statement and ", finer, bent" in c.statement
    lin = coverage(ROBOT, "accurate", 0.0612, 0.961, ["finer"])
    assert not lin.nonlinear_robot
    assert lin.statement.startswith("CERTIFIED for the robot (accurate full-order plant, finer;")
    assert "η measured on the accurate linear plant" in lin.statement and "nonlinear" not in lin.statement
    for decision in (DESIGN, NONE):  # the existing wording, with the plant η came from
        for plant in ("nonlinear", "accurate", "design"):
            c = coverage(decision, plant, 0.06, 1.2, [])
            assert not c.nonlinear_robot
            assert c.statement.startswith(f"NOT certified for the robot (level: {decision.level};")
    assert "η measured on the nonlinear (corotational) robot" in coverage(DESIGN, "nonlinear", 0.06, 1.2).statement
    with pytest.raises(ValueError):
        coverage(ROBOT, "sofa", 0.06, 0.9)


def test_a_certified_verdict_names_the_material_box_it_holds_over():
    box = "E ±5 %, ζ ±20 % (4 vertices)"
    lin = coverage(ROBOT, "accurate", 2.67, 0.961, ["finer"], material_box=box)
    assert lin.statement.startswith(f"CERTIFIED for the robot and the material box {box} (accurate full-order plant, finer;")
    nl = coverage(ROBOT, "nonlinear", 2.67, 0.961, [], material_box=box)
    assert nl.statement.startswith(f"CERTIFIED for the nonlinear robot and the material box {box} within level c = 2.67")
    # a verdict below the robot's level names no box (the failing vertex is in its reasons)
    assert "material box" not in coverage(DESIGN, "accurate", 2.67, 0.961, [], material_box=box).statement


def test_eta_from_the_nonlinear_plant_counts_as_measured_on_the_robot():
    """The certify stage's composition: η on the nonlinear plant lifts the verdict to the
    robot's level as η on the accurate plant does; on the design model it does not."""
    from types import SimpleNamespace

    from softtrack_cli.stages.certify_stage import _decide

    iss = SimpleNamespace(certified=True, reason="")
    stable = SimpleNamespace(spectral_radius=0.96)
    for plant, level in (("nonlinear", "robot"), ("accurate", "robot"), ("design", "design-model")):
        decision, covers = _decide(iss, stable, stable, plant, 0.05, [])
        assert decision.level == level
        assert covers.nonlinear_robot == (plant == "nonlinear")
    unstable = SimpleNamespace(spectral_radius=1.02)  # the accurate linear plant's loop
    decision, covers = _decide(iss, stable, unstable, "nonlinear", 0.05, [])
    assert not covers.nonlinear_robot and covers.statement.startswith("NOT certified for the robot")


# -- the nonlinear plant's η -------------------------------------------------------------------


def test_at_tiny_amplitudes_the_nonlinear_eta_is_the_linear_one(beam):
    """Tensions scaled so that the tip moves 1e-6 of the length: the corotational plant is the
    accurate linear plant of the tangent at its equilibrium (same substeps, the filtered input
    jump), and η on it is the linear η to 1e-4; η itself is linear in the amplitude."""
    from softtrack_cli.bound.nonlinear import NonlinearPlantSpec, simulate_projected_nonlinear
    from softtrack_cli.bound.reach import tip_distance
    from softtrack_cli.bound.residual import modelling_error_bound, simulate_projected
    from softtrack_cli.model.plant import AccuratePlant

    config, out = beam
    mech, h, reduced, body, eq, U = _models(config, out)
    substeps = 5
    linear = AccuratePlant.from_mechanical(mech, h, substeps=substeps, input_jump="filtered")
    ref = simulate_projected(linear, U, reduced, mech.C_m, mech.C_t)
    reach = tip_distance(ref.measured, mech.measured_names, "tip").max()
    scale = 1e-6 * LENGTH / reach
    lin = simulate_projected(linear, scale * U, reduced, mech.C_m, mech.C_t)
    eta_lin = modelling_error_bound(lin, reduced).eta
    assert eta_lin == pytest.approx(scale * modelling_error_bound(ref, reduced).eta, rel=1e-9)
    spec = NonlinearPlantSpec(body, mech, h, substeps, 0.8, eq)
    nl, stats = simulate_projected_nonlinear(spec, scale * U, reduced, workers=0)
    eta_nl = modelling_error_bound(nl, reduced).eta
    assert tip_distance(nl.measured, mech.measured_names, "tip").max() == pytest.approx(1e-6 * LENGTH, rel=1e-3)
    print(f"η linear {eta_lin:.6e}, nonlinear {eta_nl:.6e}, relative {eta_nl / eta_lin - 1:.2e}")
    assert eta_nl == pytest.approx(eta_lin, rel=SMALL_MOTION_RTOL)
    assert stats["refactorisations"] == 0  # a nearly linear problem: the equilibrium's matrix serves
    # at the bound's own amplitudes (the first 10 periods: the corner steps and the first
    # random holds) the plants part: the nonlinearity is in η
    nl_full, _ = simulate_projected_nonlinear(spec, U[:10], reduced, workers=0)
    lin_full = simulate_projected(linear, U[:10], reduced, mech.C_m, mech.C_t)
    assert abs(modelling_error_bound(nl_full, reduced).eta / modelling_error_bound(lin_full, reduced).eta - 1) > 1e-2


def test_the_workers_do_not_change_the_result(beam):
    """Two worker processes and none give the same bytes: the batches are cut by the number
    of trajectories only."""
    from softtrack_cli.bound.nonlinear import NonlinearPlantSpec, simulate_projected_nonlinear

    config, out = beam
    mech, h, reduced, body, eq, U = _models(config, out)
    U = 0.3 * U[:4]  # 4 periods, moderate motions
    spec = NonlinearPlantSpec(body, mech, h, 5, 0.8, eq)
    a, sa = simulate_projected_nonlinear(spec, U, reduced, workers=0)
    b, sb = simulate_projected_nonlinear(spec, U, reduced, workers=2)
    assert sb["workers"] == 2 and sa["batches"] == sb["batches"] == 3
    for name in ("reduced_states", "state_norm", "measured", "tracked"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert {k: v for k, v in sa.items() if k not in ("workers", "batch_cpu_s")} == \
        {k: v for k, v in sb.items() if k not in ("workers", "batch_cpu_s")}


# -- the stage -------------------------------------------------------------------------------


@pytest.mark.slow
def test_the_stage_on_the_nonlinear_plant_writes_eta_the_reach_table_and_the_figure(beam, tmp_path, capsys):
    import shutil

    config, out = beam
    work = tmp_path / "out"
    shutil.copytree(out, work)
    cfg = tmp_path / "beam.yaml"
    cfg.write_text(yaml.safe_dump(beam_data(plant="nonlinear", workers=0), sort_keys=False))
    with pytest.raises(SystemExit) as info:
        main(["bound", str(cfg), "--out", str(work)])
    stdout = capsys.readouterr().out
    assert info.value.code == 0
    art = open_artifact(work / "bound.h5", "bound").read_all()
    assert str(art["plant"]) == "nonlinear" and int(art["substeps"]) == 5
    reach = art["eps_reach"]
    assert int(np.sum(reach["count"])) == int(art["n_trajectories"]) * int(art["n_steps"])
    assert np.nanmax(reach["eps_max"]) == pytest.approx(float(art["eta"]), rel=1e-12)
    record = yaml.safe_load((work / "bound.yaml").read_text())
    assert record["plant"] == "nonlinear" and record["eta"] == pytest.approx(float(art["eta"]))
    assert len(record["eps_reach"]["count"]) == len(record["eps_reach"]["edges_m"]) - 1
    assert record["nonlinear"]["refactorisations"] == int(art["nonlinear"]["refactorisations"])
    assert (work / "bound_eps_reach.png").stat().st_size > 0
    assert "nonlinear robot (corotational" in stdout and "against the tip's distance from rest" in stdout


def test_the_linear_stage_records_the_reach_table_too(beam, capsys):
    _, out = beam
    config = out.parent / "beam.yaml"
    with pytest.raises(SystemExit) as info:
        main(["bound", str(config), "--out", str(out), "-q"])
    assert info.value.code == 0
    capsys.readouterr()
    art = open_artifact(out / "bound.h5", "bound").read_all()
    assert str(art["plant"]) == "accurate"
    assert np.nanmax(art["eps_reach"]["eps_max"]) == pytest.approx(float(art["eta"]), rel=1e-12)
    assert yaml.safe_load((out / "bound.yaml").read_text())["eps_reach"]["marker"] == "tip"


def test_a_newton_failure_is_located_exits_3_and_writes_nothing(beam, tmp_path, monkeypatch, capsys):
    """The stepper's own failure (tests/test_corotational.py provokes a real one) raised in the
    third period: exit 3 with the key, the trajectory and the time; no bound.h5."""
    import shutil

    from test_nonlinear_simulate import newton_fails_in_the_third_step

    _, out = beam
    work = tmp_path / "out"
    shutil.copytree(out, work)
    for name in ("bound.h5", "bound.yaml"):
        (work / name).unlink(missing_ok=True)
    cfg = tmp_path / "beam.yaml"
    cfg.write_text(yaml.safe_dump(beam_data(plant="nonlinear", workers=0), sort_keys=False))
    newton_fails_in_the_third_step(monkeypatch, column=1)
    with pytest.raises(SystemExit) as info:
        main(["bound", str(cfg), "--out", str(work), "--force"])
    err = capsys.readouterr().err
    assert info.value.code == 3
    assert "[bound -> plant]" in err and "trajectory 1 of the sweep (a corner excitation)" in err
    assert "t = 0.0800 s" in err and "residual 2.500e-01" in err
    assert "Traceback" not in err
    assert not (work / "bound.h5").exists() and not (work / "bound.yaml").exists()


def test_a_model_from_files_is_refused_for_the_nonlinear_bound(tmp_path, capsys):
    data = yaml.safe_load((CONFIGS / "beam.yaml").read_text())
    del data["mesh"]
    data["assemble"].update(source="files", files={
        "format": "sofa", "mass": str(BYO / "M.mtx"), "system_matrix": str(BYO / "S_h0.04.csv"),
        "cables": str(BYO / "H.mtx"), "outputs": str(BYO / "C.mtx"), "output_names": ["tip.x", "tip.y", "tip.z"]})
    data["assemble"].update(measured=["tip.x", "tip.y", "tip.z", "cable1", "cable2"], tracked=["tip.x", "tip.y"])
    data["reduce"].update(order=8, candidate_orders=[8])
    data["bound"].update(plant="nonlinear", body_length=0.1)
    config = tmp_path / "byo.yaml"
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as info:
        main(["run", str(config), "--out", str(out)])
    err = capsys.readouterr().err
    assert info.value.code == 2
    assert "[bound -> plant]" in err and "mesh" in err and "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())


def test_the_nonlinear_keys_need_the_nonlinear_plant(tmp_path, capsys):
    for key, value in (("workers", 2), ("nonlinear_substeps", 10)):
        data = yaml.safe_load((CONFIGS / "beam.yaml").read_text())
        data["bound"][key] = value
        config = tmp_path / "beam.yaml"
        config.write_text(yaml.safe_dump(data, sort_keys=False))
        with pytest.raises(SystemExit) as info:
            main(["mesh", str(config), "--out", str(tmp_path / "out")])
        assert info.value.code == 2
        assert key in capsys.readouterr().err
