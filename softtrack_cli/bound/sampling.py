"""Workspace sampling: cable-tension excitations that cover the reachable workspace (§4).

η of (6) is a maximum over simulations that cover "all reachable actuation" (method.md §4,
the paper's exhaustive sweep). The actuation is the tension box ::

    λ = λ0 + u ∈ [λ_min, λ_max],     λ_min ≥ 0   (cables only pull),

so every generator here returns inputs ``u = λ − λ0`` of shape (T, m, k) (time, cable,
trajectory) with ``λ0 + u`` inside the box at every sample, starting from rest (the
equilibrium at pretension, ``x0 = 0``). Three kinds of excitation:

(a) :func:`corner_steps`: a step from rest to a corner of the box, held, then released back
    to the pretension (the two largest transients the box allows);
(b) :func:`random_holds`: tensions drawn uniformly in the box, each held for ``hold_time``;
(c) :func:`chirps`: logarithmic sine sweeps from ``f_min`` to ``f_max`` on every cable (random
    phase per cable), spanning the box, faded in from rest.

Reproducibility: each generator draws from ``numpy.random.default_rng`` seeded with its
``seed``; :func:`workspace_inputs` gives each kind its own child stream (``SeedSequence``
spawn), so a fixed seed gives the same inputs bit for bit and changing the count of one kind
leaves the others unchanged.

Errors: a bad parameter raises :class:`~softtrack_cli.errors.ParameterError` (exit 2, a
``ValueError``) whose ``name`` is the argument exactly as in the function signature
(``"duration"``, ``"tension_max"``, ...); the stage maps it to its config key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import product

import numpy as np

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import DEFAULT_F_MIN, DEFAULT_HOLD_TIME, DEFAULT_MAX_CORNERS, DEFAULT_N_CHIRP, DEFAULT_N_RANDOM
from ..fem.types import TensionLimits
from ..errors import ParameterError

#: Relative slack when checking that the box contains the pretension and that samples stay
#: inside it (tensions are O(1–100) N; this absorbs only rounding of λ0 + u − λ0).
BOX_RTOL: float = 1e-12

#: Fraction of the duration a corner step is held before it is released to the pretension.
CORNER_HOLD_FRACTION: float = 0.5

__all__ = [
    "ParameterError",
    "TensionBox",
    "WorkspaceExcitation",
    "box_corners",
    "corner_steps",
    "random_holds",
    "chirps",
    "workspace_inputs",
    "n_steps",
]


def _vector(value, name: str, m: int | None = None) -> np.ndarray:
    a = np.atleast_1d(np.asarray(value, dtype=float))
    if a.ndim != 1:
        raise ParameterError(name, f"must be a scalar or a 1-D array (one value per cable), got shape {a.shape}")
    if m is not None:
        if a.size == 1:
            a = np.full(m, a[0])
        elif a.size != m:
            raise ParameterError(name, f"has {a.size} entries, expected one per cable (m = {m})")
    if not np.all(np.isfinite(a)):
        raise ParameterError(name, f"must be finite, got {a.tolist()}")
    return a


@dataclass(frozen=True, eq=False)
class TensionBox(TensionLimits):
    """The admissible cable tensions and the pretension (method.md §4, §8).

    Parameters
    ----------
    tension_min, tension_max : (m,) float or scalar, N
        ``λ_min``, ``λ_max``; ``0 ≤ λ_min < λ_max`` per cable.
    pretension : (m,) float or scalar, N
        ``λ0``, inside ``[λ_min, λ_max]``. The input is ``u = λ − λ0``.

    Raises
    ------
    ParameterError
        Naming ``tension_min``, ``tension_max`` or ``pretension``.
    """

    tension_min: np.ndarray
    tension_max: np.ndarray
    pretension: np.ndarray

    def __post_init__(self) -> None:
        sizes = [np.atleast_1d(np.asarray(getattr(self, f))).size for f in ("tension_min", "tension_max", "pretension")]
        m = max(sizes)
        lo = _vector(self.tension_min, "tension_min", m)
        hi = _vector(self.tension_max, "tension_max", m)
        l0 = _vector(self.pretension, "pretension", m)
        if np.any(lo < 0):
            raise ParameterError("tension_min", f"cables only pull: must be ≥ 0 N, got {lo.tolist()}")
        bad = np.flatnonzero(hi <= lo)
        if bad.size:
            i = int(bad[0])
            raise ParameterError(
                "tension_max",
                f"must exceed tension_min for every cable; cable {i}: tension_max = {hi[i]} N ≤ "
                f"tension_min = {lo[i]} N",
            )
        slack = BOX_RTOL * np.maximum(np.abs(hi), 1.0)
        bad = np.flatnonzero((l0 < lo - slack) | (l0 > hi + slack))
        if bad.size:
            i = int(bad[0])
            raise ParameterError(
                "pretension",
                f"must lie in [tension_min, tension_max]; cable {i}: {l0[i]} N outside [{lo[i]}, {hi[i]}] N",
            )
        for name, value in (("tension_min", lo), ("tension_max", hi), ("pretension", l0)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    def contains(self, inputs: np.ndarray) -> bool:
        """True when ``λ0 + u`` lies in the box for every sample of ``inputs`` (…, m, …)."""
        u = np.asarray(inputs, dtype=float)
        shape = [1] * u.ndim
        shape[1 if u.ndim == 3 else -1] = self.m
        lam = u + self.pretension.reshape(shape)
        slack = (BOX_RTOL * np.maximum(np.abs(self.tension_max), 1.0)).reshape(shape)
        return bool(np.all(lam >= self.tension_min.reshape(shape) - slack) and np.all(lam <= self.tension_max.reshape(shape) + slack))


def n_steps(h: float, duration: float) -> int:
    """Number of control periods ``T = round(duration / h)`` (≥ 1).

    Raises
    ------
    ParameterError
        ``h`` not positive, ``duration`` not positive or shorter than one period.
    """
    if not (np.isfinite(h) and h > 0):
        raise ParameterError("h", f"the control period must be positive, got {h!r}")
    if not (np.isfinite(duration) and duration > 0):
        raise ParameterError("duration", f"must be positive (s), got {duration!r}")
    T = int(round(duration / h))
    if T < 1:
        raise ParameterError("duration", f"{duration} s is shorter than one control period h = {h} s")
    return T


def _count(value, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not float(value).is_integer() or int(value) < minimum:
        raise ParameterError(name, f"must be an integer ≥ {minimum}, got {value!r}")
    return int(value)


def box_corners(box: TensionBox, max_corners: int = DEFAULT_MAX_CORNERS, seed: int = 0) -> np.ndarray:
    """Corners of the input box, all ``2^m`` of them or a deterministic subset.

    Parameters
    ----------
    box : TensionBox
    max_corners : int ≥ 2
        When ``2^m ≤ max_corners`` every corner is returned (binary order, cable 0 fastest).
        Otherwise the subset is: all cables low, all cables high, each cable alone high
        (others low), each cable alone low (others high), then corners drawn uniformly
        without repetition (``seed``) until ``max_corners`` (the structured ones first, so
        they are kept even when ``max_corners < 2m + 2``).
    seed : int

    Returns
    -------
    corners : (c, m) float, N
        Inputs ``u`` at the corners (``λ0 + u`` is a corner of the box).
    """
    max_corners = _count(max_corners, "max_corners", 2)
    m = box.m
    lo, hi = box.u_min, box.u_max
    if m < 63 and 2**m <= max_corners:
        bits = np.array(list(product((0, 1), repeat=m)), dtype=bool)[:, ::-1]
    else:
        structured = [np.zeros(m, bool), np.ones(m, bool)]
        eye = np.eye(m, dtype=bool)
        structured += list(eye) + list(~eye)
        chosen: list[np.ndarray] = []
        seen: set[bytes] = set()
        for b in structured:
            if b.tobytes() not in seen and len(chosen) < max_corners:
                seen.add(b.tobytes())
                chosen.append(b)
        rng = np.random.default_rng(seed)
        while len(chosen) < max_corners:
            b = rng.random(m) < 0.5
            if b.tobytes() not in seen:
                seen.add(b.tobytes())
                chosen.append(b)
        bits = np.array(chosen)
    return np.where(bits, hi, lo)


def corner_steps(
    box: TensionBox,
    h: float,
    duration: float,
    max_corners: int = DEFAULT_MAX_CORNERS,
    seed: int = 0,
) -> np.ndarray:
    """Steps from rest to each corner of the box, held, then released (excitation (a)).

    Each trajectory holds its corner for the first ``CORNER_HOLD_FRACTION`` of the duration
    (at least one period) and returns to the pretension (``u = 0``) for the rest.

    Parameters
    ----------
    box : TensionBox
    h : float, s
        Control period.
    duration : float, s
        Length of every trajectory.
    max_corners : int
        See :func:`box_corners`.
    seed : int
        Only used to pick the corners when ``2^m > max_corners``.

    Returns
    -------
    inputs : (T, m, c) float, N
    """
    T = n_steps(h, duration)
    corners = box_corners(box, max_corners, seed)
    hold = max(1, int(round(CORNER_HOLD_FRACTION * T)))
    inputs = np.zeros((T, box.m, corners.shape[0]))
    inputs[:hold] = corners.T[None]
    return inputs


def random_holds(
    box: TensionBox,
    h: float,
    duration: float,
    n_trajectories: int,
    hold_time: float,
    seed: int = 0,
) -> np.ndarray:
    """Piecewise-constant tensions drawn uniformly in the box (excitation (b)).

    Every ``hold_time`` (rounded to whole periods) each cable's tension is drawn
    independently and uniformly in ``[λ_min, λ_max]``; the first hold starts at ``t = 0``
    from rest.

    Parameters
    ----------
    box : TensionBox
    h : float, s
    duration : float, s
    n_trajectories : int ≥ 1
    hold_time : float, s
        At least ``h``.
    seed : int

    Returns
    -------
    inputs : (T, m, n_trajectories) float, N
    """
    T = n_steps(h, duration)
    k = _count(n_trajectories, "n_trajectories", 1)
    if not (np.isfinite(hold_time) and hold_time >= h * (1 - 1e-9)):
        raise ParameterError("hold_time", f"must be at least one control period h = {h} s, got {hold_time!r}")
    hold = max(1, int(round(hold_time / h)))
    n_holds = -(-T // hold)
    rng = np.random.default_rng(seed)
    draws = rng.random((n_holds, box.m, k))
    levels = box.u_min[None, :, None] + draws * (box.u_max - box.u_min)[None, :, None]
    return np.repeat(levels, hold, axis=0)[:T]


def chirps(
    box: TensionBox,
    h: float,
    duration: float,
    n_trajectories: int,
    f_min: float = DEFAULT_F_MIN,
    f_max: float | None = None,
    seed: int = 0,
) -> np.ndarray:
    """Logarithmic sine sweeps across the band ``[f_min, f_max]`` (excitation (c)).

    Cable ``i`` of a trajectory gets ``u_i(t) = r(t) (c_i + w_i sin φ_i(t))`` with the box
    centre ``c_i`` and half-width ``w_i`` (so ``λ0 + u`` spans the box), the log-sweep phase
    ``φ_i(t) = 2π f_min L (exp(t/L) − 1) + θ_i``, ``L = duration / ln(f_max/f_min)``, a random
    phase ``θ_i`` per cable and trajectory, and a fade-in ``r(t) = sin²(π t / 2 t_r)`` for
    ``t < t_r = min(duration/10, 1/f_min)``, then 1 (a convex combination of rest and the
    sweep, hence inside the box). Samples are taken at ``t = j h``.

    Parameters
    ----------
    box : TensionBox
    h : float, s
    duration : float, s
    n_trajectories : int ≥ 1
    f_min : float, Hz
        Lowest frequency, > 0.
    f_max : float or None, Hz
        Highest frequency, ``f_min < f_max ≤ 1/(2h)``; default the Nyquist frequency ``1/(2h)``.
    seed : int

    Returns
    -------
    inputs : (T, m, n_trajectories) float, N
    """
    T = n_steps(h, duration)
    k = _count(n_trajectories, "n_trajectories", 1)
    nyquist = 0.5 / h
    if f_max is None:
        f_max = nyquist
    if not (np.isfinite(f_min) and f_min > 0):
        raise ParameterError("f_min", f"must be positive (Hz), got {f_min!r}")
    if not (np.isfinite(f_max) and f_min < f_max <= nyquist * (1 + 1e-12)):
        raise ParameterError("f_max", f"must satisfy f_min = {f_min} < f_max ≤ Nyquist 1/(2h) = {nyquist} Hz, got {f_max!r}")
    rng = np.random.default_rng(seed)
    theta = rng.uniform(0.0, 2 * np.pi, (box.m, k))
    t = h * np.arange(T)
    L = duration / np.log(f_max / f_min)
    phase = 2 * np.pi * f_min * L * np.expm1(t / L)
    t_ramp = min(duration / 10.0, 1.0 / f_min)
    ramp = np.where(t < t_ramp, np.sin(0.5 * np.pi * t / t_ramp) ** 2, 1.0)
    centre = 0.5 * (box.u_min + box.u_max)
    half = 0.5 * (box.u_max - box.u_min)
    wave = centre[None, :, None] + half[None, :, None] * np.sin(phase[:, None, None] + theta[None])
    return np.clip(ramp[:, None, None] * wave, box.u_min[None, :, None], box.u_max[None, :, None])


@dataclass(frozen=True, eq=False)
class WorkspaceExcitation:
    """Inputs covering the workspace, with what each column is.

    Attributes
    ----------
    inputs : (T, m, k) float, N
        ``u = λ − λ0``; columns ordered corners, then random holds, then chirps.
    kinds : tuple of str, length k
        ``"corner"``, ``"random"`` or ``"chirp"`` per column.
    h : float, s
    box : TensionBox
    info : dict
        The parameters used (counts, duration, hold time, band, seed).
    """

    inputs: np.ndarray
    kinds: tuple[str, ...]
    h: float
    box: TensionBox
    info: dict = field(default_factory=dict)

    @property
    def k(self) -> int:
        """Number of trajectories."""
        return self.inputs.shape[2]


def workspace_inputs(
    box: TensionBox,
    h: float,
    duration: float,
    *,
    corners: bool = True,
    max_corners: int = DEFAULT_MAX_CORNERS,
    n_random: int = DEFAULT_N_RANDOM,
    hold_time: float = DEFAULT_HOLD_TIME,
    n_chirp: int = DEFAULT_N_CHIRP,
    f_min: float = DEFAULT_F_MIN,
    f_max: float | None = None,
    seed: int = 0,
) -> WorkspaceExcitation:
    """All three excitations of the workspace sweep, sharing one duration.

    Parameters
    ----------
    box : TensionBox
    h : float, s
        Control period.
    duration : float, s
        Length of every trajectory (> 0, at least one period).
    corners : bool
        Include the corner steps (a).
    max_corners : int
        See :func:`box_corners`.
    n_random : int ≥ 0
        Number of random piecewise-constant trajectories (b).
    hold_time : float, s
        Hold time of (b).
    n_chirp : int ≥ 0
        Number of chirp trajectories (c).
    f_min, f_max : float, Hz
        Chirp band (f_max default: Nyquist).
    seed : int
        Master seed; each kind draws from its own child stream.

    Returns
    -------
    WorkspaceExcitation

    Raises
    ------
    ParameterError
        For any bad parameter (named as in this signature); ``n_random`` when there would be
        no trajectory at all.
    """
    T = n_steps(h, duration)
    n_random = _count(n_random, "n_random", 0)
    n_chirp = _count(n_chirp, "n_chirp", 0)
    if not corners and n_random == 0 and n_chirp == 0:
        raise ParameterError("n_random", "no trajectories: enable corners or ask for n_random > 0 or n_chirp > 0")
    if isinstance(seed, bool) or not float(seed).is_integer() or int(seed) < 0:
        raise ParameterError("seed", f"must be a non-negative integer, got {seed!r}")
    s_corner, s_random, s_chirp = np.random.SeedSequence(int(seed)).spawn(3)
    blocks, kinds = [], []
    if corners:
        blocks.append(corner_steps(box, h, duration, max_corners, seed=_child_seed(s_corner)))
        kinds += ["corner"] * blocks[-1].shape[2]
    if n_random:
        blocks.append(random_holds(box, h, duration, n_random, hold_time, seed=_child_seed(s_random)))
        kinds += ["random"] * n_random
    if n_chirp:
        blocks.append(chirps(box, h, duration, n_chirp, f_min, f_max, seed=_child_seed(s_chirp)))
        kinds += ["chirp"] * n_chirp
    inputs = np.concatenate(blocks, axis=2)
    info = {
        "duration_s": float(duration),
        "steps": T,
        "corners": int(sum(k == "corner" for k in kinds)),
        "n_random": n_random,
        "hold_time_s": float(hold_time),
        "n_chirp": n_chirp,
        "f_min_hz": float(f_min),
        "f_max_hz": float(0.5 / h if f_max is None else f_max),
        "seed": int(seed),
    }
    return WorkspaceExcitation(inputs=inputs, kinds=tuple(kinds), h=float(h), box=box, info=info)


def _child_seed(seq: np.random.SeedSequence) -> int:
    return int(seq.generate_state(1, dtype=np.uint64)[0])
