"""The two-cable finger (configs/finger.yaml, an imported mesh) through ``softtrack run``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from softtrack_cli.artifacts import open_artifact
from softtrack_cli.cli import main

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "finger.yaml"

ARTIFACTS = (
    "mesh.h5", "model.h5", "reduced.h5", "bound.h5", "observer.h5", "controller.h5",
    "gains.yaml", "simulation.h5", "metrics.yaml", "certificate.h5", "certificate.yaml",
)


#: the finger's whole pipeline (an imported mesh, two cables), about 13 s
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def finger(tmp_path_factory):
    import yaml

    out = tmp_path_factory.mktemp("finger") / "out"
    with pytest.raises(SystemExit) as info:
        main(["run", str(CONFIG), "--out", str(out), "-q"])
    cert = yaml.safe_load((out / "certificate.yaml").read_text())
    # exit 1 is the documented "not certified" verdict; anything else is a failure
    assert info.value.code == (0 if cert["certified_for_robot"] else 1)
    return out, cert


def test_every_artifact_is_written(finger):
    out, _ = finger
    for name in ARTIFACTS:
        assert (out / name).stat().st_size > 0, name


def test_designed_loop_is_stable_on_the_full_order_plants(finger):
    out, cert = finger
    ctl = open_artifact(out / "controller.h5", "synth-controller")
    assert ctl.read("spectral_radius_physical") < 1
    for plant in ("design_model", "accurate_plant"):
        assert cert["full_order"][plant]["spectral_radius"] < 1, plant


def test_two_cables_track_the_reachable_tip_targets(finger):
    import yaml

    out, _ = finger
    model = open_artifact(out / "model.h5", "assemble")
    metrics = yaml.safe_load((out / "metrics.yaml").read_text())
    axes = metrics["point-to-point"]["closed_loop"]["axes"]
    for axis in ("tip.x", "tip.z"):
        assert abs(axes[axis]["steady_state_error"]) < 1e-5, axis  # m
    assert metrics["push"]["closed_loop"]["push"]["recovered"]
    sim = open_artifact(out / "simulation.h5", "simulate")
    lo, hi = model.read("tension_min"), model.read("tension_max")
    for name in metrics:
        tension = sim.read(f"scenarios/{name}/closed_loop/tension")
        assert np.all(tension >= lo - 1e-12) and np.all(tension <= hi + 1e-12), name
