"""Checks first (softtrack_cli/preflight.py): what the config alone decides is refused before
any stage computes or writes anything, with the key to change; the order search skips
inadmissible orders with their reason; default scenarios fit the robot's reach."""

from __future__ import annotations

import numpy as np
import pytest

from softtrack_cli.errors import DesignImpossibleError
from softtrack_cli.preflight import refusals
from softtrack_cli.config import PipelineConfig
from test_cli import beam_config, run_cli  # noqa: E402


@pytest.mark.parametrize("changes, key, words", [
    ({"assemble.tracked": ["tip.x", "tip.y", "tip.z", "cable1", "cable2"]}, "assemble -> tracked",
     "5 tracked outputs for 4 cables"),
    ({"assemble.measured": ["tip.x", "tip.y", "tip.z"]}, "assemble -> measured",
     "not detectable with fewer than 4 measured"),
    ({"reduce.order": 4, "reduce.candidate_orders": [4]}, "reduce -> order", "needs r > m"),
    ({"controller.reference": "decoupled", "reduce.order": 10}, "reduce -> order",
     "a multiple of the 4 tracked outputs"),
    ({"simulate.point_to_point.targets": [[0.5, 0.0, 0.0]]}, "simulate -> point_to_point -> targets",
     "farther than the body is long"),
])
def test_each_config_only_refusal_comes_before_anything_is_written(tmp_path, capsys, changes, key, words):
    cfg = beam_config(tmp_path, **changes)
    for command in ("run", "assemble"):
        out = tmp_path / f"out-{command}"
        code, _, err = run_cli(capsys, command, str(cfg), "--out", str(out))
        assert code == 2, err
        assert f"[{key}]" in err and words in err and "Traceback" not in err
        assert not out.exists() or not any(out.iterdir())


def test_a_good_config_has_no_refusal_and_all_refusals_are_reported_together(tmp_path):
    import yaml

    from softtrack_cli.config import load_config

    cfg, _ = load_config(beam_config(tmp_path))
    assert refusals(cfg) == []
    bad, _ = load_config(beam_config(tmp_path, **{"assemble.measured": ["tip.x"], "reduce.order": 3,
                                                   "reduce.candidate_orders": [3]}))
    keys = [r.key for r in refusals(bad)]
    assert "assemble -> measured" in keys and "reduce -> order" in keys


def test_order_auto_skips_an_unstable_design_model_and_takes_the_next_order():
    """A design reducer whose model at r = 8 is unstable (as IRKA's can be at one order): the
    search must not return it when r = 10 is admissible, and must say why 8 was skipped."""
    import dataclasses

    from test_descriptor import chain_model
    from softtrack_cli.model.descriptor import DiscreteSystem
    from softtrack_cli.reduction.irka import irka
    from softtrack_cli.reduction.order import select_order
    from softtrack_cli.reduction.projection import make_reduced_model
    from softtrack_cli.stages.reduce_stage import _admissibility

    system = DiscreteSystem(chain_model(n=12, m=2))

    def reducer(r):
        res = irka(system, r)
        return make_reduced_model(system, res.V, res.W, "irka", design="backward-euler")

    def design(r):
        rm = reducer(r)
        return dataclasses.replace(rm, A=1.5 * rm.A) if r == 8 else rm   # unstable at r = 8

    sel = select_order(system, [8, 10, 12], reducer, h2_tol=0.5, dc_rtol=0.5, damping_threshold=1e-9,
                       stop_at_first=True,
                       admissible=_admissibility(design))
    rows = {row.r: row for row in sel.table}
    if not rows[8].inadmissible:
        pytest.fail(f"r = 8 should meet criteria 1-3 on this chain and be skipped: {rows[8]}")
    assert sel.order == 10
    assert rows[8].verdict.startswith("skipped: its design model is unstable")
    assert rows[10].passes and rows[10].inadmissible is None


def test_default_scenarios_are_scaled_to_the_reach():
    from softtrack_cli.simulate.closed_loop import ActuatorLimits
    from softtrack_cli.simulate.scenarios import linear_reach, robot_scaled_targets

    names = ("tip.x", "tip.y", "tip.z")
    G = np.array([[2e-3, -2e-3], [0.0, 0.0], [-1e-4, -1e-4]])      # m/N: a 2-cable finger bending in x
    lim = ActuatorLimits(np.array([0.5, 0.5]), np.zeros(2), np.array([2.0, 2.0]))
    sc = robot_scaled_targets(G, lim, names, tip_compliance=np.diag([0.01, 0.02, 0.001]))
    reach_x = min(linear_reach(G, lim, [1, 0, 0], names), linear_reach(G, lim, [-1, 0, 0], names))
    np.testing.assert_allclose(sc["targets"][0], [0.1 * reach_x, 0, 0])
    assert sc["axis"] == "x" and sc["targets"][1][2] > 0 and sc["targets"][1][1] == 0
    # every default target is statically reachable within the limits along its direction
    for t in sc["targets"]:
        d = t / np.linalg.norm(t)
        assert np.linalg.norm(t) <= 0.11 * linear_reach(G, lim, d, names)
