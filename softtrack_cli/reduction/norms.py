"""H2 and H∞ norms and errors of the full and reduced discrete models (method.md §3, (56)).

For a discrete model with no feedthrough, ``G(z) = C(zI − A)⁻¹B = Σ_{k≥1} C A^{k−1} B z^{−k}``,
so ::

    ‖G‖²_H2 = Σ_{k≥0} ‖C A^k B‖²_F = trace(C P Cᵀ),    A P Aᵀ − P + B Bᵀ = 0.

The full model's Markov parameters ``Y_k = C A^k B`` (p × m) come from its impulse response:
all m inputs at once, one sparse solve with ``S`` per step, until the tail is negligible.
They are small and kept, so the H2 errors of any number of reduced models share them.
The relative H2 error (56) is ``‖G − G_r‖ / ‖G‖``. Written as ::

    ‖G − G_r‖² = ‖G‖² − 2⟨G, G_r⟩ + ‖G_r‖²,   ⟨G, G_r⟩ = Σ_k trace(Y_kᵀ C_r A_r^k B_r),

it cancels catastrophically once the error is small (a relative error of 1e-4 leaves 1e-8 of
the terms, and the truncated tail of ``‖G‖²`` alone is ``IMPULSE_TAIL_RTOL`` of it). Since the
full Markov parameters are stored, pairing them with the reduced ones costs the same as the
cross term, so the error is always taken from the error system's impulse response ::

    ‖G − G_r‖² = Σ_{k<T} ‖Y_k − C_r A_r^k B_r‖² + (tail of the error system),

a sum of non-negative terms with no cancellation; the three-term value (``‖G_r‖²`` from the
reduced Stein equation) is reported beside it as a consistency check.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import scipy.linalg as sla

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import HINF_POINTS
from ..errors import InputError
from ..model.descriptor import DiscreteSystem
from .projection import reduced_outputs, spectral_radius
from .types import ReducedModel

#: Relative tail of ``‖G‖²`` at which the impulse response is stopped. The geometric tail
#: estimate can be ~10x low while faster modes still decay, and an H2 error e (relative)
#: is affected by ~tail/(2e²): 1e-15 keeps errors down to 1e-3 accurate to ~1e-8 relative,
#: at a few dozen extra steps (the cost is logarithmic in the tolerance).
IMPULSE_TAIL_RTOL: float = 1e-15

#: Hard cap on impulse-response steps (a BE trunk model needs ~100; the cap only guards
#: against nearly undamped models, and is reported through ``converged``).
IMPULSE_MAX_STEPS: int = 20000

#: Steps per window of the tail estimate (long enough to average over an oscillation of
#: the slowest lightly damped mode at a few samples per period).
IMPULSE_WINDOW: int = 10

HINF_REFINE_ROUNDS: int = 3
HINF_REFINE_POINTS: int = 8

#: Lowest frequency of the sweep as a fraction of the Nyquist frequency (DC is added apart).
HINF_FMIN_FRACTION: float = 1e-3


@dataclass(frozen=True)
class ImpulseResponse:
    """Markov parameters of the full model and its H2 norm.

    Attributes
    ----------
    markov : (T, p, m) float
        ``Y_k = C A^k B``, k = 0 … T−1.
    h2_norm : float
        ``‖G‖_H2`` (same units as the outputs per N, summed over samples).
    norm_sq : float
        ``‖G‖²`` including the estimated tail.
    tail_estimate : float
        Estimated ``Σ_{k≥T} ‖Y_k‖²`` (geometric extrapolation of the last windows).
    steps : int
        ``T``, number of sparse solves.
    converged : bool
        The tail fell below ``tol · ‖G‖²`` before ``max_steps``.
    which : str
        Output selection.
    window_ratio : float
        Ratio of the energies of the last two windows of ``IMPULSE_WINDOW`` steps (the decay
        per window used for the tail estimate).
    """

    markov: np.ndarray
    h2_norm: float
    norm_sq: float
    tail_estimate: float
    steps: int
    converged: bool
    which: str
    window_ratio: float = float("nan")


@dataclass(frozen=True)
class H2Error:
    """H2 error of one reduced model against the full one, (56).

    Attributes
    ----------
    absolute : float
        ``‖G − G_r‖_H2``.
    relative : float
        ``‖G − G_r‖_H2 / ‖G‖_H2``.
    reduced_norm : float
        ``‖G_r‖_H2``.
    formula : str
        ``"error-impulse"`` (see the module docstring), or ``"unstable"`` (error ``inf``).
    three_term_relative : float
        The three-term value, relative (a consistency check; it loses digits when small).
    """

    absolute: float
    relative: float
    reduced_norm: float
    formula: str
    three_term_relative: float = float("nan")


@dataclass(frozen=True)
class HinfError:
    """H∞ error from a frequency sweep on the unit circle.

    Attributes
    ----------
    absolute : float
        ``max_ω σ_max(G(e^{iωh}) − G_r(e^{iωh}))`` on the grid.
    relative : float
        ``absolute / full_peak``.
    frequency : float, Hz
        Where the error peaks.
    full_peak : float
        ``max_ω σ_max(G(e^{iωh}))`` on the grid (``‖G‖_H∞`` estimate).
    full_peak_frequency : float, Hz
    n_full_evaluations : int
        Sparse factorisations spent on ``G``.
    """

    absolute: float
    relative: float
    frequency: float
    full_peak: float
    full_peak_frequency: float
    n_full_evaluations: int


def impulse_response(
    system: DiscreteSystem,
    which: str = "all",
    tol: float = IMPULSE_TAIL_RTOL,
    max_steps: int = IMPULSE_MAX_STEPS,
    progress: Callable[[str, float], None] | None = None,
    snapshots: list | None = None,
) -> ImpulseResponse:
    """Impulse response ``Y_k = C A^k B`` of the full model, one sparse solve per step.

    Stops at the first end of a window of ``IMPULSE_WINDOW`` steps where the geometric
    extrapolation of the tail (from the ratio ``ρ`` of the last two window sums ``s``,
    ``tail ≈ s ρ/(1 − ρ)``) plus the last window is below ``tol · Σ‖Y_k‖²``.

    Parameters
    ----------
    system : DiscreteSystem
    which : {"all", "measured", "tracked"}
    tol : float
        Relative tail of ``‖G‖²``.
    max_steps : int
    progress : callable(str, float) or None
    snapshots : list or None
        If a list, the displacement blocks ``q_k`` of the states ``x_k = A^k B`` (each
        (n, m), m per N) are appended to it, k = 0 … T−1: the snapshots of the
        pre-reduction (``prereduce.py``); ``span{q_k} = span{v_k}`` since ``q_0 = h v_0``
        and ``q_k = q_{k−1} + h v_k``.

    Returns
    -------
    ImpulseResponse
    """
    if not (0 < tol < 1):
        raise InputError(f"impulse response: tol must be in (0, 1), got {tol}")
    model = system.model
    n = model.n
    Cq = model.output_rows(which)
    X = system.apply_B(np.eye(model.m))
    markov: list[np.ndarray] = []
    contrib: list[float] = []
    total = 0.0
    tail = np.inf
    ratio = np.nan
    converged = False
    w = IMPULSE_WINDOW
    for k in range(max_steps):
        Y = np.asarray(Cq @ X[n:])
        markov.append(Y)
        if snapshots is not None:
            snapshots.append(np.array(X[n:]))
        c = float(np.sum(Y * Y))
        contrib.append(c)
        total += c
        if (k + 1) % w == 0 and k + 1 >= 2 * w:
            last = sum(contrib[-w:])
            prev = sum(contrib[-2 * w : -w])
            if total == 0.0:
                tail, converged = 0.0, True
                break
            ratio = last / prev if prev > 0 else (0.0 if last == 0 else np.inf)
            if ratio < 1.0:
                tail = last * ratio / (1.0 - ratio)
                if tail + last <= tol * total:
                    converged = True
                    break
            if progress is not None:
                progress("H2 norm: impulse response", min(1.0, (k + 1) / max_steps))
        X = system.apply_A(X)
    if not np.isfinite(tail):
        tail = 0.0
    norm_sq = total + tail
    return ImpulseResponse(
        markov=np.asarray(markov),
        h2_norm=float(np.sqrt(norm_sq)),
        norm_sq=float(norm_sq),
        tail_estimate=float(tail),
        steps=len(markov),
        converged=converged,
        which=which,
        window_ratio=float(ratio),
    )


def h2_norm(
    system: DiscreteSystem,
    which: str = "all",
    tol: float = IMPULSE_TAIL_RTOL,
    max_steps: int = IMPULSE_MAX_STEPS,
    progress: Callable[[str, float], None] | None = None,
) -> tuple[float, int]:
    """``‖G‖_H2`` of the full model and the number of impulse-response steps it took."""
    ir = impulse_response(system, which, tol, max_steps, progress)
    return ir.h2_norm, ir.steps


def dense_h2_norm(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> float:
    """``‖G‖_H2 = sqrt(trace(CPCᵀ))``, ``APAᵀ − P + BBᵀ = 0``, for a small stable model (inf if unstable)."""
    if spectral_radius(A) >= 1.0:
        return float("inf")
    P = sla.solve_discrete_lyapunov(A, B @ B.T)
    return float(np.sqrt(max(np.trace(C @ P @ C.T), 0.0)))


def _reduced_abc(system: DiscreteSystem, rm, which: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if isinstance(rm, ReducedModel):
        return rm.A, rm.B, reduced_outputs(system.model, rm.V, which)
    A, B, C = rm
    return np.asarray(A), np.asarray(B), np.asarray(C)


def h2_errors(
    system: DiscreteSystem,
    reduced: Sequence,
    full: ImpulseResponse | None = None,
    which: str = "all",
) -> list[H2Error]:
    """H2 errors (56) of several reduced models, sharing one full impulse response.

    Parameters
    ----------
    system : DiscreteSystem
    reduced : sequence of ReducedModel or (A_r, B_r, C_r) tuples
        ``C_r`` of a tuple must be the reduced rows of the selection ``which``; a
        ReducedModel's are taken as ``C V`` from its right basis.
    full : ImpulseResponse or None
        Computed with the same ``which`` (computed here if None).
    which : str

    Returns
    -------
    list of H2Error, one per reduced model (``inf`` for an unstable one)
    """
    if full is None:
        full = impulse_response(system, which)
    elif full.which != which:
        raise InputError(f"h2_errors: the impulse response is for outputs {full.which!r}, not {which!r}")
    Y = full.markov
    T = Y.shape[0]
    out = []
    for rm in reduced:
        A, B, C = _reduced_abc(system, rm, which)
        if spectral_radius(A) >= 1.0:
            out.append(H2Error(np.inf, np.inf, np.inf, "unstable"))
            continue
        P = sla.solve_discrete_lyapunov(A, B @ B.T)
        red_sq = float(max(np.trace(C @ P @ C.T), 0.0))
        X = B.copy()
        cross = 0.0
        e = np.empty(T)
        for k in range(T):
            Yr = C @ X
            cross += float(np.sum(Y[k] * Yr))
            D = Y[k] - Yr
            e[k] = float(np.sum(D * D))
            X = A @ X
        # exact tail of the reduced model beyond T: trace(C A^T P_T A^Tᵀ Cᵀ), X = A^T B
        tail_r = float(max(np.trace(C @ sla.solve_discrete_lyapunov(A, X @ X.T) @ C.T), 0.0))
        tail_e = _error_tail(e, full, tail_r, A)
        err_direct = float(e.sum()) + tail_e
        three = full.norm_sq - 2.0 * cross + red_sq
        err_sq, formula = err_direct, "error-impulse"
        err = float(np.sqrt(max(err_sq, 0.0)))
        three_rel = float(np.sqrt(max(three, 0.0)) / full.h2_norm)
        out.append(H2Error(err, err / full.h2_norm, float(np.sqrt(red_sq)), formula, three_rel))
    return out


def _error_tail(e: np.ndarray, full: ImpulseResponse, tail_reduced: float, A_r: np.ndarray) -> float:
    """Tail ``Σ_{k≥T} ‖Y_k − Y_r,k‖²`` of the error system.

    Its slowest decay per window is that of the full response (``full.window_ratio``) or of
    the reduced model (``ρ(A_r)^{2w}``), whichever is slower; the last window of the error
    energy is extrapolated geometrically with it, capped by ``(√tail_full + √tail_r)²``.
    """
    w = IMPULSE_WINDOW
    bound = (np.sqrt(max(full.tail_estimate, 0.0)) + np.sqrt(max(tail_reduced, 0.0))) ** 2
    ratio = max(full.window_ratio if np.isfinite(full.window_ratio) else 1.0, spectral_radius(A_r) ** (2 * w))
    if e.size < w or ratio >= 1.0:
        return float(bound)
    return float(min(e[-w:].sum() * ratio / (1.0 - ratio), bound))


def h2_error(system: DiscreteSystem, reduced, full: ImpulseResponse | None = None, which: str = "all") -> H2Error:
    """H2 error (56) of one reduced model; see :func:`h2_errors`."""
    return h2_errors(system, [reduced], full, which)[0]


def dc_gain(system: DiscreteSystem, which: str = "all") -> np.ndarray:
    """DC gain ``C(I − A)⁻¹B`` of the full model (the static compliance ``C K⁻¹Hᵀ``), (p, m)."""
    return np.real(system.transfer(1.0, which=which))


def reduced_dc_gain(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """DC gain ``C_r(I − A_r)⁻¹B_r`` of a reduced model, (p, m)."""
    return C @ np.linalg.solve(np.eye(A.shape[0]) - A, B)


def _reduced_transfer(A: np.ndarray, B: np.ndarray, C: np.ndarray, z: complex) -> np.ndarray:
    return C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B)


def hinf_errors(
    system: DiscreteSystem,
    reduced: Sequence,
    which: str = "all",
    n_points: int = HINF_POINTS,
    refine_rounds: int = HINF_REFINE_ROUNDS,
    progress: Callable[[str, float], None] | None = None,
) -> list[HinfError]:
    """H∞ errors from a sweep of ``z = e^{iωh}``, log-spaced up to Nyquist, refined at the peak.

    The grid (``n_points`` log-spaced frequencies from ``HINF_FMIN_FRACTION`` of Nyquist to
    Nyquist, plus DC) is shared by all reduced models; around the full model's peak and
    around each error's peak the grid is refined ``refine_rounds`` times with
    ``HINF_REFINE_POINTS`` points between the peak's neighbours. Each new frequency costs one
    sparse complex factorisation (about 0.1 s on the trunk, n = 4551); evaluations are shared.
    A sweep gives a lower estimate of the H∞ norm.

    Parameters
    ----------
    system : DiscreteSystem
    reduced : sequence of ReducedModel or (A_r, B_r, C_r) tuples
        As for :func:`h2_errors`.
    which : {"all", "measured", "tracked"}
    n_points : int
        Log-spaced frequencies of the base grid.
    refine_rounds : int
    progress : callable(str, float) or None

    Returns
    -------
    list of HinfError, one per reduced model
        ``relative`` is against the refined peak of the full model.
    """
    model = system.model
    h = model.h
    f_nyq = 0.5 / h
    freqs = np.r_[0.0, np.geomspace(HINF_FMIN_FRACTION * f_nyq, f_nyq, n_points)]
    cache: dict[float, np.ndarray] = {}
    n_eval = [0]

    def G_full(f: float) -> np.ndarray:
        if f not in cache:
            z = 1.0 if f == 0.0 else np.exp(2j * np.pi * f * h)
            cache[f] = system.transfer(z, which=which)
            n_eval[0] += 1
            system.clear_shift_cache()  # one use per frequency: do not hold n×n factors
        return cache[f]

    for i, f in enumerate(freqs):
        G_full(float(f))
        if progress is not None:
            progress("H-infinity sweep", (i + 1) / len(freqs))
    def refined_peak(fun: Callable[[float], float]) -> tuple[float, float]:
        grid = list(map(float, freqs))
        vals = [fun(f) for f in grid]
        for _ in range(refine_rounds):
            order = np.argsort(grid)
            g = np.asarray(grid)[order]
            j = int(np.argmax(np.asarray(vals)[order]))
            lo, hi = g[max(j - 1, 0)], g[min(j + 1, len(g) - 1)]
            new = [float(f) for f in np.linspace(lo, hi, HINF_REFINE_POINTS + 2)[1:-1] if f not in grid]
            grid += new
            vals += [fun(f) for f in new]
        j = int(np.argmax(vals))
        return vals[j], grid[j]

    full_peak, full_f = refined_peak(lambda f: float(np.linalg.norm(G_full(f), 2)))
    results = []
    for rm in reduced:
        A, B, C = _reduced_abc(system, rm, which)

        def err_at(f: float, A=A, B=B, C=C) -> float:
            z = 1.0 if f == 0.0 else np.exp(2j * np.pi * f * h)
            return float(np.linalg.norm(G_full(f) - _reduced_transfer(A, B, C, z), 2))

        peak, f_peak = refined_peak(err_at)
        results.append((peak, f_peak))
    return [HinfError(a, a / full_peak, f, full_peak, full_f, n_eval[0]) for a, f in results]
