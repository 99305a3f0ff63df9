"""Stage ``export`` end to end on a trimmed beam: ``softtrack run`` writes the bundle,
``softtrack export --format ...`` every format beside it, ``run --check`` compares the bundle
as it compares the gains, and an uncertified design is refused unless ``--allow-uncertified``
(then every file says so).
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import yaml

from softtrack_cli import check
from softtrack_cli.artifacts import open_artifact
from softtrack_cli.config import CheckSection
from softtrack_cli.errors import InputError
from softtrack_cli.runtime import Controller, read_bundle
from test_check import run_cli, small_beam  # noqa: E402

FILES = {"c": ["softtrack_controller.h", "softtrack_controller.c"],
         "matlab": ["defaultMatrices.mat", "feedback.mat", "trackingMatrices.mat", "obsMatrices.mat",
                    "softtrack_controller.mat", "softtrack_init.m", "softtrack_step.m"],
         "sofa": ["softtrack_sofa.py"], "ros2": ["softtrack_controller.params.yaml"]}


@pytest.fixture(scope="module")
def certified(tmp_path_factory):
    """The trimmed beam through ``softtrack run`` (certified), committed with --update."""
    from softtrack_cli.cli import main

    tmp = tmp_path_factory.mktemp("export")
    config = small_beam(tmp / "beam.yaml")
    out, committed = tmp / "out", tmp / "committed"
    with pytest.raises(SystemExit) as info:
        main(["run", str(config), "--out", str(out), "--check", str(committed), "--update", "-q"])
    assert info.value.code == 0
    return config, out, committed


def test_run_writes_the_bundle_of_the_certified_design(certified):
    _config, out, _ = certified
    art = open_artifact(out / "export.h5", "export")
    assert (out / "controller_bundle.json").read_text() == art.read("bundle_json")
    bundle = read_bundle(out / "controller_bundle.json")
    assert bundle.certified is True and bundle.verdict == "robot"
    for stage in ("assemble", "reduce", "synth-observer", "synth-controller", "certify"):
        assert bundle.provenance[stage] == open_artifact(out / {"assemble": "model.h5", "reduce": "reduced.h5",
                                                                "synth-observer": "observer.h5",
                                                                "synth-controller": "controller.h5",
                                                                "certify": "certificate.h5"}[stage], stage).content_hash
    gains = json.loads((out / "gains.yaml").read_text())
    np.testing.assert_array_equal(bundle.L, gains["controller"]["L"])
    np.testing.assert_array_equal(bundle.K_o, gains["observer"]["K_o"])
    refs = json.loads((out / "controller_references.json").read_text())
    assert set(refs["scenarios"]) == {"point-to-point"}
    # the runtime replays the scenario's shaped s*: on the bundle's own design model the tip
    # follows the wanted trajectory (what simulate showed on the full plant)
    sc = refs["scenarios"]["point-to-point"]
    assert np.asarray(sc["s_star"]).shape == (len(sc["wanted"]) - 1, bundle.m_s)


def test_export_writes_every_format_beside_the_bundle(certified, capsys):
    config, out, _ = certified
    code, stdout, err = run_cli(capsys, "export", str(config), "--out", str(out), "--format", "c,matlab",
                                "--format", "sofa", "--format", "ros2")
    assert code == 0, err
    for names in FILES.values():
        for name in names:
            path = out / name
            assert path.stat().st_size > 0, name
            if path.suffix in (".h", ".c", ".py", ".yaml", ".m"):
                head = "\n".join(path.read_text().splitlines()[:3])
                assert "certified for the robot" in head and "NOT CERTIFIED" not in head, name
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]  # no temporary left behind
    from softtrack_cli.config import ExportSection
    from softtrack_cli.stages.export_stage import format_files

    assert {f: format_files(f, ExportSection()) for f in FILES} == FILES
    # same inputs: the stage is up to date, nothing is rewritten
    code, stdout, _ = run_cli(capsys, "export", str(config), "--out", str(out), "--format", "c,matlab,sofa,ros2")
    assert code == 0 and "is up to date" in stdout
    # a deleted export file is written again
    (out / "softtrack_sofa.py").unlink()
    code, stdout, _ = run_cli(capsys, "export", str(config), "--out", str(out), "--format", "c,matlab,sofa,ros2")
    assert code == 0 and "softtrack_sofa.py missing" in stdout and (out / "softtrack_sofa.py").is_file()


def test_export_refuses_an_unknown_format(certified, capsys):
    config, out, _ = certified
    code, _, err = run_cli(capsys, "export", str(config), "--out", str(out), "--format", "fortran")
    assert code == 2 and "--format 'fortran': not a format; formats are c, matlab, sofa, ros2" in err
    assert "Traceback" not in err


def test_check_compares_the_bundle(certified, tmp_path):
    _config, out, committed = certified
    result = check.compare_dirs(committed, out, CheckSection())
    assert result.passed
    keys = {e.key for e in result.entries if e.file == "controller_bundle.json"}
    assert {"observer.A_o", "controller.L", "shaping.M_inv", "signals.measured.offset", "certificate.verdict",
            "anti_windup.K_aw"} <= keys
    assert not any(k.startswith("provenance") for k in keys)
    tampered = tmp_path / "tampered"
    shutil.copytree(committed, tampered)
    doc = json.loads((tampered / "controller_bundle.json").read_text())
    doc["controller"]["L"][0][0] *= 1.0 + 1e-3
    (tampered / "controller_bundle.json").write_text(json.dumps(doc))
    result = check.compare_dirs(tampered, out, CheckSection())
    failed = [(e.file, e.key) for e in result.failures]
    assert failed == [("controller_bundle.json", "controller.L")]


def test_an_uncertified_design_is_refused_unless_allowed(certified, tmp_path, capsys):
    config, out, _ = certified
    data = yaml.safe_load(config.read_text())
    data["certify"] = {**data.get("certify", {}), "s_bar": 1.0e+3}   # no manifold inside c for that s̄
    bad = tmp_path / "beam.yaml"
    bad.write_text(yaml.safe_dump(data, sort_keys=False))
    work = tmp_path / "out"
    shutil.copytree(out, work)
    code, _, err = run_cli(capsys, "run", str(bad), "--out", str(work), "-q")
    assert code == 1 and "not certified" in err
    bundle = read_bundle(work / "controller_bundle.json")     # the bundle records the verdict
    assert bundle.certified is False
    with pytest.raises(InputError, match="NOT certified"):
        Controller.from_bundle(work / "controller_bundle.json")
    for name in [n for names in FILES.values() for n in names]:
        (work / name).unlink(missing_ok=True)
    code, _, err = run_cli(capsys, "export", str(bad), "--out", str(work), "--format", "c,ros2")
    assert code == 1 and "NOT certified for the robot" in err and "--allow-uncertified" in err
    assert "Traceback" not in err
    assert not (work / "softtrack_controller.c").exists() and not (work / "softtrack_controller.params.yaml").exists()
    code, _stdout, err = run_cli(capsys, "export", str(bad), "--out", str(work), "--format", "c,matlab,sofa,ros2",
                                "--allow-uncertified")
    assert code == 0, err
    for names in FILES.values():
        for name in names:
            path = work / name
            if path.suffix == ".mat":
                assert b"NOT CERTIFIED" in path.read_bytes()[:116], name
            else:
                assert "NOT CERTIFIED" in "\n".join(path.read_text().splitlines()[:3]), name
    assert "NOT CERTIFIED" in json.loads((work / "controller_bundle.json").read_text())["_about"]
