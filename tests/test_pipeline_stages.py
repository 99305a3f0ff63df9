"""Stages reduce → simulate end to end on the small beam, through the CLI."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from softtrack_cli.artifacts import open_artifact
from softtrack_cli.cli import main

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.fixture(scope="module")
def reduced(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("reduce")
    config = tmp / "beam.yaml"
    shutil.copy(CONFIGS / "beam.yaml", config)
    out = tmp / "out"
    for stage in ("mesh", "assemble", "reduce", "bound", "synth-observer", "synth-controller", "certify", "simulate",
                  "export"):
        with pytest.raises(SystemExit) as info:
            main([stage, str(config), "--out", str(out), "-q"])
        assert info.value.code == 0, stage
    return open_artifact(out / "reduced.h5", "reduce"), open_artifact(out / "model.h5", "assemble"), out


def test_reduced_artifact_is_a_biorthogonal_stable_projection(reduced):
    art, model, out = reduced
    V, W, A = art.read("V"), art.read("W"), art.read("A")
    r = A.shape[0]
    np.testing.assert_allclose(W.T @ V, np.eye(r), atol=1e-8)
    assert np.max(np.abs(np.linalg.eigvals(A))) < 1
    assert art.read("design") == "zoh" and art.read("method") == "irka"
    assert art.upstream["assemble"] == model.content_hash
    assert (out / "reduce_h2.png").stat().st_size > 1000


def test_auto_order_meets_its_criterion(reduced):
    art, _, _ = reduced
    assert art.read("h2_error_relative") <= 0.01
    # the beam's lightly damped modes below 1.5 x Nyquist are one bending pair: 4 states
    assert art.read("order") >= 2 * len(art.read("lightly_damped_modes_hz"))


def test_zoh_model_matches_its_continuous_model(reduced):
    from scipy.linalg import expm

    art, _, _ = reduced
    A, B, Ac, Bc, h = art.read("A"), art.read("B"), art.read("A_cont"), art.read("B_cont"), art.read("h")
    r, m = B.shape
    aug = np.zeros((r + m, r + m))
    aug[:r, :r], aug[:r, r:] = Ac * h, Bc * h
    E = expm(aug)
    np.testing.assert_allclose(A, E[:r, :r], atol=1e-10)
    np.testing.assert_allclose(B, E[:r, r:], atol=1e-10 * max(1.0, np.abs(B).max()))


def test_table_irka_and_bt_beat_modal(reduced):
    art, _, _ = reduced
    table = art.read("table")
    orders = list(table["orders"])
    j = orders.index(8)
    assert table["irka"][j] < table["modal"][j] and table["bt"][j] < table["modal"][j]


def test_bound_artifact(reduced):
    art, _, out = reduced
    bound = open_artifact(out / "bound.h5", "bound")
    assert bound.upstream["reduce"] == art.content_hash
    eta, c, xr = bound.read("eta"), bound.read("workspace_level"), bound.read("max_reduced_state_norm")
    assert eta > 0 and np.isclose(c, xr**2)  # level margin 1: c is exactly the sampled maximum
    assert np.all(bound.read("eps_norm_series") <= eta * (1 + 1e-12))
    B_perp = bound.read("B_perp")
    np.testing.assert_allclose(B_perp.T @ art.read("B"), 0, atol=1e-10)
    np.testing.assert_allclose(B_perp.T @ B_perp, np.eye(B_perp.shape[1]), atol=1e-10)
    assert 0 < bound.read("output_error/tracked_rel") < 1
    assert 0 < bound.read("workspace/static_radius_fraction") < 1
    assert (out / "bound_eps.png").exists() and (out / "bound_workspace.png").exists()


def test_observer_artifact_is_verified(reduced):
    _, _, out = reduced
    obs = open_artifact(out / "observer.h5", "synth-observer")
    A_o, C_o, K_o, alpha = obs.read("A_o"), obs.read("C_o"), obs.read("K_o"), obs.read("alpha_o")
    rho = np.max(np.abs(np.linalg.eigvals(A_o - K_o @ C_o)))
    assert rho < np.sqrt(1 - alpha)
    assert obs.read("checks/lmi_physical/passed") and obs.read("checks/lmi_physical/rump/passed")


def test_r_not_above_m_is_refused_from_the_config_before_reduce(reduced, tmp_path, capsys):
    """The split (4) needs r > m: the config alone decides it, so reduce refuses it (exit 2)
    before computing anything (softtrack_cli/preflight.py), not bound after it."""
    import yaml

    _, _, out = reduced
    data = yaml.safe_load((CONFIGS / "beam.yaml").read_text())
    data["reduce"].update(order=4, table_orders=[4], table_methods=["bt"], method="bt")
    config = tmp_path / "beam.yaml"
    config.write_text(yaml.safe_dump(data))
    work = tmp_path / "out"
    shutil.copytree(out, work)
    before = (work / "reduced.h5").read_bytes()
    with pytest.raises(SystemExit) as info:
        main(["reduce", str(config), "--out", str(work), "-q"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "[reduce -> order]" in err and "r > m" in err, err
    assert "Traceback" not in err
    assert (work / "reduced.h5").read_bytes() == before


def test_controller_artifact_and_gains_file(reduced):
    import json

    import yaml

    _, _, out = reduced
    ctl = open_artifact(out / "controller.h5", "synth-controller")
    assert ctl.read("spectral_radius_physical") < np.sqrt(1 - ctl.read("alpha_c"))
    assert ctl.read("checks/lmi/passed") and ctl.read("checks/lmi/rump/passed")
    text = (out / "gains.yaml").read_text()
    for loaded in (yaml.safe_load(text), json.loads(text)):
        np.testing.assert_array_equal(np.asarray(loaded["controller"]["L_i"]), ctl.read("L_i"))
        assert loaded["provenance"]["reduce"] == open_artifact(out / "reduced.h5", "reduce").content_hash


def test_certificate_of_the_beam(reduced):
    import yaml

    _, _, out = reduced
    cert = yaml.safe_load((out / "certificate.yaml").read_text())
    iss = cert["iss"]
    assert iss["proved"] and iss["radius_sq_tight"] <= iss["radius_sq_paper"]
    for plant in ("design_model", "accurate_plant"):
        assert cert["full_order"][plant]["spectral_radius"] < 1
    assert cert["certified_for_robot"] == (iss["radius_sq"] < iss["workspace_level_c"])
    assert set(cert["provenance"]) == {"assemble", "reduce", "bound", "synth-observer", "synth-controller"}


def test_simulation_of_the_beam(reduced):
    import yaml

    _, model, out = reduced
    metrics = yaml.safe_load((out / "metrics.yaml").read_text())
    p2p = metrics["point-to-point"]["closed_loop"]["axes"]
    assert abs(p2p["tip.y"]["steady_state_error"]) < 1e-5 and abs(p2p["tip.z"]["steady_state_error"]) < 1e-5  # m
    assert metrics["push"]["closed_loop"]["push"]["recovered"]
    sim = open_artifact(out / "simulation.h5", "simulate")
    lo, hi = model.read("tension_min"), model.read("tension_max")
    for name in metrics:
        tension = sim.read(f"scenarios/{name}/closed_loop/tension")
        assert np.all(tension >= lo - 1e-12) and np.all(tension <= hi + 1e-12)
    assert (out / "simulate_push.png").exists()


def test_simulate_continues_bounds_impulse_response_and_goes_stale_with_it(reduced, tmp_path, capsys):
    """simulate reads the cables' impulse response from bound.h5 (an upstream artifact, by
    hash); a change to bound's config makes simulate refuse until bound is rerun."""
    import yaml

    _, _, out = reduced
    sim = open_artifact(out / "simulation.h5", "simulate")
    bound = open_artifact(out / "bound.h5", "bound")
    assert sim.upstream["bound"] == bound.content_hash
    periods = bound.read("cable_impulse/markov").shape[0]
    assert sim.read("impulse/periods_from_bound") == periods == bound.read("n_steps")
    assert sim.read("impulse/periods") >= 1
    data = yaml.safe_load((CONFIGS / "beam.yaml").read_text())
    data["bound"]["seed"] = 12345
    config = tmp_path / "beam.yaml"
    config.write_text(yaml.safe_dump(data))
    work = tmp_path / "out"
    shutil.copytree(out, work)
    with pytest.raises(SystemExit) as info:
        main(["simulate", str(config), "--out", str(work), "-q"])
    assert info.value.code == 2
    assert "stale artifact of stage 'bound'" in capsys.readouterr().err


def test_not_certified_exits_1_and_writes_the_certificate(reduced, tmp_path, capsys):
    import yaml

    _, _, out = reduced
    data = yaml.safe_load((CONFIGS / "beam.yaml").read_text())
    data["certify"] = {"s_bar": 10.0}  # a 10 m reference: the manifold cannot fit the workspace
    config = tmp_path / "beam.yaml"
    config.write_text(yaml.safe_dump(data))
    work = tmp_path / "out"
    shutil.copytree(out, work)
    (work / "certificate.h5").unlink()
    with pytest.raises(SystemExit) as info:
        main(["certify", str(config), "--out", str(work), "-q"])
    assert info.value.code == 1
    assert "not certified" in capsys.readouterr().err
    cert = yaml.safe_load((work / "certificate.yaml").read_text())
    assert cert["certified_for_robot"] is False and cert["reasons"]
    with pytest.raises(SystemExit) as info:  # up to date, and still a failure
        main(["certify", str(config), "--out", str(work), "-q"])
    assert info.value.code == 1


def test_run_skips_up_to_date_stages_and_summarises(reduced, capsys):
    _, _, out = reduced
    config = out.parent / "beam.yaml"
    before = {p.name: p.stat().st_size for p in out.glob("*.h5")}
    with pytest.raises(SystemExit) as info:
        main(["run", str(config), "--out", str(out)])
    assert info.value.code == 0
    stdout = capsys.readouterr().out
    assert stdout.count("is up to date") == 9 and "summary" in stdout and "certified for the robot" in stdout
    assert {p.name: p.stat().st_size for p in out.glob("*.h5")} == before


def test_run_refuses_an_unknown_stage(reduced, capsys):
    _, _, out = reduced
    with pytest.raises(SystemExit) as info:
        main(["run", str(out.parent / "beam.yaml"), "--out", str(out), "--from", "reduction"])
    assert info.value.code == 2
    assert "not a stage" in capsys.readouterr().err


def test_rerun_gives_the_same_artifacts(reduced):
    """Determinism: forced reruns of the design stages reproduce their content hashes (the
    wall times are recorded outside the hash)."""
    _, _, out = reduced
    config = out.parent / "beam.yaml"
    for stage, name in (("reduce", "reduced.h5"), ("synth-observer", "observer.h5"), ("synth-controller", "controller.h5")):
        before = open_artifact(out / name, stage).content_hash
        with pytest.raises(SystemExit) as info:
            main([stage, str(config), "--out", str(out), "--force", "-q"])
        assert info.value.code == 0
        assert open_artifact(out / name, stage).content_hash == before, stage


@pytest.mark.slow  # a second whole pipeline, in parallel, about 14 s
def test_parallel_run_gives_the_sequential_artifacts_and_messages_in_order(reduced, tmp_path, capsys):
    """``run --jobs 2`` (stages in processes of their own, as soon as their inputs are done)
    writes the artifacts one job writes, by content hash, and prints each stage's messages
    whole and in pipeline order."""
    from softtrack_cli.artifacts import ARTIFACT_FILES
    from softtrack_cli.pipeline import ORDER

    _, _, out = reduced  # made stage by stage, one process
    config = out.parent / "beam.yaml"
    work = tmp_path / "parallel"
    with pytest.raises(SystemExit) as info:
        main(["run", str(config), "--out", str(work), "--jobs", "2"])
    assert info.value.code == 0
    stdout = capsys.readouterr().out
    ran = [stage for stage in ORDER if stage != "tune"]    # the beam gives its design keys: no search
    assert not (work / ARTIFACT_FILES["tune"]).exists()
    for stage in ran:
        name = ARTIFACT_FILES[stage]
        assert open_artifact(work / name, stage).content_hash == open_artifact(out / name, stage).content_hash, stage
    wrote = [stdout.index(f"{stage}: wrote ") for stage in ran]
    assert wrote == sorted(wrote)
    assert stdout.index("synth-observer: wrote") > stdout.index("bound: wrote")  # its messages follow bound's


def test_a_failing_stage_in_a_parallel_run_stops_it_cleanly(reduced, tmp_path, capsys):
    """bound fails in its own process while the syntheses may run beside it: the run exits
    with bound's code and located message, no traceback, starts nothing that reads bound, and
    leaves no half-written file."""
    import yaml

    _, _, out = reduced
    data = yaml.safe_load((CONFIGS / "beam.yaml").read_text())
    data["bound"]["f_max"] = 20.0  # above the 12.5 Hz Nyquist frequency of h = 0.04 s
    config = tmp_path / "beam.yaml"
    config.write_text(yaml.safe_dump(data))
    work = tmp_path / "out"
    work.mkdir()
    for name in ("mesh.h5", "model.h5", "reduced.h5"):
        shutil.copy(out / name, work / name)
    with pytest.raises(SystemExit) as info:
        main(["run", str(config), "--out", str(work), "--jobs", "2", "-q"])
    err = capsys.readouterr().err
    assert info.value.code == 2, err
    assert "Traceback" not in err and "[bound -> f_max]" in err and "Nyquist" in err
    assert not (work / "bound.h5").exists()
    assert not (work / "simulation.h5").exists() and not (work / "certificate.h5").exists()
    assert [p.name for p in work.iterdir() if p.suffix == ".tmp" or p.name.startswith(".")] == []


def _work_copy(out: Path, tmp_path: Path, *names: str) -> Path:
    work = tmp_path / "out"
    work.mkdir()
    for name in names:
        shutil.copy(out / name, work / name)
    return work


def test_a_numerics_parameter_error_names_its_config_key(reduced, tmp_path, capsys):
    """bound/sampling.py refuses a duration shorter than one period by its own parameter name
    (``duration``); stage bound says which key: exit 2, no traceback, no bound.h5."""
    from test_cli import assert_clean_failure, beam_config, run_cli

    work = _work_copy(reduced[2], tmp_path, "mesh.h5", "model.h5", "reduced.h5")
    config = beam_config(tmp_path, **{"bound.duration": 0.01})
    code, _, err = run_cli(capsys, "bound", str(config), "--out", str(work))
    assert_clean_failure(code, err, work, r"\[bound -> duration\] 0.01 s is shorter than one control period h = 0.04 s")
    assert "duration: " not in err  # the parameter's own name is not repeated after the key
    assert not (work / "bound.h5").exists()


def test_an_lmi_solver_error_names_the_stage_solver_key(reduced, tmp_path, capsys, monkeypatch):
    """lmi/sdp.py refuses a solver that is not installed as its ``solver`` parameter; stage
    synth-observer names ``observer -> solver``."""
    import cvxpy

    from test_cli import assert_clean_failure, beam_config, run_cli

    work = _work_copy(reduced[2], tmp_path, "mesh.h5", "model.h5", "reduced.h5")
    config = beam_config(tmp_path, **{"observer.solver": "cvxopt"})
    monkeypatch.setattr(cvxpy, "installed_solvers", lambda: ["CLARABEL", "SCS"])
    code, _, err = run_cli(capsys, "synth-observer", str(config), "--out", str(work))
    assert_clean_failure(code, err, work, r"\[observer -> solver\] LMI solver 'cvxopt' is not installed")
    assert not (work / "observer.h5").exists()
