"""The workspace sweep's pure parts: the static reach (a linear program) and the bisection."""

from __future__ import annotations

import numpy as np
import pytest

from softtrack_cli.errors import InputError
from softtrack_cli.simulate.closed_loop import ActuatorLimits
from softtrack_cli.simulate.scenarios import linear_reach
from softtrack_cli.simulate.workspace_sweep import (
    Trial,
    bisect_reach,
    plane_directions,
    static_reach,
)


def _diagonal_reach(g, lo, hi, d):
    """Closed form for a diagonal gain: each row alone, ``max g_i u_i / d_i`` over its bound."""
    out = np.inf
    for gi, a, b, di in zip(g, lo, hi, d):
        if di == 0:
            continue  # the row is held at 0: u_i = 0 does it, and it couples nothing
        out = min(out, max(gi * a / di, gi * b / di))
    return out


@pytest.mark.parametrize("angle", [0.0, 30.0, 45.0, 100.0, 200.0, 315.0])
def test_static_reach_diagonal_gain_closed_form(angle):
    g = np.array([0.04, -0.025, 0.002])
    lo, hi = np.array([-0.1, -0.3, -0.2]), np.array([1.4, 0.9, 0.5])
    t = np.radians(angle)
    d = np.array([np.cos(t), np.sin(t), 0.0])
    r = static_reach(np.diag(g), lo, hi, d)
    assert r == pytest.approx(_diagonal_reach(g, lo, hi, d), rel=1e-9)


def test_static_reach_trunk_like_coupling_closed_form():
    """Four cables at 90°: x = g(u1 − u3), y = g(u2 − u4), z = −c Σu held at 0, u in [a, b].

    Along x with y = z = 0: u2 = u4, u1 + u3 = −2u2 =: s in [−2b, −2a]; u1 − u3 is at most
    min(s − 2a, 2b − s), largest at s = clip(a + b, −2b, −2a).
    """
    g, c, a, b = 0.042, 0.0018, -0.1, 1.4
    G = np.array([[g, 0, -g, 0], [0, g, 0, -g], [-c, -c, -c, -c]])
    s = np.clip(a + b, -2 * b, -2 * a)
    expected = g * min(s - 2 * a, 2 * b - s)
    box = (np.full(4, a), np.full(4, b))
    assert static_reach(G, *box, np.array([1.0, 0.0, 0.0])) == pytest.approx(expected, rel=1e-9)
    assert static_reach(G, *box, np.array([0.0, -1.0, 0.0])) == pytest.approx(expected, rel=1e-9)
    # a symmetric box (a = −b): s = 0, the reach 2 g b; z free, the projection g (b − a)
    assert static_reach(G, -box[1], box[1], np.array([1.0, 0, 0])) == pytest.approx(2 * g * b, rel=1e-9)
    assert static_reach(G, *box, np.array([1.0, 0, 0]), free=(1, 2)) == pytest.approx(g * (b - a), rel=1e-9)


def test_static_reach_with_other_rows_free_is_the_projection_reach():
    """With only the tip row along an axis constrained, the LP is the separable maximum of
    ``linear_reach`` (an independent formula)."""
    rng = np.random.default_rng(3)
    G = rng.standard_normal((4, 4)) * 0.03
    limits = ActuatorLimits(np.full(4, 0.1), np.zeros(4), np.full(4, 1.5))
    names = ("tip.x", "tip.y", "tip.z", "saddle")
    for axis in range(3):
        e = np.eye(4)[axis]
        r = static_reach(G, limits.u_min, limits.u_max, e, free=[i for i in range(4) if i != axis])
        assert r == pytest.approx(linear_reach(G, limits, np.eye(3)[axis], names), rel=1e-9)
        # holding the other rows at 0 can only shrink it
        assert static_reach(G, limits.u_min, limits.u_max, e, free=(3,)) <= r * (1 + 1e-12)


def test_static_reach_refuses_bad_input():
    with pytest.raises(InputError, match="contain 0"):
        static_reach(np.eye(2), np.array([0.1, -1]), np.ones(2), np.array([1.0, 0]))
    with pytest.raises(InputError, match="zero on every constrained row"):
        static_reach(np.eye(2), -np.ones(2), np.ones(2), np.array([0.0, 1.0]), free=(1,))
    with pytest.raises(InputError, match="2×2"):
        static_reach(np.eye(2), -np.ones(3), np.ones(2), np.array([1.0, 0]))


def test_plane_directions():
    d = plane_directions(8)
    assert d.shape == (8, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    np.testing.assert_allclose(np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 360, 45.0 * np.arange(8), atol=1e-12)
    with pytest.raises(InputError):
        plane_directions(0)


def _threshold_test(limit, calls):
    def test(r):
        calls.append(r)
        return Trial(r, r <= limit, None if r <= limit else f"over {limit}")
    return test


@pytest.mark.parametrize("limit", [0.0031, 0.0105, 0.0199])
def test_bisect_reach_brackets_the_threshold(limit):
    calls: list[float] = []
    lo, hi, steps = 0.002, 0.02, 6
    out = bisect_reach(_threshold_test(limit, calls), lo, hi, steps, hi_reason="top")
    assert len(calls) == steps and lo not in calls and hi not in calls
    assert out.reach <= limit < out.failed
    assert out.failed - out.reach == pytest.approx((hi - lo) / 2 ** steps, rel=1e-12)
    assert out.reason == ("top" if out.failed == hi else f"over {limit}")
    assert [t.reach for t in out.trials] == calls


def test_bisect_reach_when_nothing_passes_tests_lo():
    calls: list[float] = []
    out = bisect_reach(_threshold_test(0.001, calls), 0.002, 0.02, 3, hi_reason="top")
    assert out.reach is None and out.failed == 0.002 and calls[-1] == 0.002 and len(calls) == 4
    calls.clear()
    out = bisect_reach(_threshold_test(0.0025, calls), 0.002, 0.02, 3, hi_reason="top")
    assert out.reach == 0.002 and calls[-1] == 0.002 and out.failed == pytest.approx(0.002 + 0.018 / 8)


def test_bisect_reach_refuses_bad_bracket():
    with pytest.raises(InputError):
        bisect_reach(lambda r: Trial(r, True), 0.02, 0.01, 3, hi_reason="x")
    with pytest.raises(InputError):
        bisect_reach(lambda r: Trial(r, True), 0.01, 0.02, 0, hi_reason="x")
