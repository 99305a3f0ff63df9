"""The command line end to end on the small beam, and every way of feeding it bad input.

Each bad input must give exit code 2 (bad input) with a located message on stderr, no
traceback, and no artifact (nor temporary file) left behind.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from softtrack_cli.artifacts import open_artifact
from softtrack_cli.cli import main

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    """Run ``softtrack`` in-process; return (exit code, stdout, stderr)."""
    with pytest.raises(SystemExit) as info:
        main(list(argv))
    out, err = capsys.readouterr()
    return int(info.value.code or 0), out, err


def beam_config(tmp_path: Path, **changes) -> Path:
    """A copy of configs/beam.yaml with dotted-key changes (``"mesh.cables": [...]``)."""
    data = yaml.safe_load((CONFIGS / "beam.yaml").read_text())
    for dotted, value in changes.items():
        *parents, last = dotted.split(".")
        node = data
        for key in parents:
            node = node.setdefault(key, {})
        if value is None:
            node.pop(last, None)
        else:
            node[last] = value
    path = tmp_path / "beam.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def assert_clean_failure(code: int, err: str, out_dir: Path, pattern: str, exit_code: int = 2) -> None:
    import re

    assert code == exit_code, err
    assert "Traceback" not in err
    assert re.search(pattern, err), err
    if out_dir.exists():
        leftovers = [p.name for p in out_dir.iterdir() if p.suffix in (".tmp",) or p.name.startswith(".")]
        assert leftovers == []


@pytest.fixture(scope="module")
def beam_run(tmp_path_factory):
    """mesh + assemble of the beam, once for the module."""
    tmp = tmp_path_factory.mktemp("beam")
    config = tmp / "beam.yaml"
    shutil.copy(CONFIGS / "beam.yaml", config)
    out = tmp / "out"
    for stage in ("mesh", "assemble"):
        with pytest.raises(SystemExit) as info:
            main([stage, str(config), "--out", str(out), "--quiet"])
        assert info.value.code == 0
    return config, out


def test_pipeline_writes_documented_artifacts(beam_run):
    config, out = beam_run
    mesh = open_artifact(out / "mesh.h5", "mesh")
    model = open_artifact(out / "model.h5", "assemble")
    assert model.upstream["mesh"] == mesh.content_hash
    keys = set(model.keys())
    assert {"M", "K", "D", "H", "C_m", "C_t", "modal", "free_dofs", "h", "scheme"} <= keys
    assert "descriptor" not in keys  # E, F, G follow from M, K, D, H, h and scheme (docs/artifacts.md)
    K = model.read("K")
    n = K.shape[0]
    assert model.read("M").shape == K.shape == (n, n) and model.read("free_dofs").shape == (n,)
    assert model.read("H").shape[0] == 4
    assert model.read("measured_names") == ["tip.x", "tip.y", "tip.z", "cable1", "cable2", "cable3", "cable4"]
    assert model.read("tracked_names")[-1] == "saddle"
    assert (out / "mesh.vtu").exists()
    with h5py.File(out / "model.h5") as f:
        assert f.attrs["stage"] == "assemble" and "config_sections" in f.attrs


def test_up_to_date_stage_is_skipped(beam_run, capsys):
    config, out = beam_run
    before = open_artifact(out / "model.h5", "assemble").content_hash
    code, stdout, _ = run_cli(capsys, "assemble", str(config), "--out", str(out))
    assert code == 0 and "up to date" in stdout
    assert open_artifact(out / "model.h5", "assemble").content_hash == before


def test_stale_upstream_is_refused(beam_run, tmp_path, capsys):
    config, out = beam_run
    work = tmp_path / "out"
    shutil.copytree(out, work)
    changed = beam_config(tmp_path, **{"mesh.box.length": 0.12})
    (work / "model.h5").unlink()
    code, _, err = run_cli(capsys, "assemble", str(changed), "--out", str(work))
    assert_clean_failure(code, err, work, r"stale artifact of stage 'mesh'.*run `softtrack mesh` again")
    assert not (work / "model.h5").exists()


def test_rerun_is_deterministic(beam_run, tmp_path, capsys):
    config, out = beam_run
    code, _, _ = run_cli(capsys, "mesh", str(config), "--out", str(tmp_path), "-q")
    assert code == 0
    code, _, _ = run_cli(capsys, "assemble", str(config), "--out", str(tmp_path), "-q")
    assert code == 0
    for name, stage in (("mesh.h5", "mesh"), ("model.h5", "assemble")):
        assert open_artifact(tmp_path / name, stage).content_hash == open_artifact(out / name, stage).content_hash


def test_console_script_entry_point(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "softtrack_cli.cli", "mesh", str(tmp_path / "missing.yaml")],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2
    assert "config file not found" in result.stderr and "Traceback" not in result.stderr


# ----------------------------------------------------------------------------------------
# bad configs and meshes: each a located message, exit 2, nothing written
# ----------------------------------------------------------------------------------------

BAD_CONFIGS = {
    "unknown key": ({"material.youngs_modulus": 1.0}, r"\[material -> youngs_modulus\] unknown key"),
    "E <= 0": ({"material.young_modulus": -1.0}, r"\[material -> young_modulus\]"),
    "nu out of range": ({"material.poisson_ratio": 0.7}, r"\[material -> poisson_ratio\]"),
    "h <= 0": ({"assemble.h": 0.0}, r"\[assemble -> h\]"),
    "cable point outside": (
        {"mesh.cables": [{"name": "c1", "points": [[0.0, 0.005, 0.005], [0.05, 0.005, 0.005], [0.05, 0.5, 0.005]]}]},
        r"\[mesh -> cables\[0\] -> points\[2\]\].*outside the body",
    ),
    "marker outside": (
        {"mesh.markers": [{"name": "tip", "point": [0.2, 0.005, 0.005]}]},
        r"\[mesh -> markers\[0\] -> point\].*outside the body",
    ),
    "empty fixed selection": (
        {"mesh.fixed": [{"box": [[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]]}]},
        r"\[mesh -> fixed\[0\]\]",
    ),
    "empty fixed set": ({"mesh.fixed": []}, r"'fixed' is empty"),
    "import without file": ({"mesh.source": "import", "mesh.import": {"path": "nowhere.vtu"}}, r"needs fixed, cables, markers"),
}


@pytest.mark.parametrize("case", list(BAD_CONFIGS), ids=list(BAD_CONFIGS))
def test_bad_config_for_mesh(case, tmp_path, capsys):
    changes, pattern = BAD_CONFIGS[case]
    config = beam_config(tmp_path, **changes)
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(out))
    assert_clean_failure(code, err, out, pattern)
    assert not (out / "mesh.h5").exists()


BAD_ASSEMBLE = {
    "unknown tracked output": (
        {"assemble.tracked": ["tip.x", "tip.w"]},
        r"\[assemble -> tracked(\[1\])?\].*unknown output row 'tip.w'",
    ),
    "pretension above max": (
        {"assemble.actuation": {"pretension": 2.0, "tension_min": 0.0, "tension_max": 1.0}},
        r"\[assemble -> actuation\]",
    ),
    "tension list of wrong length": (
        {"assemble.actuation": {"pretension": [0.1, 0.1], "tension_min": 0.0, "tension_max": 1.0}},
        r"\[assemble -> actuation\].*2 entries",
    ),
}


@pytest.mark.parametrize("case", list(BAD_ASSEMBLE), ids=list(BAD_ASSEMBLE))
def test_bad_config_for_assemble(case, beam_run, tmp_path, capsys):
    _, out = beam_run
    changes, pattern = BAD_ASSEMBLE[case]
    config = beam_config(tmp_path, **changes)
    work = tmp_path / "out"
    work.mkdir()
    shutil.copy(out / "mesh.h5", work / "mesh.h5")
    code, _, err = run_cli(capsys, "assemble", str(config), "--out", str(work))
    assert_clean_failure(code, err, work, pattern)
    assert not (work / "model.h5").exists()


def test_missing_upstream_artifact(tmp_path, capsys):
    config = beam_config(tmp_path)
    code, _, err = run_cli(capsys, "assemble", str(config), "--out", str(tmp_path / "empty"))
    assert_clean_failure(code, err, tmp_path / "empty", r"missing artifact of stage 'mesh'; run `softtrack mesh` first")


def test_truncated_upstream_artifact(beam_run, tmp_path, capsys):
    config, out = beam_run
    work = tmp_path / "out"
    work.mkdir()
    data = (out / "mesh.h5").read_bytes()
    (work / "mesh.h5").write_bytes(data[: len(data) // 3])
    code, _, err = run_cli(capsys, "assemble", str(config), "--out", str(work))
    assert_clean_failure(code, err, work, r"mesh.h5: unreadable or truncated HDF5 file")
    assert not (work / "model.h5").exists()


def test_artifact_of_the_wrong_stage(beam_run, tmp_path, capsys):
    config, out = beam_run
    work = tmp_path / "out"
    work.mkdir()
    shutil.copy(out / "model.h5", work / "mesh.h5")
    code, _, err = run_cli(capsys, "assemble", str(config), "--out", str(work))
    assert_clean_failure(code, err, work, r"artifact of stage 'assemble', expected one of stage 'mesh'")


def _write_vtu(path: Path, nodes: np.ndarray, cells: dict) -> None:
    import meshio

    meshio.write(str(path), meshio.Mesh(nodes, [(k, v) for k, v in cells.items()]))


def _import_config(tmp_path: Path, mesh_file: str, **extra) -> Path:
    return beam_config(
        tmp_path,
        **{
            "mesh.source": "import",
            "mesh.import": {"path": mesh_file},
            "mesh.fixed": [{"plane": [[0, 0, 0], [1, 0, 0]], "tolerance": 1e-9}],
            "mesh.cables": [{"name": "cable1", "points": [[0.0, 0.005, 0.005], [0.05, 0.005, 0.005]]}],
            "mesh.markers": [{"name": "tip", "point": [0.09, 0.005, 0.005]}],
            **extra,
        },
    )


def _beam_arrays():
    from softtrack_cli.mesh.box import box_mesh

    return box_mesh(0.1, 0.01, 0.01, 10, 2, 2)


def test_import_round_trip(tmp_path, capsys):
    nodes, tets = _beam_arrays()
    _write_vtu(tmp_path / "beam.vtu", nodes, {"tetra": tets})
    config = _import_config(tmp_path, "beam.vtu", **{"mesh.reorient": True})
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(tmp_path / "out"), "-q")
    assert code == 0, err
    art = open_artifact(tmp_path / "out" / "mesh.h5", "mesh")
    np.testing.assert_allclose(art.read("nodes"), nodes)


BAD_MESHES = {
    "missing mesh file": (None, r"nowhere.vtu"),
    "no tetrahedra": ("triangles", r"no tetra"),
    "inverted element, reorient off": ("inverted", r"(negative|inverted|orient)"),
    "degenerate element": ("degenerate", r"degenerate"),
    "two bodies": ("two_bodies", r"two_bodies.vtu.*2 separate bodies"),
}


@pytest.mark.parametrize("case", list(BAD_MESHES), ids=list(BAD_MESHES))
def test_bad_imported_mesh(case, tmp_path, capsys):
    kind, pattern = BAD_MESHES[case]
    nodes, tets = _beam_arrays()
    name = "nowhere.vtu"
    if kind is not None:
        name = f"{kind}.vtu"
        if kind == "triangles":
            _write_vtu(tmp_path / name, nodes, {"triangle": tets[:, :3]})
        elif kind == "inverted":
            bad = tets.copy()
            bad[0, [2, 3]] = bad[0, [3, 2]]
            _write_vtu(tmp_path / name, nodes, {"tetra": bad})
        elif kind == "degenerate":
            extra = np.vstack([nodes, nodes[tets[0, :3]].mean(axis=0)])
            bad = np.vstack([tets, [tets[0, 0], tets[0, 1], tets[0, 2], len(nodes)]])
            _write_vtu(tmp_path / name, extra, {"tetra": bad})
        elif kind == "two_bodies":
            shifted = nodes + np.array([0.0, 0.0, 0.05])
            _write_vtu(tmp_path / name, np.vstack([nodes, shifted]), {"tetra": np.vstack([tets, tets + len(nodes)])})
    config = _import_config(tmp_path, name, **{"mesh.reorient": False})
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(out))
    assert_clean_failure(code, err, out, pattern)
    assert not (out / "mesh.h5").exists()


def test_non_watertight_surface(tmp_path, capsys):
    import trimesh

    box = trimesh.creation.box(extents=(0.1, 0.02, 0.02))
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-2], process=False)
    open_box.export(tmp_path / "open.stl")
    config = beam_config(
        tmp_path,
        **{
            "mesh.source": "surface",
            "mesh.surface": {"path": "open.stl", "element_size": 0.01},
            "mesh.fixed": [{"plane": [[-0.05, 0, 0], [1, 0, 0]]}],
            "mesh.cables": [{"name": "cable1", "points": [[-0.05, 0.0, 0.0], [0.0, 0.0, 0.0]]}],
            "mesh.markers": [{"name": "tip", "point": [0.04, 0.0, 0.0]}],
        },
    )
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(out))
    assert_clean_failure(code, err, out, r"open.stl.*(watertight|boundary edge)")
    assert not (out / "mesh.h5").exists()


_THREADS_PROBE = """
import json, os, sys
from softtrack_cli.threads import thread_limits
with thread_limits():
    import numpy as np, scipy.sparse as sp
    from softtrack_cli.linsolve import factorize
    A = sp.random(300, 300, 0.02, format="csc", random_state=1)
    factorize(sp.csc_matrix(A @ A.T + 10 * sp.identity(300)), spd=True).solve(np.ones((300, 2)))
    from threadpoolctl import threadpool_info
    print(json.dumps(sorted({(i["user_api"], i["num_threads"], i.get("threading_layer"))
                             for i in threadpool_info()})))
"""


@pytest.mark.parametrize("user_threads", [None, "2"])
def test_blas_and_openmp_run_on_one_thread_unless_the_user_chose(user_threads):
    """The command line pins every BLAS and OpenMP runtime to one thread, including those
    the sparse solvers load after it starts (their threads spun on the other core); a count
    the user sets is left alone."""
    import json
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    if user_threads is not None:
        env["OPENBLAS_NUM_THREADS"] = user_threads
        env["OMP_NUM_THREADS"] = user_threads
    proc = subprocess.run([sys.executable, "-c", _THREADS_PROBE], capture_output=True, text=True, env=env, check=True)
    pools = json.loads(proc.stdout)
    assert pools, "no BLAS found"
    expected = 1 if user_threads is None else min(int(user_threads), os.cpu_count() or 1)
    # a BLAS built without threads (cvxopt's OpenBLAS, the sparse Cholesky's) runs one
    threaded = [(api, n) for api, n, layer in pools if layer != "disabled"]
    assert threaded and {n for _, n in threaded} == {expected}, pools
    assert all(n == 1 for _, n, layer in pools if layer == "disabled"), pools


def test_ctrl_c_exits_130_with_a_message(monkeypatch, capsys):
    """Ctrl-C (which typer turns into a returned exit code 130 outside standalone mode) is
    exit 130 and one message, not a silent success."""
    from softtrack_cli import pipeline

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "run_pipeline", interrupted)
    code, _, err = run_cli(capsys, "run", str(CONFIGS / "beam.yaml"), "--out", "unused")
    assert code == 130 and "interrupted" in err and "Traceback" not in err


def test_ctrl_c_during_a_parallel_run_stops_every_stage_cleanly(tmp_path):
    """SIGINT to the whole process group (a terminal's Ctrl-C) during ``run --jobs 2``: exit
    130, one message, no traceback from the worker processes, no temporary file."""
    import os
    import signal
    import time

    proc = subprocess.Popen(
        [sys.executable, "-m", "softtrack_cli", "run", str(CONFIGS / "beam.yaml"), "--out", str(tmp_path), "-q",
         "--jobs", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 60
    while not (tmp_path / "reduced.h5").exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)  # interrupt once bound and the observer run side by side
    time.sleep(0.3)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert [p.name for p in tmp_path.iterdir() if p.suffix == ".tmp" or p.name.startswith(".")] == []


def test_help_imports_no_stage_and_lists_every_stage():
    """`softtrack --help` builds its commands from softtrack_cli/stage_list.py alone: no stage
    module (nor the numerics behind them) is imported, and every registered stage is listed."""
    import subprocess
    import sys

    code = (
        "import sys; sys.argv = ['softtrack', '--help']\n"
        "from softtrack_cli.cli import main\n"
        "try:\n    main()\nexcept SystemExit:\n    pass\n"
        "heavy = sorted(m for m in sys.modules if m.startswith(('softtrack_cli.stages', 'softtrack_cli.config', "
        "'scipy', 'h5py', 'cvxpy')))\n"
        "print('HEAVY', heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         env={**__import__("os").environ, "COLUMNS": "200"}).stdout
    assert "HEAVY []" in out, out[-500:]
    from softtrack_cli.stages import STAGES

    for name in STAGES:
        assert name in out
