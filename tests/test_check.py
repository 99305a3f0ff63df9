"""``softtrack run --check DIR``: regenerated gains and certificate against committed ones.

End to end on a trimmed copy of the beam (three pipeline runs in all: the committed one, a
forced rerun on the same inputs, and one with a stiffer material), plus the comparison
itself on hand-made documents: tolerance edges, shapes, missing entries, ignored entries.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from softtrack_cli import check
from softtrack_cli.artifacts import ARTIFACT_FILES, open_artifact
from softtrack_cli.cli import main
from softtrack_cli.config import CheckSection
from softtrack_cli.errors import ArtifactError, InputError

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
TOL = CheckSection()


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    """Run ``softtrack`` in-process; return (exit code, stdout, stderr)."""
    with pytest.raises(SystemExit) as info:
        main(list(argv))
    out, err = capsys.readouterr()
    return int(info.value.code or 0), out, err


def small_beam(path: Path, young_modulus: float | None = None) -> Path:
    """configs/beam.yaml trimmed for speed: one candidate order, fewer bound trajectories,
    one short scenario. The LMI solver is pinned so that this file tests the check, not the
    solver choice."""
    data = yaml.safe_load((CONFIGS / "beam.yaml").read_text())
    data["reduce"].update(candidate_orders=[8], table_orders=[8], table_methods=["irka"])
    data["bound"].update(n_random=4, n_chirp=2, duration=2.0)
    data["observer"]["solver"] = "clarabel"
    data.setdefault("controller", {})["solver"] = "clarabel"
    data["simulate"] = {"point_to_point": {"targets": [[0.0, 0.002, 0.0]], "hold": 1.0}, "push": None,
                        "sinusoid": None, "beyond_workspace": None, "open_loop_baseline": False}
    if young_modulus is not None:
        data["material"]["young_modulus"] = young_modulus
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def committed(tmp_path_factory):
    """One pipeline run whose gains and certificate are accepted into a fresh folder."""
    tmp = tmp_path_factory.mktemp("check")
    config = small_beam(tmp / "beam.yaml")
    out, committed_dir = tmp / "first", tmp / "committed"
    with pytest.raises(SystemExit) as info:
        main(["run", str(config), "--out", str(out), "--check", str(committed_dir), "--update", "-q"])
    assert info.value.code == 0
    return config, out, committed_dir


@pytest.fixture(scope="module")
def second_run(committed):
    """The same inputs again, into a fresh folder, forced, checked against the committed files."""
    config, first, committed_dir = committed
    out = first.parent / "second"
    with pytest.raises(SystemExit) as info:
        main(["run", str(config), "--out", str(out), "--force", "--check", str(committed_dir)])
    return int(info.value.code or 0), out


def test_update_accepts_the_regenerated_files(committed):
    _, out, committed_dir = committed
    for name in check.CHECKED_FILES:
        assert (committed_dir / name).read_bytes() == (out / name).read_bytes()
    assert [p.name for p in committed_dir.iterdir() if p.name.startswith(".")] == []


def test_check_passes_on_unchanged_inputs(committed, second_run):
    code, second = second_run
    assert code == 0
    result = check.compare_dirs(committed[2], second, TOL)
    assert result.passed and result.certified is True
    keys = {e.key for e in result.entries}
    assert {"controller.L", "observer.K_o", "iss.gamma", "verdict", "full_order.accurate_plant.spectral_radius"} <= keys
    assert all(e.relative_change in (None, 0.0) for e in result.entries)


def test_rerun_is_deterministic(committed, second_run):
    _, first, _ = committed
    _, second = second_run
    for stage, name in ARTIFACT_FILES.items():
        if stage == "tune":            # the config gives its design keys: no search
            continue
        a, b = open_artifact(first / name, stage), open_artifact(second / name, stage)
        assert a.content_hash == b.content_hash, stage
    g1, g2 = (json.loads((d / "gains.yaml").read_text()) for d in (first, second))
    for group, key in (("observer", "K_o"), ("controller", "L"), ("controller", "L_star"), ("controller", "L_i")):
        old, new = np.asarray(g1[group][key]), np.asarray(g2[group][key])
        assert np.linalg.norm(new - old) <= 1e-12 * np.linalg.norm(old), key
    # the certificate's text is the same too (the file records no time)
    assert (first / "certificate.yaml").read_text() == (second / "certificate.yaml").read_text()


@pytest.mark.slow  # a second whole pipeline on another material, about 14 s
def test_material_change_fails_with_a_diff(committed, capsys):
    config, first, committed_dir = committed
    stiffer = small_beam(first.parent / "stiffer.yaml", young_modulus=1.2 * 450e3)
    out = first.parent / "stiffer"
    out.mkdir()
    shutil.copy(first / "mesh.h5", out / "mesh.h5")  # the mesh does not depend on the material
    code, stdout, err = run_cli(capsys, "run", str(stiffer), "--out", str(out), "--check", str(committed_dir))
    assert code == 4, err
    assert "Traceback" not in err
    # the message names the changed gain with its relative change, recomputed here
    match = re.search(r"controller\.L \(relative change ([0-9.e+-]+) > 1e-06\)", err)
    assert match, err
    old = np.asarray(json.loads((committed_dir / "gains.yaml").read_text())["controller"]["L"])
    new = np.asarray(json.loads((out / "gains.yaml").read_text())["controller"]["L"])
    expected = np.linalg.norm(new - old) / np.linalg.norm(old)
    assert expected > 1e-2  # a 20 % stiffer body is a different design
    assert float(match.group(1)) == pytest.approx(expected, rel=1e-2)
    assert re.search(r"\bL\b.*FAIL", stdout)
    assert "--update" in err
    # the committed files are untouched
    assert (committed_dir / "gains.yaml").read_bytes() == (first / "gains.yaml").read_bytes()


def test_missing_committed_file_is_located_before_any_work(committed, tmp_path, capsys):
    config, first, committed_dir = committed
    partial = tmp_path / "partial"
    partial.mkdir()
    shutil.copy(committed_dir / "gains.yaml", partial / "gains.yaml")
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "run", str(config), "--out", str(out), "--check", str(partial))
    assert code == 2 and "Traceback" not in err
    assert f"{partial / 'certificate.yaml'}: committed certificate.yaml not found" in err
    assert not out.exists()  # refused before the first stage
    code, _, err = run_cli(capsys, "run", str(config), "--out", str(out), "--check", str(tmp_path / "nowhere"))
    assert code == 2 and "nowhere: --check folder not found" in err and "--update" in err


def test_unreadable_committed_file(committed, tmp_path, capsys):
    config, first, committed_dir = committed
    bad = tmp_path / "bad"
    shutil.copytree(committed_dir, bad)
    (bad / "certificate.yaml").write_text("iss: [1,\n")
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "run", str(config), "--out", str(out), "--check", str(bad), "-q")
    assert code == 2 and "Traceback" not in err
    assert re.search(r"bad/certificate\.yaml: the committed certificate\.yaml is not valid YAML at line \d", err)
    assert not out.exists()  # refused before the first stage


def test_option_misuse(committed, tmp_path, capsys):
    config, first, committed_dir = committed
    code, _, err = run_cli(capsys, "run", str(config), "--out", str(first), "--update")
    assert code == 2 and "--update needs --check DIR" in err
    code, _, err = run_cli(capsys, "run", str(config), "--out", str(first), "--check", str(committed_dir),
                           "--until", "reduce")
    assert code == 2 and "drop --until" in err


def test_regenerated_file_out_of_step_is_refused(committed, tmp_path):
    _, first, committed_dir = committed
    work = tmp_path / "work"
    shutil.copytree(first, work)
    gains = json.loads((work / "gains.yaml").read_text())
    gains["provenance"]["reduce"] = "0" * 64
    (work / "gains.yaml").write_text(json.dumps(gains))
    with pytest.raises(ArtifactError, match=r"gains\.yaml: does not belong to controller\.h5"):
        check.compare_dirs(committed_dir, work, TOL)
    shutil.copy(first / "gains.yaml", work / "gains.yaml")
    (work / "certificate.yaml").write_text((work / "certificate.yaml").read_text().replace("verdict: robot", "verdict: x"))
    with pytest.raises(ArtifactError, match=r"certificate\.yaml: differs from the record"):
        check.compare_dirs(committed_dir, work, TOL)
    (work / "gains.yaml").unlink()
    with pytest.raises(ArtifactError, match="regenerated gains.yaml not found"):
        check.compare_dirs(committed_dir, work, TOL)


def test_not_certified_exits_1_and_update_refuses(committed, tmp_path, monkeypatch, capsys):
    """A regenerated loop that is not certified fails the check (exit 1), drift or not, and
    --update keeps the committed files."""
    import softtrack_cli.pipeline as pipeline
    from softtrack_cli.stages import StageFailed

    config, first, committed_dir = committed
    out = tmp_path / "out"
    shutil.copytree(first, out)

    def fake_run(config, *, out_dir, force, reporter, first=None, last=None, jobs=1):
        raise StageFailed("certify: not certified for the robot (design-model)")

    monkeypatch.setattr(pipeline, "run_pipeline", fake_run)
    code, _, err = run_cli(capsys, "run", str(config), "--out", str(out), "--check", str(committed_dir), "-q")
    assert code == 1 and "not certified" in err and "Traceback" not in err
    target = tmp_path / "accepted"
    code, _, err = run_cli(capsys, "run", str(config), "--out", str(out), "--check", str(target), "--update", "-q")
    assert code == 1 and "--update refused" in err
    assert not (target / "gains.yaml").exists()


# --------------------------------------------------------------------------------------
# the comparison itself
# --------------------------------------------------------------------------------------


def _gains(L, **extra):
    doc = {"_about": "x", "tool_version": "0.1.0", "provenance": {"reduce": "a"}, "reduced_order": 2,
           "controller": {"L": L, "alpha_c": 0.05, "feedforward": None}}
    doc.update(extra)
    return doc


def _by_key(entries):
    return {e.key: e for e in entries}


def test_relative_change_is_the_frobenius_ratio():
    old = np.array([[3.0, 0.0], [0.0, 4.0]])
    new = old + np.array([[0.0, 1.0], [0.0, 0.0]])
    assert check.relative_change(old, new) == pytest.approx(1.0 / 5.0, rel=1e-15)
    assert check.relative_change(np.zeros(3), np.zeros(3)) == 0.0
    assert check.relative_change(np.zeros(3), np.array([0.0, 1e-300, 0.0])) == np.inf
    assert check.relative_change(np.array([np.nan, 1.0]), np.array([np.nan, 1.0])) == 0.0
    assert check.relative_change(np.array([np.inf, 1.0]), np.array([np.inf, 1.0])) == 0.0
    assert check.relative_change(np.array([np.nan, 1.0]), np.array([0.0, 1.0])) == np.inf


@pytest.mark.parametrize("factor,passes", [(0.99, True), (1.01, False)])
def test_tolerance_edge(factor, passes):
    """A change of factor × rtol, in a direction that is not one entry's."""
    old = [[1.0, 2.0], [2.0, 1.0]]
    direction = np.array([[1.0, -1.0], [0.5, 2.0]])
    step = factor * TOL.gains_rtol * np.linalg.norm(old) / np.linalg.norm(direction)
    new = (np.asarray(old) + step * direction).tolist()
    entry = _by_key(check.compare_documents("gains.yaml", _gains(old), _gains(new), TOL))["controller.L"]
    assert entry.relative_change == pytest.approx(factor * TOL.gains_rtol, rel=1e-6)
    assert entry.passed is passes and entry.tolerance == TOL.gains_rtol


def test_change_of_exactly_the_tolerance_passes():
    """In binary-exact numbers: |Δ| = rtol · |old| passes, 2 · rtol fails (scalars and matrices)."""
    tol = CheckSection(gains_rtol=2.0**-20, iss_rtol=2.0**-10)
    for delta, passes in ((2.0**-20, True), (2.0**-19, False)):
        old, new = _gains([[4.0, 0.0]]), _gains([[4.0 + 4 * delta, 0.0]])
        new["controller"]["alpha_c"] = 0.05 * (1 + delta) if passes else 0.05
        entries = _by_key(check.compare_documents("gains.yaml", old, new, tol))
        assert entries["controller.L"].relative_change == delta and entries["controller.L"].passed is passes
    cert_old, cert_new = {"iss": {"gamma": 2.0}}, {"iss": {"gamma": 2.0 + 2.0**-9}}
    entry = _by_key(check.compare_documents("certificate.yaml", cert_old, cert_new, tol))["iss.gamma"]
    assert entry.relative_change == 2.0**-10 and entry.passed


def test_shape_change_is_reported_not_raised():
    entries = _by_key(check.compare_documents("gains.yaml", _gains([[1.0, 2.0]]), _gains([[1.0, 2.0, 3.0]]), TOL))
    entry = entries["controller.L"]
    assert not entry.passed and entry.relative_change is None and "(1, 2) → (1, 3)" in entry.note
    result = check.CheckResult(entries=tuple(entries.values()), committed_dir=Path("a"), regenerated_dir=Path("b"),
                               certified=True)
    assert not result.passed and "controller.L (shape (1, 2) → (1, 3))" in result.describe_failures()
    assert ["gains.yaml", "controller.L", "2.2361 (1×2)", "3.7417 (1×3)", "shape (1, 2) → (1, 3)", "1e-06", "FAIL"] \
        in result.table_rows()


def test_ragged_or_typed_changes_are_exact():
    old, new = _gains([[1.0, 2.0]]), _gains([[1.0], [2.0, 3.0]])  # ragged: compared as data
    assert not _by_key(check.compare_documents("gains.yaml", old, new, TOL))["controller.L"].passed
    new = _gains([[1.0, 2.0]], reduced_order=3)
    entry = _by_key(check.compare_documents("gains.yaml", old, new, TOL))["reduced_order"]
    assert not entry.passed and entry.tolerance is None  # an order is an integer: exact
    new = _gains([[1.0, 2.0]])
    new["controller"]["feedforward"] = [[1.0]]
    entry = _by_key(check.compare_documents("gains.yaml", old, new, TOL))["controller.feedforward"]
    assert not entry.passed and entry.committed == "null" and entry.regenerated == "1 (1×1)"


def test_missing_and_new_entries_fail():
    old = _gains([[1.0]], observer={"K_o": [[2.0]]})
    new = _gains([[1.0]], reference_model={"A_s": [[0.5]]})
    entries = _by_key(check.compare_documents("gains.yaml", old, new, TOL))
    assert entries["observer"].note == "not in the regenerated file" and not entries["observer"].passed
    assert entries["reference_model"].note == "not in the committed file" and not entries["reference_model"].passed
    assert entries["controller.L"].passed


def test_ignored_entries_and_certificate_tolerances():
    cert = {"verdict": "robot", "certified_for_robot": True, "tool_version": "0.1.0", "provenance": {"bound": "a"},
            "iss": {"gamma": 2.0, "reason": "", "checks": {"lmi35": {"eigenvalue_lambda_max": -1e-10}}},
            "full_order": {"design_model": {"spectral_radius": 0.9, "plant_share": 1e-8, "states": 10}}}
    new = json.loads(json.dumps(cert))
    new.update(tool_version="9.9", provenance={"bound": "b"})
    new["iss"].update(gamma=2.0 * (1 + 0.9e-3), reason="other words", checks={"lmi35": {"eigenvalue_lambda_max": 3e-10}})
    new["full_order"]["design_model"].update(spectral_radius=0.9 * (1 + 2e-6), plant_share=5e-8)
    entries = _by_key(check.compare_documents("certificate.yaml", cert, new, TOL))
    assert set(entries) == {"verdict", "certified_for_robot", "iss.gamma", "full_order.design_model.spectral_radius",
                            "full_order.design_model.states"}
    assert entries["iss.gamma"].passed and entries["iss.gamma"].tolerance == TOL.iss_rtol
    sr = entries["full_order.design_model.spectral_radius"]
    assert not sr.passed and sr.tolerance == TOL.spectral_radius_rtol
    new["verdict"], new["certified_for_robot"] = "design-model", False
    entries = _by_key(check.compare_documents("certificate.yaml", cert, new, TOL))
    assert not entries["verdict"].passed and not entries["certified_for_robot"].passed
    assert entries["verdict"].committed == "robot" and entries["certified_for_robot"].regenerated == "false"


def test_load_document_errors(tmp_path):
    with pytest.raises(InputError, match=r"missing\.yaml: committed gains not found") as info:
        check.load_document(tmp_path / "missing.yaml", "committed gains")
    assert info.value.exit_code == 2
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(InputError, match="must be a mapping, got list"):
        check.load_document(tmp_path / "list.yaml", "committed gains")
    (tmp_path / "nan.yaml").write_text('{"a": NaN, "b": [1.0, Infinity]}')
    doc = check.load_document(tmp_path / "nan.yaml", "committed gains")
    assert np.isnan(doc["a"]) and doc["b"][1] == np.inf
