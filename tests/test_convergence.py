"""The convergence report: observed order, Richardson, the command and assemble's error line
(method.md §2c)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from softtrack_cli.artifacts import open_artifact
from softtrack_cli.cli import main
from softtrack_cli.fem.convergence import convergence_estimate, observed_order, richardson

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


@pytest.mark.parametrize("p", [1.0, 2.0, 4.0])
@pytest.mark.parametrize("h", [np.array([0.4, 0.2, 0.1]), np.array([0.3, 0.2, 0.12])])
def test_observed_order_and_richardson_recover_a_power_law(p, h):
    f = 3.0 + 0.7 * h**p
    assert observed_order(h, f) == pytest.approx(p, rel=1e-9)
    assert richardson(h, f, p) == pytest.approx(3.0, rel=1e-12)
    est = convergence_estimate(h, f, "P1")
    assert est.order_observed and est.estimate == pytest.approx(3.0, rel=1e-10)


def test_two_meshes_or_no_monotone_trend_fall_back_on_the_theory():
    h = np.array([0.2, 0.1])
    est = convergence_estimate(h, 5.0 + h**4, "P2")
    assert not est.order_observed and est.order == 4.0 and est.estimate == pytest.approx(5.0, rel=1e-12)
    wiggle = convergence_estimate(np.array([0.4, 0.2, 0.1]), np.array([1.0, 0.9, 0.95]), "P1")
    assert not wiggle.order_observed and wiggle.order == 2.0


def beam_config(tmp_path: Path, **convergence) -> Path:
    data = yaml.safe_load((CONFIGS / "beam.yaml").read_text())
    data["mesh"]["box"]["divisions"] = [8, 1, 1]
    data["convergence"] = {"p1_refinements": [1, 2], "p2_refinements": [1, 2], **convergence}
    data.pop("output_dir", None)
    path = tmp_path / "beam.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_convergence_command_writes_the_report_and_assemble_states_the_error(tmp_path, capsys):
    config = beam_config(tmp_path)
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as info:
        main(["convergence", str(config), "--out", str(out)])
    assert info.value.code == 0, capsys.readouterr().err
    report = open_artifact(out / "convergence.h5", "convergence")
    elements = list(report.read("element"))
    assert elements == ["P1", "P1", "P2", "P2"]
    freqs = report.read("frequencies_hz")
    dofs = report.read("n_dofs")
    # P2 on a mesh has the DOFs of P1 on the mesh twice as fine, and is closer to the estimate
    assert dofs[2] == dofs[1]
    err = np.abs(report.read("frequency_error")[:, 0])
    assert err[2] < err[1] and err[3] < err[2]
    ref = report.read("reference/frequencies_hz")
    assert "P2" in str(report.read("reference/method"))
    assert np.all(freqs[:, 0] > ref[0])  # both elements converge from above (stiffer)
    assert (out / "convergence.png").stat().st_size > 0
    # assemble finds the current report and states the model's error against it
    for stage in ("mesh", "assemble"):
        with pytest.raises(SystemExit) as info:
            main([stage, str(config), "--out", str(out)])
        assert info.value.code == 0
    stdout = capsys.readouterr().out
    assert "discretisation error of the first natural frequency" in stdout
    model = open_artifact(out / "model.h5", "assemble")
    assert int(model.read("discretisation_error/available")) == 1
    recorded = float(model.read("discretisation_error/relative_error")[0])
    assert recorded == pytest.approx(err[0], rel=1e-9)  # the default config is P1 at refinement 1
    # another material: the report no longer applies, and assemble says why
    data = yaml.safe_load(config.read_text())
    data["material"]["young_modulus"] = 2 * data["material"].get("young_modulus", 450e3)
    config.write_text(yaml.safe_dump(data))
    for stage in ("mesh", "assemble"):
        with pytest.raises(SystemExit) as info:
            main([stage, str(config), "--out", str(out)])
        assert info.value.code == 0
    stdout = capsys.readouterr().out
    assert "discretisation error not known" in stdout and "material" in stdout
    assert int(open_artifact(out / "model.h5", "assemble").read("discretisation_error/available")) == 0


def test_bad_convergence_config_is_refused_with_its_key(tmp_path, capsys):
    config = beam_config(tmp_path, p1_refinements=[2, 1])
    with pytest.raises(SystemExit) as info:
        main(["convergence", str(config), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "[convergence" in err and "increasing" in err and "Traceback" not in err
    config = beam_config(tmp_path, marker="nose")
    with pytest.raises(SystemExit) as info:
        main(["convergence", str(config), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "[convergence -> marker]" in err and "nose" in err
