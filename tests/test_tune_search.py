"""The design search end to end on the beam (slow): certified, non-dominated, reproduced by
the ordinary stages bit for bit, the same on one and two Dask workers, unchanged when a worker
is killed, and explained with exit 3 when nothing certifies."""

from __future__ import annotations

import os
import shutil
import signal
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow

#: A small grid (2 × 2, one refinement round) so that a search takes tens of seconds.
SMALL_GRID = {"observer_decay_rates": [0.15, 0.45], "controller_decay_rates": [0.05, 0.3], "rounds": 1}


def beam_config(folder: Path, **sections) -> Path:
    raw = yaml.safe_load((REPO / "configs" / "beam.yaml").read_text())
    raw.pop("observer", None)
    raw.pop("controller", None)
    raw["tune"] = dict(SMALL_GRID)
    for key, value in sections.items():
        raw[key] = {**raw.get(key, {}), **value}
    path = folder / "beam.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def beam(tmp_path_factory):
    """The free-design beam built as far as bound (the search's inputs)."""
    from softtrack_cli.pipeline import run_pipeline
    from softtrack_cli.ui import Reporter

    folder = tmp_path_factory.mktemp("tune_beam")
    config = beam_config(folder)
    out = folder / "build"
    run_pipeline(config, out_dir=out, force=False, reporter=Reporter(quiet=True), last="bound", jobs=1)
    return config, out


def _run(stage: str, config: Path, out: Path):
    from softtrack_cli.stages import run_stage
    from softtrack_cli.ui import Reporter

    return run_stage(stage, config, out_dir=out, force=False, reporter=Reporter(quiet=True))


@pytest.fixture(scope="module")
def searched(beam):
    """tune, synth-observer, synth-controller and certify of the free-design beam (in this process)."""
    config, out = beam
    old = os.environ.get("SOFTTRACK_TUNE_WORKERS")
    os.environ["SOFTTRACK_TUNE_WORKERS"] = "0"
    try:
        for stage in ("tune", "synth-observer", "synth-controller", "certify"):
            _run(stage, config, out)
    finally:
        if old is None:
            os.environ.pop("SOFTTRACK_TUNE_WORKERS", None)
        else:
            os.environ["SOFTTRACK_TUNE_WORKERS"] = old
    return config, out


def read(path: Path, key: str):
    with h5py.File(path, "r") as f:
        return f["data"][key][()]


def test_the_chosen_design_is_certified_and_re_proved_from_its_matrices(searched):
    from softtrack_cli.artifacts import artifact_path, open_artifact
    from softtrack_cli.config import load_config
    from softtrack_cli.codecs.design import loop_from_artifacts
    from softtrack_cli.codecs.model import sampled_from_artifact
    from softtrack_cli.lmi.certificate import certify_iss
    from softtrack_cli.lmi.fullorder import modal_spectral_radius
    from softtrack_cli.model.modal_plant import ModalPlant

    config, out = searched
    assert bool(read(out / "tune.h5", "found"))
    with h5py.File(out / "certificate.h5", "r") as f:
        assert bool(f["data/certified_for_robot"][()])
    # again, independently of certify's run: (35) from the stored matrices, and the radii
    art = {s: open_artifact(artifact_path(out, s), s)
           for s in ("assemble", "reduce", "bound", "synth-observer", "synth-controller")}
    design = loop_from_artifacts(art["reduce"], art["synth-observer"], art["synth-controller"])
    cert = yaml.safe_load((out / "certificate.yaml").read_text())
    cfg, _ = load_config(config)
    iss = certify_iss(design, float(art["bound"].read("eta")), cert["iss"]["s_bar"],
                      workspace_level=float(art["bound"].read("workspace_level")),
                      reference_state_bound=cert["iss"]["reference"]["x_star_bound"], with_l1=False)
    assert iss.proved and iss.certified
    sampled = sampled_from_artifact(art["assemble"])
    mech, h = sampled.mech, sampled.h
    assert modal_spectral_radius(design, ModalPlant.from_mechanical(mech, h)).spectral_radius < 1
    record = yaml.safe_load((out / "tune.yaml").read_text())
    assert record["chosen_figures"]["certified"]
    assert record["chosen_figures"]["radii"]["refined"] < 1          # the default refined model
    assert record["chosen_figures"]["manifold"] == pytest.approx(iss.radius_sq / iss.workspace_level, rel=1e-6)


def test_the_front_is_non_dominated_and_holds_the_choice(searched):
    from softtrack_cli.tune.pareto import dominates

    _, out = searched
    obj = read(out / "tune.h5", "candidates/objectives")
    front = set(read(out / "tune.h5", "front").tolist())
    chosen = int(read(out / "tune.h5", "chosen_index"))
    designed = [i for i in range(len(obj)) if np.isfinite(obj[i]).any()]
    assert front and front <= set(designed)
    for i in front:
        assert not any(dominates(obj[j], obj[i]) for j in designed if j != i)
    for i in set(designed) - front:
        assert any(dominates(obj[j], obj[i]) for j in front)
    certified = read(out / "tune.h5", "candidates/certified")
    assert certified[chosen]
    # the fastest (tune/pareto.py): among the certified candidates that recover the push and
    # settle on every model, those within the radius margin first, then those within the
    # tracking limit, then the smallest push recovery, settling and push on the other models
    from softtrack_cli.tune.space import RADIUS_LIMIT, TRACKING_LIMIT

    def order(i):
        push, push_models, settling, tracking, *_, radius = obj[i]
        holds = np.isfinite(push_models) and np.isfinite(settling)
        return (not holds, not radius <= RADIUS_LIMIT, not tracking <= TRACKING_LIMIT, push, settling, push_models)

    assert order(chosen) == min(order(i) for i in range(len(obj)) if certified[i])


def test_the_ordinary_stages_reproduce_the_chosen_gains_bit_for_bit(searched, tmp_path):
    config, out = searched
    chosen = read(out / "tune.h5", "chosen_gains/K_o"), read(out / "tune.h5", "chosen_gains/L"), \
        read(out / "tune.h5", "chosen_gains/L_i")
    # through tune.h5, as run does when the design is free
    assert np.array_equal(read(out / "observer.h5", "K_o"), chosen[0])
    assert np.array_equal(read(out / "controller.h5", "L"), chosen[1])
    assert np.array_equal(read(out / "controller.h5", "L_i"), chosen[2])
    # through the keys written to tune.yaml, pasted into a config
    keys = yaml.safe_load((out / "tune.yaml").read_text())["chosen"]
    raw = yaml.safe_load(config.read_text())
    raw["observer"], raw["controller"] = keys["observer"], keys["controller"]
    pasted = tmp_path / "beam.yaml"
    pasted.write_text(yaml.safe_dump(raw))
    out2 = tmp_path / "build"
    out2.mkdir()
    for name in ("mesh.h5", "model.h5", "reduced.h5"):
        shutil.copy(out / name, out2 / name)
    _run("synth-observer", pasted, out2)
    _run("synth-controller", pasted, out2)
    assert np.array_equal(read(out2 / "observer.h5", "K_o"), chosen[0])
    assert np.array_equal(read(out2 / "controller.h5", "L"), chosen[1])
    assert np.array_equal(read(out2 / "controller.h5", "L_i"), chosen[2])


def test_tune_is_upstream_of_the_syntheses_and_its_change_makes_them_stale(searched):
    from softtrack_cli.artifacts import artifact_path, open_artifact

    config, out = searched
    tune_hash = open_artifact(artifact_path(out, "tune"), "tune").content_hash
    assert open_artifact(artifact_path(out, "synth-observer"), "synth-observer").upstream["tune"] == tune_hash
    assert open_artifact(artifact_path(out, "synth-controller"), "synth-controller").upstream["tune"] == tune_hash


def _result_signature(result):
    from softtrack_cli.tune.pareto import objectives

    return ([(ev.key, objectives(ev, result.models), tuple(sorted(ev.radii.items()))) for ev in result.evaluations],
            result.front, None if result.chosen is None else result.chosen.key)


@pytest.fixture(scope="module")
def one_worker(beam):
    from softtrack_cli.stages.tune_stage import problem_for
    from softtrack_cli.tune.cluster import open_runner
    from softtrack_cli.tune.search import search

    config, out = beam
    problem, space, _ = problem_for(config, out)
    with open_runner(1) as runner:
        result = search(problem, space, runner)
    return problem, space, result


def test_one_and_two_workers_give_the_same_search(one_worker):
    from softtrack_cli.tune.cluster import open_runner
    from softtrack_cli.tune.search import search

    problem, space, first = one_worker
    with open_runner(2) as runner:
        second = search(problem, space, runner)
    assert first.chosen is not None
    assert _result_signature(first) == _result_signature(second)


def test_a_worker_killed_mid_search_changes_nothing(one_worker):
    from softtrack_cli.tune.cluster import open_runner
    from softtrack_cli.tune.search import search

    problem, space, first = one_worker
    killed = []
    with open_runner(2) as runner:
        def kill_one(done: int, total: int) -> None:
            if not killed and done >= 2:
                pids = runner.client.run(os.getpid)
                victim = sorted(pids.values())[0]
                os.kill(victim, signal.SIGKILL)
                killed.append(victim)

        second = search(problem, space, runner, on_result=kill_one)
        assert killed
    assert _result_signature(first) == _result_signature(second)


def test_no_worker_outlives_the_search(beam):
    from softtrack_cli.tune.cluster import open_runner

    with pytest.raises(KeyboardInterrupt):
        with open_runner(2) as runner:
            pids = list(runner.client.run(os.getpid).values())
            raise KeyboardInterrupt
    for pid in pids:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            continue
        # a zombie not yet reaped is gone too
        with open(f"/proc/{pid}/status") as f:
            assert "zombie" in f.read().lower(), f"worker {pid} outlived the search"


def test_nothing_certified_is_explained_with_exit_3(beam, tmp_path, capsys):
    from softtrack_cli.cli import main

    _, out = beam
    config = beam_config(tmp_path, bound={"level_margin": 1e-6},
                         tune={"observer_decay_rates": [0.3], "controller_decay_rates": [0.1], "rounds": 0,
                               "refined_model": None})
    out2 = tmp_path / "build"
    out2.mkdir()
    for name in ("mesh.h5", "model.h5", "reduced.h5"):
        shutil.copy(out / name, out2 / name)
    shutil.copytree(out / "models", out2 / "models")
    with pytest.raises(SystemExit) as bound_exit:
        main(["bound", str(config), "--out", str(out2), "-q"])
    assert bound_exit.value.code == 0
    with pytest.raises(SystemExit) as exc:
        main(["tune", str(config), "--out", str(out2), "--workers", "0", "-q"])
    assert exc.value.code == 3
    err = capsys.readouterr().err
    assert "no candidate is certified" in err and "manifold" in err and "tension range" in err
    record = yaml.safe_load((out2 / "tune.yaml").read_text())
    assert record["found"] is False and record["reasons"][0]["condition"] == "manifold"
    # an up-to-date artifact that found nothing exits 3 again, without searching
    with pytest.raises(SystemExit) as again:
        main(["tune", str(config), "--out", str(out2), "--workers", "0", "-q"])
    assert again.value.code == 3
