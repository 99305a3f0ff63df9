"""The ROS 2 export: a parameters file ``<node>: ros__parameters:`` with flat float64 arrays
and their rows and cols, parsed back with PyYAML (a YAML 1.1 reader, as strict about floats
as ROS 2's parser) and compared exactly with the bundle.

Test model: the beam of test_closed_loop.py with the model-following law.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from softtrack_cli.export.bundle import build_bundle
from softtrack_cli.export.ros2 import _float, write_ros2
from softtrack_cli.simulate.closed_loop import ActuatorLimits
from test_runtime import model_following_loop  # noqa: E402


@pytest.fixture(scope="module")
def mf_loop():
    return model_following_loop()


@pytest.fixture(scope="module")
def bundle(mf_loop):
    mech, _red, design = mf_loop
    b, _ = build_bundle(design, mech, ActuatorLimits.from_mechanical(mech), feedforward=None,
                        anti_windup="back-calculation", back_calculation_gain=1.0, shaping_enabled=False,
                        certified=True, verdict="robot", provenance={}, softtrack_version="0.1.0")
    return b


def flat_values(node):
    """Every leaf value; lists must hold scalars only (ROS 2 has no nested arrays)."""
    if isinstance(node, dict):
        for v in node.values():
            yield from flat_values(v)
    elif isinstance(node, list):
        assert all(not isinstance(v, (list, dict)) for v in node), node
        assert len({type(v) for v in node}) == 1, node  # one type per array
        yield node
    else:
        yield node


def test_parameters_parse_back_to_the_bundle_exactly(bundle, tmp_path):
    (path,) = write_ros2(bundle, tmp_path, "certified for the robot", node="trunk_controller")
    doc = yaml.safe_load(path.read_text())
    assert list(doc) == ["trunk_controller"] and list(doc["trunk_controller"]) == ["ros__parameters"]
    p = doc["trunk_controller"]["ros__parameters"]
    list(flat_values(p))
    for name in ("A_o", "B_o", "C_o", "K_o", "L", "L_star", "L_i", "A_s", "B_s", "C_s", "N_ff", "K_aw", "M_inv",
                 "CA_kappa", "tracked_from_measured"):
        entry = p[name]
        data = entry["data"]
        assert all(isinstance(v, float) for v in data), name   # doubles, not strings or ints
        assert len(data) == entry["rows"] * entry["cols"], name
        np.testing.assert_array_equal(np.reshape(data, (entry["rows"], entry["cols"])), getattr(bundle, name), name)
    assert p["h"] == bundle.h and p["preview"] == bundle.preview and p["certified_for_robot"] is True
    assert p["measured"]["names"] == list(bundle.measured.names)
    np.testing.assert_array_equal(p["measured"]["offset"], bundle.measured.offset)
    np.testing.assert_array_equal(p["tension_max"], bundle.tension_max)
    assert p["feedforward"] is True and p["has_exact_inverse"] is True
    assert path.read_text().startswith("# softtrack controller parameters for ROS 2: certified for the robot")


def test_missing_matrices_are_flagged_not_empty(bundle, tmp_path):
    """ROS 2 cannot type an empty array: a design without feedforward or exact inverse leaves
    those matrices out and says so."""
    b = dataclasses.replace(bundle, N_ff=None, shaping="offline", anti_windup="none", certified=False,
                            verdict="none")
    (path,) = write_ros2(b, tmp_path, "WARNING: NOT CERTIFIED for the robot")
    p = yaml.safe_load(path.read_text())["softtrack_controller"]["ros__parameters"]
    assert p["feedforward"] is False and p["has_exact_inverse"] is False and p["has_K_aw"] is False
    assert "N_ff" not in p and "M_inv" not in p and p["certified_for_robot"] is False
    assert "NOT CERTIFIED" in path.read_text().splitlines()[0]


@pytest.mark.parametrize("x", [1e-5, 1e16, -3.0, 0.1, 5e-324, 1.7976931348623157e308, -0.0])
def test_floats_read_back_as_the_same_double(x):
    text = _float(x)
    assert "." in text.partition("e")[0]
    value = yaml.safe_load(text)
    assert isinstance(value, float) and value == x
