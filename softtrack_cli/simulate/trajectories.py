"""Wanted trajectories of the tracked outputs: shapes, moves, waypoints, resampled series.

Every builder returns samples ``p_k = p(k h)`` of a path in ``d`` output coordinates (m),
``k = 0 … n``, relative to the robot's rest output (where ``p = 0``). A path that does not
start at rest is joined to rest by :func:`lead_in`, a quintic that leaves rest with zero
velocity and acceleration and arrives with the path's own position, velocity and
acceleration (C² everywhere), so that the shaped reference input (:mod:`~softtrack_cli.lmi.
shaping`, whose inverse differentiates the trajectory once per sample of preview) has no jump
that the trajectory itself does not ask for.

Shapes (``centre`` is the offset of the shape's centre from rest, m):

- :func:`sine_path`: ``centre + a sin(2π f t)`` along one coordinate;
- :func:`circle_path`: ``centre + R (cos θ, sin θ)``, ``θ = 2π t / period``, in a plane of two
  coordinates, ``repetitions`` times round;
- :func:`figure8_path`: the Lissajous 1:2 curve ``centre + (a sin θ, b sin 2θ)``;
- :func:`move_path`: a minimum-jerk point-to-point move ``p₀ + (p₁ − p₀) s(τ)``,
  ``s = 10τ³ − 15τ⁴ + 6τ⁵``, ``τ = t / T``: zero velocity and acceleration at both ends;
- :func:`waypoint_path`: waypoints joined by a C² cubic spline with zero velocity at both
  ends, under speed and acceleration limits (the times are given and checked, or chosen from
  the limits);
- :func:`resample`: a time series (from a file) resampled at ``h`` by a C² cubic spline through
  its samples (scipy ``CubicSpline``, not-a-knot ends); a series already sampled at ``h`` is
  taken as it is.

All of it is pure numerics: files are read by :mod:`softtrack_cli.trajectory_io`.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

#: Peak speed of the minimum-jerk profile per unit distance and time: ``max ṡ = 15/8``.
MINJERK_PEAK_SPEED = 15.0 / 8.0
#: Peak acceleration of the minimum-jerk profile: ``max |s̈| = 10/√3``.
MINJERK_PEAK_ACCELERATION = 10.0 / np.sqrt(3.0)
#: Two sample spacings agree (a series already at ``h``) to this relative tolerance.
SAMPLING_RTOL = 1e-9
#: Dense evaluation per sample used to check a spline's speed and acceleration limits.
LIMIT_CHECK_OVERSAMPLING = 8
#: The waypoint timing from the limits is stretched until the spline meets them; at most this
#: many rounds (each scales every segment by the worst ratio; two rounds suffice in practice).
TIMING_ROUNDS = 8


def _n(duration: float, h: float, what: str) -> int:
    if not (np.isfinite(duration) and duration > 0):
        raise InputError(f"{what} must be a positive duration, got {duration!r} s")
    if not (np.isfinite(h) and h > 0):
        raise InputError(f"the sampling step h must be positive, got {h!r} s")
    return max(1, int(round(duration / h)))


def _vec(value, d: int, what: str) -> np.ndarray:
    v = np.asarray(value, float).reshape(-1)
    if v.shape != (d,) or not np.all(np.isfinite(v)):
        raise InputError(f"{what} must be {d} finite numbers, got {np.asarray(value).tolist()}")
    return v


def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    """``s(τ) = 10τ³ − 15τ⁴ + 6τ⁵`` on ``[0, 1]``, 0 before, 1 after."""
    t = np.clip(np.asarray(tau, float), 0.0, 1.0)
    return t ** 3 * (10.0 - 15.0 * t + 6.0 * t * t)


def lead_in(p1: np.ndarray, v1: np.ndarray, a1: np.ndarray, duration: float,
            h: float) -> np.ndarray:
    """From rest to ``(p₁, v₁, a₁)`` in ``duration`` s: the quintic with zero position, velocity
    and acceleration at ``t = 0`` and the given ones at ``t = duration``.

    Parameters
    ----------
    p1, v1, a1 : (d,) float
        Position (m), velocity (m/s), acceleration (m/s²) to arrive with.
    duration : float, s
        Rounded to a whole number of periods ``n h``.
    h : float, s

    Returns
    -------
    (n, d) float
        Samples ``k = 0 … n−1`` (the path's own sample ``n`` follows).
    """
    n = _n(duration, h, "lead_in")
    T = n * h
    p1, v1, a1 = (np.asarray(x, float).reshape(1, -1) for x in (p1, v1, a1))
    # p(t) = c3 t³ + c4 t⁴ + c5 t⁵ with p, ṗ, p̈ given at T
    Mx = np.array([[T ** 3, T ** 4, T ** 5],
                   [3 * T ** 2, 4 * T ** 3, 5 * T ** 4],
                   [6 * T, 12 * T ** 2, 20 * T ** 3]])
    coef = np.linalg.solve(Mx, np.vstack([p1, v1, a1]))          # (3, d)
    t = (np.arange(n) * h)[:, None]
    return t ** 3 * coef[0] + t ** 4 * coef[1] + t ** 5 * coef[2]


def sine_path(amplitude: float, frequency: float, duration: float, h: float, *,
              centre: float = 0.0) -> tuple[np.ndarray, tuple]:
    """``centre + a sin(2π f t)``, (n+1, 1), and its start ``(p, v, a)`` at ``t = 0``."""
    if not (np.isfinite(frequency) and 0 < frequency < 0.5 / h):
        raise InputError(f"sine frequency must lie in (0, {0.5 / h:g}) Hz (Nyquist), got {frequency!r}")
    if not (np.isfinite(amplitude) and amplitude > 0):
        raise InputError(f"sine amplitude must be positive, got {amplitude!r} m")
    n = _n(duration, h, "sine duration")
    w = 2 * np.pi * frequency
    t = np.arange(n + 1) * h
    p = (centre + amplitude * np.sin(w * t))[:, None]
    return p, (np.array([centre]), np.array([amplitude * w]), np.array([0.0]))


def circle_path(radius: float, period: float, repetitions: float, h: float, *,
                centre=(0.0, 0.0)) -> tuple[np.ndarray, tuple]:
    """``centre + R (cos θ, sin θ)``, ``θ = 2πt/period``, (n+1, 2), and its start ``(p, v, a)``."""
    if not (np.isfinite(radius) and radius > 0):
        raise InputError(f"circle radius must be positive, got {radius!r} m")
    c = _vec(centre, 2, "circle centre")
    n = _n(period * repetitions, h, "circle period × repetitions")
    w = 2 * np.pi / period
    t = np.arange(n + 1) * h
    p = c[None, :] + radius * np.column_stack([np.cos(w * t), np.sin(w * t)])
    return p, (c + [radius, 0.0], np.array([0.0, radius * w]), np.array([-radius * w * w, 0.0]))


def figure8_path(size, period: float, repetitions: float, h: float, *,
                 centre=(0.0, 0.0)) -> tuple[np.ndarray, tuple]:
    """The Lissajous 1:2 figure-8 ``centre + (a sin θ, b sin 2θ)``, (n+1, 2), and its start.

    ``size = (a, b)``: the half-widths along the first and second coordinate, m.
    """
    a, b = _vec(size, 2, "figure-8 size")
    if a <= 0 or b <= 0:
        raise InputError(f"figure-8 size must be positive, got {[a, b]} m")
    c = _vec(centre, 2, "figure-8 centre")
    n = _n(period * repetitions, h, "figure-8 period × repetitions")
    w = 2 * np.pi / period
    t = np.arange(n + 1) * h
    p = c[None, :] + np.column_stack([a * np.sin(w * t), b * np.sin(2 * w * t)])
    return p, (c.copy(), np.array([a * w, 2 * b * w]), np.zeros(2))


def move_path(start, target, move_time: float, hold: float, h: float) -> np.ndarray:
    """A minimum-jerk move from ``start`` to ``target`` in ``move_time``, then held, (n+1, d)."""
    p0 = np.asarray(start, float).reshape(-1)
    p1 = _vec(target, p0.size, "move target")
    n_move = _n(move_time, h, "move_time")
    n_hold = _n(hold, h, "hold")
    t = np.arange(n_move + n_hold + 1) * h
    return p0[None, :] + (p1 - p0)[None, :] * minimum_jerk(t / (n_move * h))[:, None]


def _spline(times: np.ndarray, points: np.ndarray):
    from scipy.interpolate import CubicSpline

    return CubicSpline(times, points, axis=0, bc_type="clamped")


def _spline_peaks(sp, t0: float, t1: float, h: float) -> tuple[float, float, float, float]:
    """Peak speed and acceleration of a spline on ``[t0, t1]`` and where they occur."""
    t = np.linspace(t0, t1, max(2, int(np.ceil((t1 - t0) / h)) * LIMIT_CHECK_OVERSAMPLING + 1))
    v = np.linalg.norm(sp(t, 1), axis=1)
    a = np.linalg.norm(sp(t, 2), axis=1)
    return float(v.max()), float(t[v.argmax()]), float(a.max()), float(t[a.argmax()])


def waypoint_path(points, h: float, *, times=None, max_speed: float | None = None,
                  max_acceleration: float | None = None) -> np.ndarray:
    """Waypoints joined by a C² cubic spline, zero velocity at the first and last one.

    Parameters
    ----------
    points : (k, d) float, m
        Waypoints, ``k ≥ 2``.
    h : float, s
    times : (k,) float, s, optional
        Strictly increasing, from 0. Given: the spline through them is checked against the
        limits (an error names the segment and the speed or acceleration reached). Not given:
        each segment first gets the duration a minimum-jerk move of its length needs under
        the limits, then all durations are stretched by the worst ratio of the spline's peaks
        to the limits until it meets them.
    max_speed, max_acceleration : float, m/s and m/s², optional
        At least one is needed when ``times`` is not given.

    Returns
    -------
    (n+1, d) float
        Samples at ``t_k = k h`` until the last waypoint's time (rounded up to a sample).

    Raises
    ------
    InputError
        Fewer than two waypoints, non-increasing or negative times, non-finite values, no
        limit to time them by, or given times that break a limit.
    """
    P = np.asarray(points, float)
    if P.ndim != 2 or P.shape[0] < 2 or not np.all(np.isfinite(P)):
        raise InputError(f"waypoints must be at least 2 finite points, got {np.asarray(points).tolist()}")
    for name, lim in (("max_speed", max_speed), ("max_acceleration", max_acceleration)):
        if lim is not None and not (np.isfinite(lim) and lim > 0):
            raise InputError(f"waypoints: {name} must be positive, got {lim!r}")
    if times is not None:
        tt = np.asarray(times, float).reshape(-1)
        if tt.shape != (P.shape[0],) or not np.all(np.isfinite(tt)):
            raise InputError(f"waypoints: need one finite time per waypoint ({P.shape[0]}), got "
                             f"{np.asarray(times).tolist()}")
        if tt[0] < 0 or np.any(np.diff(tt) <= 0):
            bad = int(np.flatnonzero(np.diff(tt) <= 0)[0]) + 1 if np.any(np.diff(tt) <= 0) else 0
            raise InputError(f"waypoints: times must start at ≥ 0 s and increase strictly; "
                             f"waypoint {bad} at {tt[bad]:g} s does not")
        sp = _spline(tt, P)
        for i in range(P.shape[0] - 1):
            vmax, tv, amax, ta = _spline_peaks(sp, tt[i], tt[i + 1], h)
            if max_speed is not None and vmax > max_speed * (1 + 1e-9):
                raise InputError(f"waypoints: segment {i} → {i + 1} reaches {vmax:.4g} m/s at "
                                 f"t = {tv:.3f} s, above max_speed {max_speed:g} m/s: give it "
                                 "more time or leave the times to the limits")
            if max_acceleration is not None and amax > max_acceleration * (1 + 1e-9):
                raise InputError(f"waypoints: segment {i} → {i + 1} reaches {amax:.4g} m/s² at "
                                 f"t = {ta:.3f} s, above max_acceleration {max_acceleration:g} "
                                 "m/s²: give it more time or leave the times to the limits")
    else:
        if max_speed is None and max_acceleration is None:
            raise InputError("waypoints without times need max_speed or max_acceleration to "
                             "time the segments")
        dist = np.linalg.norm(np.diff(P, axis=0), axis=1)
        if np.any(dist == 0):
            i = int(np.flatnonzero(dist == 0)[0])
            raise InputError(f"waypoints {i} and {i + 1} coincide: give times to hold a point")
        dur = np.full(dist.shape, h)
        if max_speed is not None:
            dur = np.maximum(dur, MINJERK_PEAK_SPEED * dist / max_speed)
        if max_acceleration is not None:
            dur = np.maximum(dur, np.sqrt(MINJERK_PEAK_ACCELERATION * dist / max_acceleration))
        for _ in range(TIMING_ROUNDS):
            tt = np.concatenate([[0.0], np.cumsum(dur)])
            sp = _spline(tt, P)
            vmax, _, amax, _ = _spline_peaks(sp, 0.0, tt[-1], h)
            ratio = 1.0
            if max_speed is not None:
                ratio = max(ratio, vmax / max_speed)
            if max_acceleration is not None:
                ratio = max(ratio, np.sqrt(amax / max_acceleration))
            if ratio <= 1.0 + 1e-9:
                break
            dur = dur * ratio * (1.0 + 1e-6)
        else:  # pragma: no cover - the stretching converges geometrically
            raise InputError("waypoints: no timing meets the limits")
    n = int(np.ceil(tt[-1] / h - 1e-9))
    t = np.minimum(np.arange(n + 1) * h, tt[-1])
    return np.asarray(sp(t))


def resample(t: np.ndarray, Y: np.ndarray, h: float, *, where: str = "trajectory") -> np.ndarray:
    """A time series resampled at ``t_k = t_0 + k h`` up to its last time (module docstring).

    Parameters
    ----------
    t : (N,) float, s
        Strictly increasing sample times.
    Y : (N, d) float
    h : float, s
    where : str
        What to name in errors (a file and its columns).

    Returns
    -------
    (n+1, d) float

    Raises
    ------
    InputError
        Fewer than two samples, time not strictly increasing (the first offending sample is
        named), non-finite values.
    """
    t = np.asarray(t, float).reshape(-1)
    Y = np.asarray(Y, float)
    if Y.ndim == 1:
        Y = Y[:, None]
    if t.size < 2 or Y.shape[0] != t.size:
        raise InputError(f"{where}: need at least two samples with one time each, got "
                         f"{t.size} times and {Y.shape[0]} rows")
    if not np.all(np.isfinite(t)):
        raise InputError(f"{where}: time is not finite at sample {int(np.flatnonzero(~np.isfinite(t))[0])}")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise InputError(f"{where}: time must increase strictly; sample {i} (t = {t[i]:g} s) "
                         f"follows t = {t[i - 1]:g} s")
    bad = np.argwhere(~np.isfinite(Y))
    if bad.size:
        i, j = (int(v) for v in bad[0])
        raise InputError(f"{where}: value {Y[i, j]} at sample {i} (t = {t[i]:g} s), column {j}")
    if np.allclose(dt, h, rtol=SAMPLING_RTOL, atol=0.0):
        return Y.copy()
    from scipy.interpolate import CubicSpline

    n = int(np.floor((t[-1] - t[0]) / h + 1e-9))
    tk = t[0] + np.arange(n + 1) * h
    return np.asarray(CubicSpline(t, Y, axis=0, bc_type="not-a-knot")(tk))
