"""The paper's design path on the trunk is not safe on the robot, and softtrack says so (method.md §8).

``configs/trunk_paper.yaml``: backward-Euler design model at r = 8, η measured on that model.
The loop is certified on the design model, but its spectral radius on the same body
integrated accurately is much closer to 1 (spillover of the bending mode that backward Euler
over-damps), with the default solver's gains and with Clarabel's (which can land above 1).
The verdict must say that the certificate covers the design model only, and ``run`` must
exit 1 (a failing verdict).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from softtrack_cli.cli import main

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "trunk_paper.yaml"


def run_until_certify(config: Path, out: Path) -> dict:
    with pytest.raises(SystemExit) as info:
        main(["run", str(config), "--out", str(out), "-q", "--until", "certify"])
    assert info.value.code == 1
    cert = yaml.safe_load((out / "certificate.yaml").read_text())
    assert cert["verdict"] == "design-model"
    assert not cert["certified_for_robot"]
    assert cert["full_order"]["design_model"]["verified"]
    assert cert["full_order"]["design_model"]["spectral_radius"] < 0.95
    return cert


@pytest.mark.slow
def test_backward_euler_design_is_certified_on_the_model_only(tmp_path):
    cert = run_until_certify(CONFIG, tmp_path / "out")
    rho_design = cert["full_order"]["design_model"]["spectral_radius"]
    rho_robot = cert["full_order"]["accurate_plant"]["spectral_radius"]
    assert rho_robot > rho_design + 0.03


@pytest.mark.slow
def test_clarabel_gains_on_the_paper_path_are_refused_for_the_robot_too(tmp_path):
    """Clarabel's gains on the same path: certified on the design model only, and the robot's
    radius well above the design model's. The controller LMI's optimum is flat, so where the
    robot's radius lands moves with where the solver stops: 0.978 with the default solver,
    1.046 with Clarabel on the reference machine, so equally valid designs straddle 1 and
    "unstable" is not something any design of this path must be. The refusal and the
    spillover are."""
    config = tmp_path / "trunk_paper_clarabel.yaml"
    data = yaml.safe_load(CONFIG.read_text())
    data["controller"] = {"solver": "clarabel", "condition_bound": 1.0e5}
    config.write_text(yaml.safe_dump(data))
    cert = run_until_certify(config, tmp_path / "out")
    rho_design = cert["full_order"]["design_model"]["spectral_radius"]
    rho_robot = cert["full_order"]["accurate_plant"]["spectral_radius"]
    assert rho_robot > rho_design + 0.03
