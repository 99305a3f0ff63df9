"""Choosing the reduced order by a criterion (method.md §3 "The order", §8).

The smallest candidate order ``r`` whose reduced model

1. reproduces the full model's DC-gain singular values (each within ``dc_rtol``, relative):
   losing one (the trunk's "saddle" cable pattern at r = 6) makes the observer and the
   controller ill-conditioned;
2. has a relative H2 error (56) below ``h2_tol``;
3. contains every lightly damped, visible mode up to ``nyquist_factor`` × the Nyquist
   frequency ``1/(2h)``: leaving the 15 Hz mode of the trunk out destabilised the robot
   (spillover, §8);
4. is admissible for the design: its design model (the one the LMIs use, e.g. the
   zero-order-hold one) is stable, and whatever else the caller's ``admissible`` check
   asks (the decoupled reference model needs ``r`` a multiple of the tracked outputs). An
   IRKA or BT projection can be unstable at one order and fine at the next (the trunk at
   r = 24): such an order is skipped with its reason, and the next candidate is tried.

Modes are the lowest eigenpairs of ``Kφ = ω²Mφ`` (shift-invert Lanczos), with damping ratio
``ζ = φᵀDφ / (2ω)`` (``ΦᵀMΦ = I``; exactly ``a_M/(2ω) + a_Kω/2`` for Rayleigh damping) and
continuous poles ``s = −ζω ± iω√(1 − ζ²)``. "Lightly damped" is ``ζ < damping_threshold``;
"visible" is a modal peak gain ``‖Cφ‖‖φᵀHᵀ‖ / (2ζω²)`` at least ``visibility_tol`` of the
largest one (a mode the inputs do not excite or the outputs do not see cannot spill over).
A reduced model contains a mode when one of its continuous poles (``eig(A_cont)`` for a
``"zoh"`` design, ``(1 − 1/λ)/h`` for a backward-Euler one, the inverse of ``λ = 1/(1 − sh)``)
lies within ``pole_rtol · |s|`` of it, each reduced pole serving one mode at most.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import DC_RTOL, H2_TOL, DAMPING_THRESHOLD, NYQUIST_FACTOR, POLE_RTOL
from ..errors import DesignImpossibleError, InputError, NumericalError
from ..fem.modal import lowest_modes
from ..model.descriptor import DiscreteSystem
from .norms import ImpulseResponse, dc_gain, h2_error, impulse_response, reduced_dc_gain
from .projection import reduced_outputs
from .types import ReducedModel

#: Default visibility threshold (modal peak gain relative to the largest).
VISIBILITY_TOL: float = 1e-3

#: DC singular values below this fraction of the largest are structurally zero (more
#: outputs than inputs, dependent rows): they are compared absolutely, against it.
DC_ZERO_FLOOR: float = 1e-10

#: Cap on the number of modes computed when searching up to the cut-off frequency.
MAX_MODES: int = 400


@dataclass(frozen=True)
class Mode:
    """One structural mode.

    Attributes
    ----------
    frequency_hz : float, Hz
        Undamped natural frequency ``ω/2π``.
    damping_ratio : float
    pole : complex, 1/s
        Continuous pole ``−ζω + iω√(1 − ζ²)`` (upper half plane; real if overdamped).
    peak_gain : float
        ``‖Cφ‖‖φᵀHᵀ‖ / (2ζω²)`` (output units per N).
    visible : bool
    """

    frequency_hz: float
    damping_ratio: float
    pole: complex
    peak_gain: float
    visible: bool


@dataclass(frozen=True)
class OrderRow:
    """One candidate order of the table.

    Attributes
    ----------
    r : int
    h2_error : float
        Relative H2 error (56) (``inf`` if the reducer failed).
    dc_singular_values : (k,) float
        Of the reduced DC gain.
    dc_max_rel_deviation : float
        ``max_i |σ_r,i − σ_i| / max(σ_i, DC_ZERO_FLOOR σ_1)``.
    missing_modes_hz : tuple of float
        Required modes with no reduced pole near them.
    passes : bool
    error : str or None
        Why the reducer failed, if it did.
    info : dict
        The reducer's ``ReducedModel.info`` (convergence, ...).
    inadmissible : str or None
        Why the order cannot be used for the design although it may meet 1–3 (criterion 4).
    """

    r: int
    h2_error: float
    dc_singular_values: np.ndarray
    dc_max_rel_deviation: float
    missing_modes_hz: tuple
    passes: bool
    error: str | None = None
    info: dict = field(default_factory=dict)
    inadmissible: str | None = None

    @property
    def verdict(self) -> str:
        """Why this order was taken or skipped, in words."""
        if self.error:
            return f"failed: {self.error}"
        if self.inadmissible:
            return f"skipped: {self.inadmissible}"
        if self.passes:
            return "passes"
        why = []
        if self.missing_modes_hz:
            why.append("misses " + ", ".join(f"{f:.2f} Hz" for f in self.missing_modes_hz))
        return "; ".join(why) if why else "H2 error or DC gain above tolerance"


@dataclass(frozen=True)
class OrderSelection:
    """Result of :func:`select_order`.

    Attributes
    ----------
    order : int or None
        The smallest passing candidate, None if none passes.
    table : tuple of OrderRow
        One row per evaluated candidate, ascending ``r``.
    required_modes : tuple of Mode
        Lightly damped visible modes below the cut-off.
    all_modes : tuple of Mode
        Every mode computed (up to the cut-off or ``MAX_MODES``).
    dc_singular_values : (k,) float
        Of the full model.
    full_h2_norm : float
    criteria : dict
        The tolerances used.
    """

    order: int | None
    table: tuple
    required_modes: tuple
    all_modes: tuple
    dc_singular_values: np.ndarray
    full_h2_norm: float
    criteria: dict


def structural_modes(
    system: DiscreteSystem,
    cutoff_hz: float,
    damping_threshold: float = DAMPING_THRESHOLD,
    visibility_tol: float = VISIBILITY_TOL,
    which: str = "all",
    max_modes: int = MAX_MODES,
) -> tuple[list[Mode], list[Mode]]:
    """Modes up to ``cutoff_hz`` and the lightly damped visible ones among them.

    Returns
    -------
    all_modes : list of Mode
        Every computed mode with frequency ≤ ``cutoff_hz``.
    required : list of Mode
        Those with ``ζ < damping_threshold`` and ``visible``.
    """
    model = system.model
    n = model.n
    k = min(n, 12)
    while True:
        omega_sq, Phi = lowest_modes(model.K, model.M, k)
        omega = np.sqrt(np.clip(omega_sq, 0.0, None))
        if omega[-1] > 2 * np.pi * cutoff_hz or k >= min(n, max_modes):
            break
        k = min(2 * k, n, max_modes)
    keep = omega <= 2 * np.pi * cutoff_hz
    omega, Phi = omega[keep], Phi[:, keep]
    zeta = np.einsum("ij,ij->j", Phi, model.D @ Phi) / (2 * omega)
    Cq = model.output_rows(which)
    cn = np.linalg.norm(np.asarray(Cq @ Phi), axis=0)
    bn = np.linalg.norm(np.asarray(model.H @ Phi), axis=0)
    peak = cn * bn / (2 * np.maximum(zeta, 1e-300) * omega**2)
    top = peak.max() if peak.size else 0.0
    modes = []
    for w, z, p in zip(omega, zeta, peak):
        pole = complex(-z * w, w * np.sqrt(1 - z * z)) if z < 1 else complex(-z * w + w * np.sqrt(z * z - 1), 0.0)
        modes.append(Mode(float(w / (2 * np.pi)), float(z), pole, float(p), bool(p >= visibility_tol * top)))
    required = [md for md in modes if md.damping_ratio < damping_threshold and md.visible]
    return modes, required


def continuous_poles(rm: ReducedModel) -> np.ndarray:
    """Continuous poles of a reduced model (1/s): ``eig(A_cont)``, or ``(1 − 1/λ)/h`` for BE."""
    if rm.A_cont is not None:
        return np.linalg.eigvals(rm.A_cont)
    if rm.design != "backward-euler":
        raise InputError(f"order: a {rm.design!r} reduced model needs A_cont to locate its modes")
    lam = np.linalg.eigvals(rm.A)
    return (1.0 - 1.0 / lam) / rm.h


def missing_modes(rm: ReducedModel, required: Sequence[Mode], pole_rtol: float = POLE_RTOL) -> list[Mode]:
    """Required modes with no reduced pole within ``pole_rtol · |s|`` (one-to-one matching)."""
    if not required:
        return []
    s = continuous_poles(rm)
    s = s[s.imag >= 0]
    target = np.array([md.pole for md in required])
    if s.size == 0:
        return list(required)
    cost = np.abs(target[:, None] - s[None, :]) / np.abs(target)[:, None]
    rows, cols = linear_sum_assignment(cost)
    ok = np.zeros(len(required), dtype=bool)
    ok[rows[cost[rows, cols] <= pole_rtol]] = True
    return [md for md, good in zip(required, ok) if not good]


def select_order(
    system: DiscreteSystem,
    candidates: Sequence[int],
    reducer: Callable[[int], ReducedModel],
    *,
    dc_rtol: float = DC_RTOL,
    h2_tol: float = H2_TOL,
    damping_threshold: float = DAMPING_THRESHOLD,
    nyquist_factor: float = NYQUIST_FACTOR,
    pole_rtol: float = POLE_RTOL,
    visibility_tol: float = VISIBILITY_TOL,
    which: str = "all",
    stop_at_first: bool = False,
    full: ImpulseResponse | None = None,
    admissible: Callable[[int, ReducedModel], str | None] | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> OrderSelection:
    """The smallest candidate order meeting the DC-gain, H2 and mode criteria (method.md §3).

    Parameters
    ----------
    system : DiscreteSystem
    candidates : sequence of int
        Orders to try (evaluated ascending).
    reducer : callable(r) -> ReducedModel
        E.g. ``lambda r: make_reduced_model(system, *bases(r), "irka")``. A
        ``DesignImpossibleError`` or ``NumericalError`` marks that order as failed.
    dc_rtol : float
        Relative tolerance on each DC-gain singular value.
    h2_tol : float
        Tolerance on the relative H2 error.
    damping_threshold : float
        Modes with ``ζ`` below it are "lightly damped".
    nyquist_factor : float
        Cut-off frequency ``nyquist_factor / (2h)`` (Hz) of the required modes.
    pole_rtol : float
        See :func:`missing_modes`.
    visibility_tol : float
        See :func:`structural_modes`.
    which : str
        Outputs of the DC gain and H2 error (default: measured and tracked).
    stop_at_first : bool
        Stop at the first passing order (otherwise the whole table is computed).
    full : ImpulseResponse or None
        Shared full impulse response for ``which``.
    admissible : callable(r, ReducedModel) -> str or None, optional
        Criterion 4 beyond the model's own stability: the reason the order cannot be used
        (None: it can). Called only for orders that meet criteria 1–3.
    progress : callable(str, float) or None

    Returns
    -------
    OrderSelection
    """
    cands = sorted({int(r) for r in candidates})
    if not cands or cands[0] < 1:
        raise InputError(f"order: candidate orders must be positive integers, got {list(candidates)}")
    for name, val in (("dc_rtol", dc_rtol), ("h2_tol", h2_tol), ("pole_rtol", pole_rtol)):
        if not val > 0:
            raise InputError(f"order: {name} must be > 0, got {val}")
    model = system.model
    cutoff = nyquist_factor * 0.5 / model.h
    all_modes, required = structural_modes(system, cutoff, damping_threshold, visibility_tol, which)
    if full is None:
        full = impulse_response(system, which)
    sv_full = np.linalg.svd(dc_gain(system, which), compute_uv=False)
    floor = DC_ZERO_FLOOR * (sv_full[0] if sv_full.size else 1.0)
    rows: list[OrderRow] = []
    chosen = None
    for j, r in enumerate(cands):
        if progress is not None:
            progress(f"order: r = {r}", j / len(cands))
        try:
            rm = reducer(r)
        except (DesignImpossibleError, NumericalError) as exc:
            rows.append(OrderRow(r, np.inf, np.array([]), np.inf, tuple(md.frequency_hz for md in required), False, str(exc)))
            continue
        C = reduced_outputs(model, rm.V, which)
        err = h2_error(system, (rm.A, rm.B, C), full, which).relative
        sv = np.linalg.svd(reduced_dc_gain(rm.A, rm.B, C), compute_uv=False)
        k = min(sv.size, sv_full.size)
        dev = float(np.max(np.abs(sv[:k] - sv_full[:k]) / np.maximum(sv_full[:k], floor))) if k else np.inf
        miss = missing_modes(rm, required, pole_rtol)
        passes = bool(err <= h2_tol and dev <= dc_rtol and not miss)
        why = None
        if passes:
            rho = float(np.max(np.abs(np.linalg.eigvals(rm.A)))) if rm.A.size else 0.0
            if not rho < 1.0:
                why = f"the reduced model is unstable (spectral radius {rho:.4g})"
            elif admissible is not None:
                why = admissible(r, rm)
            passes = why is None
        rows.append(OrderRow(r, float(err), sv, dev, tuple(md.frequency_hz for md in miss), passes, None,
                             dict(rm.info), inadmissible=why))
        if passes and chosen is None:
            chosen = r
            if stop_at_first:
                break
    if progress is not None:
        progress("order: done", 1.0)
    return OrderSelection(
        order=chosen,
        table=tuple(rows),
        required_modes=tuple(required),
        all_modes=tuple(all_modes),
        dc_singular_values=sv_full,
        full_h2_norm=full.h2_norm,
        criteria=dict(
            dc_rtol=dc_rtol,
            h2_tol=h2_tol,
            damping_threshold=damping_threshold,
            nyquist_factor=nyquist_factor,
            cutoff_hz=cutoff,
            pole_rtol=pole_rtol,
            visibility_tol=visibility_tol,
            outputs=which,
        ),
    )
