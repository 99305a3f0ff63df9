"""Discrete-time MIMO IRKA on the sparse descriptor model (method.md §3).

Iterated rational Krylov (tangential interpolation) for ``E x⁺ = F x + G u``, ``y = C x``.
Given the current reduced model ``(A_r, B_r, C_r)`` with ``A_r = X Λ X⁻¹``,
``b̂ = (X⁻¹B_r)ᵀ`` (r × m, row i is ``b̂_i``) and ``ĉ = C_r X`` (p × r, column i is ``ĉ_i``),
the next bases are ::

    V_i = (σ_i E − F)⁻¹ G b̂_i,    W_i = (σ_i E − F)⁻ᵀ Cᵀ ĉ_i,    σ_i = 1/λ_i,

and the next reduced model is the Petrov–Galerkin projection with ``V, W``. The right
direction ``b̂_i`` and left direction ``ĉ_i`` go with ``σ_i = 1/λ_i`` unconjugated: with
real Markov parameters, ``⟨G, G_r⟩ = Σ_i ĉ_iᵀ G(1/λ_i) b̂_i / λ_i``, whose stationarity in
``ĉ_i``, ``b̂_i``, ``λ_i`` gives the H2-optimality conditions ::

    G(σ_i) b̂_i = G_r(σ_i) b̂_i,   ĉ_iᵀG(σ_i) = ĉ_iᵀG_r(σ_i),   ĉ_iᵀG'(σ_i)b̂_i = ĉ_iᵀG_r'(σ_i)b̂_i.

The triples are closed under conjugation, so a conjugate pair contributes the real and
imaginary parts of one complex solve (one sparse factorisation per pair, through
``DiscreteSystem.shifted_solve``) and the bases are real. Bases are orthonormalised (the
projection depends only on their spans).

Outputs fitted: all measured and tracked rows, stacked, exact duplicates removed
(``which="all"`` of ``DescriptorModel.output_matrix``). IRKA need not converge (on the trunk it
oscillated at r = 4 and 6): the iterate with the smallest H2 error is kept and returned,
with ``converged`` telling whether the shift-change tolerance was met and ``stop_reason``
why it stopped (``"converged"``, ``"stagnated"``: no H2 progress for ``patience``
iterations, or ``"max_iter"``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.linalg as sla
from scipy.optimize import linear_sum_assignment

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import IRKA_SHIFT_TOL, IRKA_MAX_ITER
from ..errors import InputError, NumericalError
from ..fem.modal import lowest_modes
from ..model.descriptor import DiscreteSystem
from .norms import IMPULSE_TAIL_RTOL, ImpulseResponse, h2_error, impulse_response
from .projection import project_backward_euler, reduced_outputs, spectral_radius
from .types import ReducedModel

#: Modes computed for the initial shifts: this many times r (the best r/2 by modal H2 norm
#: among them are used, so that uncontrollable or unobservable low modes are skipped).
INIT_MODE_FACTOR: int = 2

#: Stop as "stagnated" when the best H2 error has not improved by more than this fraction
#: over ``patience`` iterations (on the trunk at r = 6 the error was flat to 5 digits from
#: iteration 5 while the shifts kept oscillating at a relative change of 2e-5 to 5e-5).
IRKA_STALL_RTOL: float = 1e-4

#: Default number of iterations without progress before stopping as "stagnated".
IRKA_PATIENCE: int = 8

#: A basis whose QR diagonal falls below this fraction of its largest entry has lost rank
#: (its columns are dependent to rounding): the projection is then ill-defined.
BASIS_RANK_RTOL: float = 1e-12

#: Relative H2-error difference treated as a tie when keeping the best iterate.
BEST_TIE_RTOL: float = 1e-9


@dataclass(frozen=True)
class IrkaResult:
    """Result of :func:`irka` (the best iterate by H2 error).

    Attributes
    ----------
    V, W : (2n, r) float
        Orthonormal right and left bases of the best iterate (pass them to
        ``projection.make_reduced_model``).
    A, B, C : (r, r), (r, m), (p, r) float
        Backward-Euler projected reduced model in the coordinates ``W_effᵀx`` of these bases;
        ``C`` for the fitted outputs ``which``.
    shifts : (r,) complex
        The interpolation points ``σ_i`` used to build ``V, W``.
    right_directions : (r, m) complex
        ``b̂_i`` (row i) used with ``σ_i``.
    left_directions : (p, r) complex
        ``ĉ_i`` (column i) used with ``σ_i``.
    h2_error : float
        Relative H2 error (56) of the best iterate.
    best_iteration : int
        Iteration that produced it (1-based; 0 would be the initial model).
    iterations : int
        Iterations done.
    converged : bool
        Whether the relative shift change fell below ``tol``.
    stop_reason : str
        ``"converged"``, ``"stagnated"`` (no H2 progress over ``patience`` iterations),
        ``"rank-loss"`` (the next basis was numerically rank deficient: the transfer function
        is numerically of lower order than r) or ``"max_iter"``.
    shift_change_history, h2_error_history : list of float
        Per iteration.
    full_h2_norm : float
    which : str
    """

    V: np.ndarray
    W: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    shifts: np.ndarray
    right_directions: np.ndarray
    left_directions: np.ndarray
    h2_error: float
    best_iteration: int
    iterations: int
    converged: bool
    stop_reason: str = "max_iter"
    shift_change_history: list = field(default_factory=list)
    h2_error_history: list = field(default_factory=list)
    full_h2_norm: float = float("nan")
    which: str = "all"

    def info(self) -> dict:
        """Plain-data summary for ``ReducedModel.info``."""
        return {
            "shifts_real": np.real(self.shifts).tolist(),
            "shifts_imag": np.imag(self.shifts).tolist(),
            "converged": bool(self.converged),
            "stop_reason": self.stop_reason,
            "iterations": int(self.iterations),
            "best_iteration": int(self.best_iteration),
            "h2_error": float(self.h2_error),
            "shift_change_history": [float(x) for x in self.shift_change_history],
            "h2_error_history": [float(x) for x in self.h2_error_history],
            "fitted_outputs": self.which,
        }


def modal_basis(Phi: np.ndarray) -> np.ndarray:
    """``blockdiag(Φ, Φ)`` on ``x = (v, q)``, (2n, 2k): invariant under ``A`` for Rayleigh damping."""
    n, k = Phi.shape
    V = np.zeros((2 * n, 2 * k))
    V[:n, :k] = Phi
    V[n:, k:] = Phi
    return V


def _initial_model(system: DiscreteSystem, r: int, which: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A modal reduced model of order r: the r//2 modes with the largest modal H2 norm among
    the lowest ``INIT_MODE_FACTOR · r`` modes (plus, for odd r, one real pole)."""
    from .norms import dense_h2_norm

    model = system.model
    n_pairs = r // 2
    k = min(model.n, max(INIT_MODE_FACTOR * r, n_pairs + 2))
    omega_sq, Phi = lowest_modes(model.K, model.M, k)
    omega = np.sqrt(np.clip(omega_sq, 0.0, None))
    scores = []
    for j in range(Phi.shape[1]):
        Vj = modal_basis(Phi[:, j : j + 1])
        Aj, Bj, _ = project_backward_euler(model, Vj, Vj)
        Cj = reduced_outputs(model, Vj, which)
        scores.append(dense_h2_norm(Aj, Bj, Cj))
    chosen = np.sort(np.argsort(scores)[::-1][:n_pairs]) if n_pairs else np.array([], dtype=int)
    V = modal_basis(Phi[:, chosen])
    A, B, _ = project_backward_euler(model, V, V)
    C = reduced_outputs(model, V, which)
    if r % 2:
        # one extra real pole: the backward-Euler image of the slowest mode's frequency
        lam = 1.0 / (1.0 + model.h * omega[0])
        dc = np.real(system.transfer(1.0, which=which))
        U, _, Zt = np.linalg.svd(dc)
        A = sla.block_diag(A, [[lam]])
        B = np.vstack([B, Zt[:1] * (1.0 - lam)])
        C = np.hstack([C, U[:, :1]])
    return A, B, C


def _pole_data(A: np.ndarray, B: np.ndarray, C: np.ndarray):
    lam, X = np.linalg.eig(A)
    # mirror unstable poles into the unit disk (the shift 1/λ must lie outside it)
    bad = np.abs(lam) >= 1.0
    lam = np.where(bad, 1.0 / np.conj(np.where(bad, lam, 1.0)), lam)
    bhat = np.linalg.solve(X, B.astype(complex))  # (r, m): row i is b̂_iᵀ
    chat = C @ X  # (p, r)
    return lam, bhat, chat


def _bases(system: DiscreteSystem, lam, bhat, chat, Cq_all_T, G_dense):
    """Real bases from the tangential solves; returns V, W and the used shifts/directions."""
    model = system.model
    n = model.n
    r = len(lam)
    Vcols, Wcols = [], []
    for i in range(r):
        if lam[i].imag < 0:
            continue  # its conjugate partner provides Re/Im
        sigma = 1.0 / lam[i]
        rhs_v = G_dense @ bhat[i]
        rhs_w = np.zeros(2 * n, dtype=complex)
        rhs_w[n:] = Cq_all_T @ chat[:, i]
        if lam[i].imag == 0:
            sigma = sigma.real
            v = system.shifted_solve(sigma, rhs_v)
            w = system.shifted_solve(sigma, rhs_w, transpose=True)
            # a real pole has a real eigenvector up to a complex phase: take the dominant part
            Vcols.append(_real_part_dominant(v))
            Wcols.append(_real_part_dominant(w))
        else:
            v = system.shifted_solve(sigma, rhs_v)
            w = system.shifted_solve(sigma, rhs_w, transpose=True)
            Vcols += [v.real, v.imag]
            Wcols += [w.real, w.imag]
    V = np.column_stack(Vcols)
    W = np.column_stack(Wcols)
    if V.shape[1] != r:
        raise NumericalError(f"irka: {V.shape[1]} basis columns for order {r} (unpaired complex poles)")
    V, RV = np.linalg.qr(V)
    W, RW = np.linalg.qr(W)
    for R, name in ((RV, "V"), (RW, "W")):
        d = np.abs(np.diag(R))
        if d.min() <= BASIS_RANK_RTOL * d.max():
            raise _RankLoss(
                f"irka: the {name} basis lost rank at order {r} (coinciding shifts, or the transfer "
                "function is numerically of lower order); try a lower order"
            )
    return V, W


class _RankLoss(NumericalError):
    """The tangential Krylov basis is numerically rank deficient."""


def _real_part_dominant(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v)
    if np.isrealobj(v):
        return v
    k = int(np.argmax(np.abs(v)))
    phase = v[k] / abs(v[k]) if v[k] != 0 else 1.0
    return np.real(v / phase)


def _shift_change(old: np.ndarray, new: np.ndarray) -> float:
    """max_i |σ_i⁺ − σ_i| / |σ_i| after the best one-to-one matching of the two shift sets."""
    cost = np.abs(old[:, None] - new[None, :])
    rows, cols = linear_sum_assignment(cost)
    return float(np.max(cost[rows, cols] / np.abs(old[rows])))


def irka(
    system: DiscreteSystem,
    r: int,
    which: str = "all",
    init: ReducedModel | tuple | None = None,
    tol: float = IRKA_SHIFT_TOL,
    max_iter: int = IRKA_MAX_ITER,
    patience: int | None = IRKA_PATIENCE,
    full: ImpulseResponse | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> IrkaResult:
    """Discrete-time MIMO IRKA on the sparse descriptor model (method.md §3).

    Parameters
    ----------
    system : DiscreteSystem
        Full-order backward-Euler model.
    r : int
        Reduced order, ``1 ≤ r < 2n``.
    which : {"all", "measured", "tracked"}
        Outputs fitted (default: measured and tracked stacked, duplicates removed).
    init : ReducedModel, (A, B, C) tuple or None
        Starting model (its poles and directions give the first shifts). None: modal
        initialisation (lowest modes of ``Kφ = ω²Mφ``, their backward-Euler poles).
        A ReducedModel's outputs are recomputed as ``C V`` for ``which``.
    tol : float
        Stop when the relative shift change is below ``tol``.
    max_iter : int
    patience : int or None
        Stop (``stop_reason="stagnated"``, ``converged=False``) after this many iterations
        without the best relative H2 error improving by more than ``IRKA_STALL_RTOL``;
        None never stops for stagnation.
    full : ImpulseResponse or None
        The full impulse response for ``which`` (computed if None), for the H2 errors.
    progress : callable(str, float) or None

    Returns
    -------
    IrkaResult
        The iterate with the smallest H2 error.
    """
    model = system.model
    if not (isinstance(r, (int, np.integer)) and 1 <= r < model.nx):
        raise InputError(f"irka: order r must be an integer in [1, {model.nx - 1}], got {r!r}")
    if max_iter < 1:
        raise InputError(f"irka: max_iter must be >= 1, got {max_iter}")
    if full is None:
        full = impulse_response(system, which, tol=IMPULSE_TAIL_RTOL)
    Cq = model.output_rows(which)
    Cq_T = Cq.T.tocsr()
    G_dense = model.G().toarray()

    if init is None:
        A, B, C = _initial_model(system, r, which)
    elif isinstance(init, ReducedModel):
        A, B, C = init.A, init.B, reduced_outputs(model, init.V, which)
    else:
        A, B, C = (np.asarray(x, dtype=float) for x in init)
    if A.shape != (r, r):
        raise InputError(f"irka: the initial model has order {A.shape[0]}, expected {r}")

    lam, bhat, chat = _pole_data(A, B, C)
    best = None
    shift_hist: list[float] = []
    err_hist: list[float] = []
    converged = False
    stop_reason = "max_iter"
    last_progress_it, progress_err = 0, np.inf
    it = 0
    for it in range(1, max_iter + 1):
        sigma = 1.0 / lam
        try:
            V, W = _bases(system, lam, bhat, chat, Cq_T, G_dense)
        except _RankLoss:
            system.clear_shift_cache()
            if best is None:
                raise
            stop_reason = "rank-loss"
            break
        system.clear_shift_cache()
        A, B, _ = project_backward_euler(model, V, W)
        C = reduced_outputs(model, V, which)
        stable = spectral_radius(A) < 1.0
        err = h2_error(system, (A, B, C), full, which).relative if stable else np.inf
        err_hist.append(err)
        # ties (within rounding) go to the later iterate, which is nearer the fixed point
        if best is None or err <= best["err"] * (1.0 + BEST_TIE_RTOL):
            best = dict(err=err, it=it, V=V, W=W, A=A, B=B, C=C, sigma=sigma, bhat=bhat, chat=chat)
        lam_new, bhat, chat = _pole_data(A, B, C)
        change = _shift_change(sigma, 1.0 / lam_new)
        shift_hist.append(change)
        lam = lam_new
        if progress is not None:
            progress(f"IRKA r={r}: iteration {it}, shift change {change:.1e}, H2 error {err:.2e}", it / max_iter)
        if change < tol:
            converged, stop_reason = True, "converged"
            break
        if best["err"] < progress_err * (1.0 - IRKA_STALL_RTOL):
            last_progress_it, progress_err = it, best["err"]
        elif patience is not None and it - last_progress_it >= patience:
            stop_reason = "stagnated"
            break
    if not np.isfinite(best["err"]):
        raise NumericalError(f"irka: no stable reduced model of order {r} in {it} iterations")
    return IrkaResult(
        V=best["V"],
        W=best["W"],
        A=best["A"],
        B=best["B"],
        C=best["C"],
        shifts=best["sigma"],
        right_directions=best["bhat"],
        left_directions=best["chat"],
        h2_error=float(best["err"]),
        best_iteration=int(best["it"]),
        iterations=it,
        converged=converged,
        stop_reason=stop_reason,
        shift_change_history=shift_hist,
        h2_error_history=err_hist,
        full_h2_norm=full.h2_norm,
        which=which,
    )
