"""Wanted trajectories (simulate/trajectories.py) and trajectory files (trajectory_io.py).

Shapes are checked on their definitions (radius, period, the Lissajous ratio), the lead-in on
its C² join, the waypoint spline on its limits and its waypoints, resampling on polynomials it
must reproduce exactly; every file format round-trips, and malformed files are refused with
the place (line, column, array) and, through the CLI, exit 2.
"""

from __future__ import annotations

import numpy as np
import pytest

from softtrack_cli.errors import InputError
from softtrack_cli.simulate import trajectories as tr
from softtrack_cli.simulate.scenarios import trajectory_scenario
from softtrack_cli.trajectory_io import read_trajectory

H = 0.04


def test_lead_in_joins_rest_to_the_path_with_continuous_velocity_and_acceleration():
    path, (p0, v0, a0) = tr.circle_path(0.003, 2.0, 1.0, H, centre=(0.001, -0.002))
    lead = tr.lead_in(p0, v0, a0, 0.8, H)
    full = np.vstack([np.zeros((3, 2)), lead, path])
    np.testing.assert_array_equal(lead[0], 0.0)
    # the sampled velocity has no jump at the join (smaller than its change one sample on)
    v = np.diff(full, axis=0) / H
    j = 3 + lead.shape[0]
    assert np.abs(v[j] - v[j - 1]).max() <= 1.5 * np.abs(v[j + 1] - v[j]).max()
    # the quintic's own end conditions (position, velocity, acceleration), from its samples:
    # fit the degree-5 polynomial through them and evaluate it and its derivatives at T
    T = lead.shape[0] * H
    tk = np.arange(lead.shape[0]) * H
    for d in range(2):
        c = np.polyfit(tk, lead[:, d], 5)
        np.testing.assert_allclose(np.polyval(c, T), p0[d], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.polyval(np.polyder(c), T), v0[d], rtol=1e-7, atol=1e-10)
        np.testing.assert_allclose(np.polyval(np.polyder(c, 2), T), a0[d], rtol=1e-5, atol=1e-8)
        np.testing.assert_allclose(np.polyval(np.polyder(c), 0.0), 0.0, atol=1e-10)


def test_shapes_are_what_they_say():
    path, _ = tr.circle_path(0.004, 1.0, 2.0, H, centre=(0.0, 0.0))
    np.testing.assert_allclose(np.linalg.norm(path, axis=1), 0.004, rtol=1e-12)
    np.testing.assert_allclose(path[0], path[int(round(1.0 / H))], atol=1e-15)   # one period
    f8, (p0, v0, _) = tr.figure8_path((0.005, 0.0025), 4.0, 1.0, H)
    t = np.arange(f8.shape[0]) * H
    np.testing.assert_allclose(f8[:, 1], 0.0025 * np.sin(2 * (2 * np.pi / 4.0) * t), atol=1e-15)
    np.testing.assert_allclose(v0, [0.005 * 2 * np.pi / 4, 0.0025 * 4 * np.pi / 4])
    mv = tr.move_path(np.zeros(3), [0.005, 0.0, -0.001], 0.2, 1.0, H)
    np.testing.assert_array_equal(mv[0], 0.0)
    np.testing.assert_allclose(mv[5:], np.tile([0.005, 0.0, -0.001], (mv.shape[0] - 5, 1)), rtol=1e-15)
    s = tr.minimum_jerk(np.linspace(0, 1, 1001))
    ds = np.gradient(s, 1e-3)
    assert abs(ds.max() - tr.MINJERK_PEAK_SPEED) < 1e-4
    with pytest.raises(InputError, match="Nyquist"):
        tr.sine_path(0.001, 20.0, 1.0, H)


def test_waypoints_meet_their_limits_and_pass_through_the_waypoints():
    pts = np.array([[0, 0, 0], [0.004, 0, 0], [0.004, 0.003, 0], [0, 0, 0]], float)
    path = tr.waypoint_path(pts, H, max_speed=0.02, max_acceleration=0.5)
    v = np.linalg.norm(np.diff(path, axis=0), axis=1) / H
    assert v.max() <= 0.02 * 1.02
    np.testing.assert_allclose(path[-1], pts[-1], atol=1e-12)
    times = [0.0, 0.48, 1.0, 1.52]                       # on samples of h = 0.04 s
    timed = tr.waypoint_path(pts, H, times=times)
    for t, p in zip(times, pts):
        np.testing.assert_allclose(timed[int(round(t / H))], p, atol=1e-12)
    with pytest.raises(InputError, match=r"segment 0 → 1 reaches .* above max_speed"):
        tr.waypoint_path(pts, H, times=times, max_speed=0.001)
    with pytest.raises(InputError, match="increase strictly"):
        tr.waypoint_path(pts, H, times=[0.0, 0.5, 0.5, 1.0])


def test_resampling_keeps_samples_at_h_and_reproduces_cubics():
    t = np.arange(50) * H
    Y = np.column_stack([np.sin(t), t])
    np.testing.assert_array_equal(tr.resample(t, Y, H), Y)
    tc = np.sort(np.random.default_rng(0).uniform(0, 2.0, 40))
    tc[0], tc[-1] = 0.0, 2.0
    cub = 1.0 - 2 * tc + 0.5 * tc ** 2 - 0.3 * tc ** 3
    out = tr.resample(tc, cub, H)[:, 0]
    tk = np.arange(out.size) * H
    np.testing.assert_allclose(out, 1.0 - 2 * tk + 0.5 * tk ** 2 - 0.3 * tk ** 3, rtol=0, atol=1e-12)
    with pytest.raises(InputError, match=r"sample 3 \(t = 0.1 s\)"):
        tr.resample([0, 0.05, 0.1, 0.1, 0.2], np.zeros(5), H)


def test_a_path_placed_on_the_tracked_outputs():
    names = ("tip.x", "tip.y", "tip.z", "saddle")
    path, start = tr.figure8_path((0.005, 0.0025), 4.0, 1.0, H)
    sc = trajectory_scenario(names, ["tip.x", "tip.y"], path, H, start_state=start, lead=0.2,
                             lead_in=0.0, name="f8")
    assert sc.start == 5 and sc.wanted.shape == (5 + path.shape[0], 4)
    np.testing.assert_array_equal(sc.wanted[5:, :2], path)
    np.testing.assert_array_equal(sc.wanted[:, 2:], 0.0)
    with pytest.raises(InputError, match="'tip.w' is not a tracked output"):
        trajectory_scenario(names, ["tip.w", "tip.y"], path, H, name="bad")
    circ, cstart = tr.circle_path(0.003, 2.0, 1.0, H)
    with pytest.raises(InputError, match="not at rest: give it a lead_in"):
        trajectory_scenario(names, ["tip.x", "tip.y"], circ, H, start_state=cstart, lead_in=0.0)


# ----------------------------------------------------------------------------------------
# Files
# ----------------------------------------------------------------------------------------
def _series():
    t = np.arange(30) * 0.05 + 1.0
    return t, {"tip.x": 1e-3 * np.sin(t), "tip.y": 1e-3 * np.cos(t)}


def test_every_format_round_trips(tmp_path):
    import h5py

    t, cols = _series()
    csv = tmp_path / "traj.csv"
    lines = ["# a trajectory", "t, tip.x, tip.y"] + [f"{float(a)!r}, {float(b)!r}, {float(c)!r}" for a, b, c in zip(t, cols["tip.x"], cols["tip.y"])]
    csv.write_text("\n".join(lines) + "\n")
    npz = tmp_path / "traj.npz"
    np.savez(npz, t=t, **cols)
    h5 = tmp_path / "traj.h5"
    with h5py.File(h5, "w") as f:
        g = f.create_group("run")
        g["t"] = t
        for k, v in cols.items():
            g[k] = v
    for path, kw in ((csv, {}), (npz, {}), (h5, {"group": "run"})):
        tt, got = read_trajectory(path, **kw)
        np.testing.assert_array_equal(tt, t - t[0])
        for k in cols:
            np.testing.assert_array_equal(got[k], cols[k])
    # units: the same data in mm and ms
    csv_mm = tmp_path / "mm.csv"
    csv_mm.write_text("t,tip.x\n" + "\n".join(f"{float(1e3 * a)!r},{float(1e3 * b)!r}" for a, b in zip(t, cols["tip.x"])))
    tt, got = read_trajectory(csv_mm, time_unit="ms", length_unit="mm")
    np.testing.assert_allclose(tt, t - t[0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(got["tip.x"], cols["tip.x"], rtol=1e-15)


@pytest.mark.parametrize("body, message", [
    ("t,tip.x\n0,1\n0.1,2\n0.1,3\n", r"line 4, column 't' has t = 0.1 s after 0.1 s"),
    ("t,tip.x\n0,1\n0.1,nan\n", r"tip.x is nan at line 3, column 'tip.x'"),
    ("t,tip.x\n0,1\n0.1,abc\n", r"line 3, column 'tip.x': 'abc' is not a number"),
    ("t,tip.x\n0,1\n0.1\n", r"line 3: 1 values for the 2 columns"),
    ("time,tip.x\n0,1\n0.1,2\n", r"no time column 't'"),
])
def test_malformed_csv_is_refused_with_its_place(tmp_path, body, message):
    p = tmp_path / "bad.csv"
    p.write_text(body)
    with pytest.raises(InputError, match=message):
        read_trajectory(p)


def test_malformed_arrays_are_refused_with_their_name(tmp_path):
    p = tmp_path / "bad.npz"
    np.savez(p, t=np.array([0.0, 0.1, 0.2]), **{"tip.x": np.zeros(2)})
    with pytest.raises(InputError, match=r"array 'tip.x' has 2 samples"):
        read_trajectory(p)
    good = tmp_path / "good.npz"
    np.savez(good, t=np.array([0.0, 0.1, 0.2]), **{"tip.x": np.zeros(3)})
    with pytest.raises(InputError, match="unknown length unit 'furlong'"):
        read_trajectory(good, length_unit="furlong")
    with pytest.raises(InputError, match="cannot tell the trajectory format"):
        (tmp_path / "x.dat").write_text("t\n")
        read_trajectory(tmp_path / "x.dat")
