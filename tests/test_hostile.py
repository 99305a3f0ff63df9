"""A hostile environment and hostile input: each case gives one located message and a clean
exit, loses nothing and leaves nothing behind (issue 18, item 2).

Here: the YAML (alias bombs, duplicate keys), numbers that are not finite or not physical,
a config without a body, sizes refused before meshing, an edited artifact, the user's
umask, unusable artifact folders, the stale temporary files of a killed writer, warnings
about units, slivers and damping, and tables that never cut a figure. Signals, worker
processes, a full disk and a read-only folder: ``test_hostile_processes.py``.
"""

from __future__ import annotations

import io
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from softtrack_cli import artifacts
from softtrack_cli.artifacts import open_artifact, write_artifact
from softtrack_cli.errors import ConfigError
from test_cli import _import_config, _write_vtu, assert_clean_failure, beam_config, run_cli

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


# --------------------------------------------------------------------------------------
# YAML
# --------------------------------------------------------------------------------------

ALIAS_BOMB = "\n".join(
    [f"{chr(97 + i)}: &{chr(97 + i)} [" + ", ".join([f"*{chr(96 + i)}"] * 9) + "]" for i in range(1, 9)]
)
ALIAS_BOMB = 'a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]\n' + ALIAS_BOMB + \
    "\nname: [*i, *i, *i, *i, *i, *i, *i, *i, *i]\n"


def test_an_alias_bomb_is_refused_before_it_expands(tmp_path, capsys):
    """Ten lines standing for 9¹⁰ strings: refused on the node graph, before one Python
    object is built, with the line where the document outgrows the limit."""
    from softtrack_cli import yaml_load

    assert ALIAS_BOMB.count("\n") == 10
    path = tmp_path / "bomb.yaml"
    path.write_text(ALIAS_BOMB)
    built = []
    original = yaml.SafeLoader.construct_document
    try:
        yaml.SafeLoader.construct_document = lambda self, node: built.append(node) or original(self, node)
        with pytest.raises(ConfigError, match=r"bomb.yaml: line \d+: .*expands to more than 1,000,000 values"):
            yaml_load.load_yaml_file(path)
    finally:
        yaml.SafeLoader.construct_document = original
    assert built == []
    code, _, err = run_cli(capsys, "mesh", str(path), "--out", str(tmp_path / "out"))
    assert_clean_failure(code, err, tmp_path / "out", r"expands to more than")


def test_a_recursive_alias_is_refused(tmp_path):
    from softtrack_cli.yaml_load import load_yaml

    with pytest.raises(ConfigError, match=r"line 2: \[mesh -> fixed\[0\]\] an alias refers to a node that contains it"):
        load_yaml("name: x\nmesh: {fixed: &f [*f]}\n", "c.yaml")


def test_moderate_aliases_are_still_yaml(tmp_path):
    """Anchors and merge keys a config may use are read as before (a merge key may be
    overridden: that is what it is for)."""
    from softtrack_cli.yaml_load import load_yaml

    text = "base: &b {x: 1, y: 2}\nuse: {<<: *b, y: 3}\npoints: &p [[0, 0, 0], [1, 1, 1]]\nagain: *p\n"
    assert load_yaml(text, "c.yaml") == yaml.safe_load(text)


def test_a_duplicate_key_is_refused_with_both_lines(tmp_path, capsys):
    path = tmp_path / "dup.yaml"
    text = (CONFIGS / "beam.yaml").read_text().replace(
        "  poisson_ratio: 0.45\n", "  poisson_ratio: 0.45\n  young_modulus: 1.0e+6\n")
    path.write_text(text)
    first = 1 + text.splitlines().index("  young_modulus: 450.0e+3   # Pa")
    code, _, err = run_cli(capsys, "mesh", str(path), "--out", str(tmp_path / "out"))
    assert_clean_failure(code, err, tmp_path / "out",
                         rf"line {first + 2}: \[material\] duplicate key 'young_modulus' \(first at line {first}\)")


def test_a_folder_given_as_the_config_is_said_so(tmp_path, capsys):
    code, _, err = run_cli(capsys, "mesh", str(tmp_path), "--out", str(tmp_path / "out"))
    assert_clean_failure(code, err, tmp_path / "out", r"is a folder, not a config file")


# --------------------------------------------------------------------------------------
# numbers: finite and physical
# --------------------------------------------------------------------------------------

NOT_FINITE = {
    "E = .inf": ("material.young_modulus", ".inf"),
    "E = 1e400": ("material.young_modulus", "1e400"),
    "nu = .nan": ("material.poisson_ratio", ".nan"),
    "h = .inf": ("assemble.h", ".inf"),
    "a tension list with -.inf": ("assemble.actuation.tension_max", "[0.5, -.inf, 0.5, 0.5]"),
    "box length = .inf": ("mesh.box.length", ".inf"),
    "a target with .nan": ("simulate.push.target", "[0.0, .nan, 0.0]"),
}


@pytest.mark.parametrize("case", list(NOT_FINITE), ids=list(NOT_FINITE))
def test_numbers_that_are_not_finite_are_refused_at_their_key(case, tmp_path, capsys):
    dotted, literal = NOT_FINITE[case]
    config = beam_config(tmp_path, **{dotted: "@@"})
    config.write_text(config.read_text().replace("'@@'", literal))
    key = r"\[" + re.escape(dotted.replace(".", " -> ")) + r"[^\]]*\]"
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(tmp_path / "out"))
    assert_clean_failure(code, err, tmp_path / "out", key + r".*finite number")


OUT_OF_RANGE = {
    "E of no solid": ({"material.young_modulus": 1e13}, r"\[material -> young_modulus\] .*outside the range of solids"),
    "E in kPa without units": ({"material.young_modulus": 0.45}, r"\[material -> young_modulus\] .*units"),
    "rho of no solid": ({"material.density": 1e-3}, r"\[material -> density\] .*outside the range of solids"),
    "negative tension_min": ({"assemble.actuation": {"tension_min": -0.1, "tension_max": 1.0, "pretension": 0.0}},
                             r"\[assemble -> actuation\] .*only pulls"),
    "pretension outside": ({"assemble.actuation": {"tension_min": 0.0, "tension_max": 1.0, "pretension": [0.1, 2.0, 0.1, 0.1]}},
                           r"\[assemble -> actuation\] .*cable 2: pretension 2 N must lie in"),
    "empty tension range": ({"assemble.actuation": {"tension_min": 1.0, "tension_max": 1.0, "pretension": 1.0}},
                            r"\[assemble -> actuation\] .*below tension_max"),
}


@pytest.mark.parametrize("case", list(OUT_OF_RANGE), ids=list(OUT_OF_RANGE))
def test_unphysical_numbers_are_refused_with_the_reason(case, tmp_path, capsys):
    changes, pattern = OUT_OF_RANGE[case]
    config = beam_config(tmp_path, **changes)
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(tmp_path / "out"))
    assert_clean_failure(code, err, tmp_path / "out", pattern)


def test_a_sampling_period_far_beyond_the_body_s_time_scale_is_refused(tmp_path, capsys):
    """h = 10⁶ s on the 10 cm beam: refused with the wave transit time L/c it is compared
    with (c = √(E/ρ)), before any stage runs."""
    from softtrack_cli.preflight import MAX_PERIOD_WAVE_TRANSITS

    config = beam_config(tmp_path, **{"assemble.h": 1.0e6, "simulate.sinusoid": "@@"})
    config.write_text(config.read_text().replace("'@@'", "null"))
    c = np.sqrt(450e3 / 1070.0)
    code, _, err = run_cli(capsys, "run", str(config), "--out", str(tmp_path / "out"), "--jobs", "1")
    assert_clean_failure(code, err, tmp_path / "out", r"\[assemble -> h\] h = 1e\+06 s is .* times the time a stress wave")
    assert f"L/c = {0.1 / c:.3g} s" in err and f"c = √(E/ρ) = {c:.3g} m/s" in err
    assert f"{MAX_PERIOD_WAVE_TRANSITS:g} L/c" in err
    assert not (tmp_path / "out" / "mesh.h5").exists()


def test_a_sampling_period_too_small_to_simulate_is_refused(tmp_path, capsys):
    config = beam_config(tmp_path, **{"assemble.h": 1e-8})
    code, _, err = run_cli(capsys, "run", str(config), "--out", str(tmp_path / "out"), "--jobs", "1")
    assert_clean_failure(code, err, tmp_path / "out", r"\[assemble -> h\] .*4e\+08 samples")


def test_a_config_must_state_its_body(tmp_path, capsys):
    config = beam_config(tmp_path, mesh=None)
    assert "mesh" not in yaml.safe_load(config.read_text())
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(tmp_path / "out"))
    assert_clean_failure(code, err, tmp_path / "out", r"no 'mesh' section: a config must state its body")


# --------------------------------------------------------------------------------------
# sizes, before meshing
# --------------------------------------------------------------------------------------

def test_a_trunk_refined_twentyfold_is_refused_before_meshing(tmp_path, capsys, monkeypatch):
    from softtrack_cli.mesh import trunk

    data = yaml.safe_load((CONFIGS / "trunk.yaml").read_text())
    data["mesh"]["trunk"]["refinement"] = 20
    data["assemble"]["element"] = "P1"  # linear elements: the nodes are the vertices, counted exactly
    config = tmp_path / "t.yaml"
    config.write_text(yaml.safe_dump(data))
    monkeypatch.setattr(trunk, "trunk_geometry", lambda *a, **k: pytest.fail("meshed"))
    expected = trunk.TrunkParams().refined(20).n_nodes
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(tmp_path / "out"))
    assert_clean_failure(code, err, tmp_path / "out",
                         rf"\[mesh -> trunk -> refinement\] this mesh makes {expected:,} finite-element nodes, "
                         r"above limits.max_nodes = 250,000")


def test_a_box_within_the_limit_is_meshed_and_the_limit_can_be_raised(tmp_path, capsys):
    """The beam's 21·3·3 = 189 vertices pass the default; limits.max_nodes = 100 refuses
    them, counted exactly; P2 counts the mid-edge nodes too; raising the limit (not part of
    any stage's provenance) meshes it."""
    out = tmp_path / "out"
    low = beam_config(tmp_path, **{"limits.max_nodes": 100})
    code, _, err = run_cli(capsys, "mesh", str(low), "--out", str(out))
    assert_clean_failure(code, err, out, r"\[mesh -> box -> divisions\] this mesh makes 189 finite-element nodes")
    p2 = beam_config(tmp_path, **{"limits.max_nodes": 1000, "assemble.element": "P2"})
    code, _, err = run_cli(capsys, "mesh", str(p2), "--out", str(out))
    assert_clean_failure(code, err, out, r"about 1,512 finite-element nodes \(189 vertices, plus one per edge")
    code, _, err = run_cli(capsys, "mesh", str(beam_config(tmp_path, **{"limits.max_nodes": 189})), "--out", str(out), "-q")
    assert code == 0, err
    before = open_artifact(out / "mesh.h5", "mesh").content_hash
    code, stdout, _ = run_cli(capsys, "mesh", str(beam_config(tmp_path, **{"limits.max_nodes": 10**6})), "--out", str(out))
    assert code == 0 and "up to date" in stdout
    assert open_artifact(out / "mesh.h5", "mesh").content_hash == before


def test_the_memory_estimate_is_checked_against_a_limit(tmp_path, capsys):
    from softtrack_cli.mesh.budget import model_size

    need = model_size(189, "P1").memory_bytes
    config = beam_config(tmp_path, **{"limits.max_memory_gb": need / 2e9})
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(tmp_path / "out"))
    assert_clean_failure(code, err, tmp_path / "out",
                         rf"need about {need / 1e9:.3g} GB of memory, more than limits.max_memory_gb")


def test_the_size_estimates_match_the_meshes_they_estimate():
    """Exact for the generators, within the stated band for a Netgen surface (measured on the
    finger), and the P2 estimate of edges per vertex above what tetrahedral meshes have."""
    from softtrack_cli.mesh import budget
    from softtrack_cli.mesh.box import box_mesh
    from softtrack_cli.mesh.trunk import TrunkParams, trunk_geometry

    nodes, tets = box_mesh(0.1, 0.01, 0.01, 7, 3, 2)
    assert budget.box_vertices((7, 3, 2)) == len(nodes)
    params = TrunkParams().refined(1.4)
    t_nodes, t_tets, _ = trunk_geometry(params)
    assert params.n_nodes == len(t_nodes)
    edges = budget.count_edges(t_tets)
    assert edges == len({tuple(sorted(e)) for t in t_tets.tolist() for e in
                         [(t[0], t[1]), (t[0], t[2]), (t[0], t[3]), (t[1], t[2]), (t[1], t[3]), (t[2], t[3])]})
    assert edges < budget.P2_EDGES_PER_VERTEX * len(t_nodes)
    size = budget.model_size(len(t_nodes), "P2", edges=edges)
    assert size.exact and size.nodes == len(t_nodes) + edges
    assert budget.peak_memory_bytes(2 * size.nodes) > 2 * (budget.peak_memory_bytes(size.nodes) - budget.MEMORY_BASE_BYTES)


def test_a_surface_meshed_a_thousand_times_too_fine_is_refused_before_netgen(tmp_path, capsys, monkeypatch):
    pytest.importorskip("netgen")
    from softtrack_cli.mesh import surface

    data = yaml.safe_load((CONFIGS / "finger.yaml").read_text())
    data["mesh"].pop("import")
    data["mesh"]["source"] = "surface"
    data["mesh"]["surface"] = {"path": str(ROOT / "meshes" / "finger.stl"), "scale": 0.001, "element_size": 1e-5}
    config = tmp_path / "finger.yaml"
    config.write_text(yaml.safe_dump(data))
    monkeypatch.setattr(surface, "tetrahedralize_surface", lambda *a, **k: pytest.fail("meshed"))
    from softtrack_cli.mesh.budget import surface_vertices

    volume = surface.load_surface(ROOT / "meshes" / "finger.stl", 0.001).volume
    expected = surface_vertices(volume, 1e-5)
    assert expected == pytest.approx(volume / 1e-15, rel=1e-9)  # V / a³ nodes
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(tmp_path / "out"))
    assert_clean_failure(code, err, tmp_path / "out",
                         rf"\[mesh -> surface -> element_size\] this mesh makes about {expected:,} "
                         "finite-element nodes")


def test_memory_error_is_one_message(tmp_path, capsys, monkeypatch):
    """A MemoryError inside a stage: exit 1, the stage named, no "bug", nothing written."""
    from dataclasses import replace

    from softtrack_cli.stages import STAGES

    def exhausted(ctx):
        raise MemoryError

    monkeypatch.setitem(STAGES, "mesh", replace(STAGES["mesh"], compute=exhausted))
    code, _, err = run_cli(capsys, "mesh", str(beam_config(tmp_path)), "--out", str(tmp_path / "out"))
    assert_clean_failure(code, err, tmp_path / "out", r"mesh: out of memory", exit_code=1)
    assert "bug" not in err


# --------------------------------------------------------------------------------------
# artifacts: an edit is stale, files take the umask, temporary files of the dead go
# --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def beam_mesh_model(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("beam")
    config = tmp / "beam.yaml"
    shutil.copy(CONFIGS / "beam.yaml", config)
    out = tmp / "out"
    for stage in ("mesh", "assemble"):
        with pytest.raises(SystemExit) as info:
            from softtrack_cli.cli import main

            main([stage, str(config), "--out", str(out), "--quiet"])
        assert info.value.code == 0
    return config, out


def _edit(path: Path, key: str) -> None:
    with h5py.File(path, "r+") as f:
        ds = f["data"][key]
        value = ds[()]
        value.flat[0] = value.flat[0] + 1e-3 if value.dtype.kind == "f" else value.flat[0] + 1
        ds[...] = value


def test_an_edited_dataset_makes_its_artifact_stale(beam_mesh_model, tmp_path, capsys):
    """A node moved inside mesh.h5 (its recorded content hash left as it was): assemble
    refuses it as stale; mesh recomputes it instead of calling it up to date."""
    config, out = beam_mesh_model
    work = tmp_path / "work"
    shutil.copytree(out, work)
    recorded = open_artifact(work / "mesh.h5", "mesh").content_hash
    _edit(work / "mesh.h5", "nodes")
    edited = open_artifact(work / "mesh.h5", "mesh")
    assert edited.content_hash == recorded and edited.stored_hash != recorded
    code, _, err = run_cli(capsys, "assemble", str(config), "--out", str(work), "--force")
    assert_clean_failure(code, err, work, r"stale artifact of stage 'mesh': its content was changed after it was written")
    code, stdout, err = run_cli(capsys, "mesh", str(config), "--out", str(work))
    assert code == 0 and "up to date" not in stdout, err
    again = open_artifact(work / "mesh.h5", "mesh")
    assert again.content_hash == recorded == again.stored_hash  # the same inputs give the same hash


def test_an_edited_sparse_matrix_makes_the_model_stale(beam_mesh_model, tmp_path, capsys):
    config, out = beam_mesh_model
    work = tmp_path / "work"
    shutil.copytree(out, work)
    _edit(work / "model.h5", "K/data")
    code, stdout, err = run_cli(capsys, "assemble", str(config), "--out", str(work))
    assert code == 0 and "up to date" not in stdout, err
    with h5py.File(work / "model.h5") as f, h5py.File(out / "model.h5") as g:
        np.testing.assert_array_equal(f["data/K/data"][()], g["data/K/data"][()])


def test_the_content_hash_is_recomputed_from_the_file_and_sees_attributes(tmp_path):
    path = tmp_path / "a.h5"
    recorded = write_artifact(path, "mesh", {"m": __import__("scipy.sparse").sparse.eye(3).tocsc(), "x": 1.0},
                              config_sections={"mesh": {"a": 1}})
    assert open_artifact(path, "mesh").stored_hash == recorded
    with h5py.File(path, "r+") as f:
        f["data/m"].attrs["sparse_format"] = "csr"
    assert open_artifact(path, "mesh").stored_hash != recorded
    with h5py.File(path, "r+") as f:
        f["data/m"].attrs["sparse_format"] = "csc"
        f["provenance"].create_group("reduce").attrs["content_hash"] = "0" * 64
    assert open_artifact(path, "mesh").stored_hash != recorded


def _umask_probe(mask: int, out: Path) -> None:
    code = textwrap.dedent(f"""
        import os, sys
        os.umask({mask:#o})
        from softtrack_cli.cli import main
        sys.argv = ["softtrack", "mesh", {str(CONFIGS / 'beam.yaml')!r}, "--out", {str(out)!r}, "-q"]
        main()
    """)
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002])
def test_files_are_written_with_the_user_s_umask(mask, tmp_path):
    out = tmp_path / "out"
    _umask_probe(mask, out)
    modes = {p.name: p.stat().st_mode & 0o777 for p in out.iterdir()}
    assert set(modes) >= {"mesh.h5", "mesh.vtu", "mesh_p2.vtu"}
    assert set(modes.values()) == {0o666 & ~mask}, modes


def test_a_png_takes_the_umask_too(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from softtrack_cli.plots import _save

    old = os.umask(0o027)
    try:
        artifacts._umask.cache_clear()
        fig = plt.figure()
        fig.gca().plot([0, 1])
        _save(fig, tmp_path / "p.png")
        plt.close(fig)
    finally:
        os.umask(old)
        artifacts._umask.cache_clear()
    assert (tmp_path / "p.png").stat().st_mode & 0o777 == 0o640


_KILLED_WRITER = """
import sys, time
from pathlib import Path
from softtrack_cli.artifacts import atomic_target
with atomic_target(Path(sys.argv[1])) as tmp:
    tmp.write_bytes(b"half an artifact")
    print(tmp, flush=True)
    time.sleep(600)
"""


def _writer(target: Path) -> tuple[subprocess.Popen, Path]:
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(target)], stdout=subprocess.PIPE, text=True)
    return proc, Path(proc.stdout.readline().strip())


def test_the_next_run_removes_what_a_killed_writer_left_but_not_a_live_writer_s(tmp_path, capsys):
    """A writer killed by SIGKILL leaves its temporary file; the next run removes it. A
    temporary file being written by a live process is left alone."""
    out = tmp_path / "out"
    out.mkdir()
    dead, dead_tmp = _writer(out / "bound.h5")
    live, live_tmp = _writer(out / "observer.h5")
    try:
        dead.send_signal(signal.SIGKILL)
        dead.wait()
        assert dead_tmp.exists() and live_tmp.exists()
        code, _, err = run_cli(capsys, "mesh", str(beam_config(tmp_path)), "--out", str(out), "-q")
        assert code == 0, err
        assert not dead_tmp.exists()
        assert live_tmp.exists()
    finally:
        live.kill()
        live.wait()


# --------------------------------------------------------------------------------------
# the artifact folder
# --------------------------------------------------------------------------------------

def test_an_out_that_is_a_file_or_under_a_file_is_refused(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    config = beam_config(tmp_path)
    for stage, out, pattern in (("mesh", afile, r"afile: the artifact folder is a file"),
                                ("assemble", afile / "sub", r"the artifact folder lies under .*afile, which is a file"),
                                ("run", afile / "sub" / "deeper", r"lies under .*afile, which is a file")):
        code, _, err = run_cli(capsys, stage, str(config), "--out", str(out))
        assert code == 2 and "Traceback" not in err and "bug" not in err, err
        assert re.search(pattern, err), err
    assert afile.read_text() == "not a folder"


def test_an_empty_out_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for argv in (["--out", ""], ["-o", ""], ["--out="]):
        code, _, err = run_cli(capsys, "mesh", str(beam_config(tmp_path)), *argv)
        assert code == 2 and 'an empty artifact folder' in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["beam.yaml"]


# --------------------------------------------------------------------------------------
# warnings: units, slivers, damping
# --------------------------------------------------------------------------------------

def test_a_mesh_in_mm_read_as_metres_is_warned_about(tmp_path, capsys):
    data = yaml.safe_load((CONFIGS / "finger.yaml").read_text())
    data["mesh"]["import"] = {"path": str(ROOT / "meshes" / "finger.msh"), "scale": 1.0}
    config = tmp_path / "finger.yaml"
    config.write_text(yaml.safe_dump(data))
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(tmp_path / "out"), "-q")
    assert code == 0, err
    assert re.search(r"warning: mesh: the body is 59.6\d* m across, .*check mesh.import.scale \(0.001 for a file in mm\)", err), err
    data["mesh"]["import"]["scale"] = 0.001
    config.write_text(yaml.safe_dump(data))
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(tmp_path / "out2"), "-q")
    assert code == 0 and "warning: mesh: the body" not in err, err


def test_a_sliver_is_warned_about(tmp_path, capsys):
    """The beam with one flat element glued on its top face: the mesh is valid, and the
    warning names the element and its smallest dihedral angle."""
    from softtrack_cli.mesh.box import box_mesh
    from softtrack_cli.mesh.quality import SLIVER_DIHEDRAL_DEG, element_quality

    nodes, tets = box_mesh(0.1, 0.01, 0.01, 10, 2, 2)
    faces = tets[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3)
    top = faces[np.all(np.isclose(nodes[faces][:, :, 2], 0.01), axis=1)][0]
    apex = nodes[top].mean(axis=0) + [0.0, 0.0, 5e-5]
    nodes = np.vstack([nodes, apex])
    tets = np.vstack([tets, [*top, len(nodes) - 1]])
    angle = element_quality(nodes, tets)["min_dihedral_deg"][-1]
    assert angle < SLIVER_DIHEDRAL_DEG
    _write_vtu(tmp_path / "sliver.vtu", nodes, {"tetra": tets})
    config = _import_config(tmp_path, "sliver.vtu")
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(tmp_path / "out"), "-q")
    assert code == 0, err
    assert f"1 sliver element(s) with a dihedral angle below {SLIVER_DIHEDRAL_DEG:g}° (the worst: element " \
           f"{len(tets) - 1}, {angle:.2g}°)" in err, err


def test_a_mode_between_the_damping_modes_that_misses_the_damping_ratio_is_reported(tmp_path, capsys):
    """A beam 10 × 15 mm: its first two bending modes differ, and Rayleigh damping met at
    modes 1 and 3 gives mode 2 less. The warning gives the ratio the model has (read back)."""
    config = beam_config(tmp_path, **{"mesh.box.height": 0.015, "material.damping_ratio": 0.05})
    out = tmp_path / "out"
    for stage in ("mesh", "assemble"):
        code, _, err = run_cli(capsys, stage, str(config), "--out", str(out), "-q")
        assert code == 0, err
    zeta = open_artifact(out / "model.h5", "assemble").read("modal/damping_ratios")
    assert zeta[0] == pytest.approx(0.05) and zeta[2] == pytest.approx(0.05) and zeta[1] < 0.045
    assert re.search(rf"damping_ratio 5 % is met at damping_modes 1 and 3, .*mode 2 \([0-9.]+ Hz\) "
                     rf"{100 * zeta[1]:.2g} %.*put it among material.damping_modes", err), err
    square = beam_config(tmp_path, **{"material.damping_ratio": 0.05})
    code, _, err = run_cli(capsys, "run", str(square), "--out", str(tmp_path / "sq"), "--until", "assemble", "-q")
    assert code == 0 and "Rayleigh damping is less" not in err, err


# --------------------------------------------------------------------------------------
# tables
# --------------------------------------------------------------------------------------

CONTROLLER_COLUMNS = ["α_c", "β_t", "γ_t", "ω_t", "μ = 1/α_t", "ρ(A_c − B̄K_c)", "√(1 − α_c)", "LMI re-check",
                      "gain re-check"]
CONTROLLER_ROW = ["0.05", "0.002341", "1.234", "0.0001234", "12.34", "0.97468", "0.97468",
                  "pass (margin 1.2e-07)", "pass (margin 3.4e-05)"]


def _printed(width: int, columns, rows) -> str:
    from softtrack_cli.ui import Reporter

    buffer = io.StringIO()
    Reporter(file=buffer, width=width).table("controller (33')", columns, rows)
    return buffer.getvalue()


@pytest.mark.parametrize("width", [80, 60, 40])
def test_a_table_never_cuts_a_figure(width):
    """At 80 columns (a CI log) the controller's table does not fit: every figure is still
    printed whole, on one line, and no line is wider than the console."""
    from rich.cells import cell_len

    text = _printed(width, CONTROLLER_COLUMNS, [CONTROLLER_ROW, CONTROLLER_ROW])
    assert "…" not in text
    assert max(cell_len(line) for line in text.splitlines()) <= width
    for figure in CONTROLLER_ROW:
        for word in figure.split():
            assert sum(line.count(word) for line in text.splitlines()) >= 2, (word, text)


def test_a_table_that_fits_keeps_its_columns():
    text = _printed(200, CONTROLLER_COLUMNS, [CONTROLLER_ROW])
    header = next(line for line in text.splitlines() if "β_t" in line)
    assert all(c in header for c in CONTROLLER_COLUMNS)
    assert all(f in text for f in CONTROLLER_ROW)
    narrow = _printed(60, ["mode", "f (Hz)", "ζ"], [["1", "4.350", "0.0500"], ["2", "6.483", "0.0395"]])
    assert "━" in narrow and "6.483" in narrow  # three short columns stay a table at 60
