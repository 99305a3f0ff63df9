"""Modal truncation, the structural-dynamics baseline (method.md §3).

The lowest ``k`` eigenpairs of ``K φ = ω² M φ`` (shift-invert Lanczos through one sparse
factorisation, :func:`softtrack_cli.fem.modal.lowest_modes`), ``Φ`` M-orthonormal
(``ΦᵀMΦ = I``, ``ΦᵀKΦ = Ω²``). The right basis of ``x = (v, q)`` is ::

    V = [[Φ, 0], [0, Φ]]          (r = 2k),

and the effective left basis ``W_r = [[MΦ, 0], [0, MΦ]]`` (``W_rᵀV = I``). With Rayleigh damping
``D = a_M M + a_K K`` one has ``Sφ = s M φ``, ``s = 1 + h(a_M + a_K ω²) + h²ω²``, so ``A`` maps
``span V`` into itself and ``Aᵀ`` maps ``span W_r`` into itself: the projection is the spectral
one, ``A V = V A_r`` exactly, and the modelling error ρ of method.md §4 vanishes (see there
why η = 0 then certifies nothing about the outputs). The descriptor left basis passed to
``make_reduced_model`` is ``W = E⁻ᵀ W_r``.

Input rank (method.md §3): with exact backward Euler ``B_r = W_rᵀB = [b; h b]`` in the
``(v, q)`` split, ``b = h diag(1/s) ΦᵀHᵀ``, so ``rank B_r ≤ min(k, m) = min(r/2, m)``: the
split of method.md §4 needs ``B_r`` of full column rank ``m``, hence ``r ≥ 2m``. The rank is
reported in ``info`` (it is the same for the zero-order-hold design model, whose input matrix
is an invertible map of ``[ΦᵀHᵀ; 0]``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..errors import NumericalError, ParameterError
from ..fem.modal import lowest_modes
from .pod import left_basis_from_effective

#: Relative accuracy asked of ARPACK for the eigenpairs (Ritz residual relative to |θ|);
#: far below what changes a reduced model, cheap in shift-invert mode.
EIGSH_TOL: float = 1e-12

#: Singular values of ``B_r`` below this fraction of the largest count as zero for its rank
#: (the exact ``[b; hb]`` structure leaves rounding at about 1e-16 relative).
INPUT_RANK_RTOL: float = 1e-10

#: Relative deviation of ``ΦᵀDΦ`` from diagonal above which damping is reported as
#: non-modal (then ``span V`` is not invariant and ρ ≠ 0).
MODAL_DAMPING_RTOL: float = 1e-8

#: Two natural frequencies closer than this (relative) form a close pair: a symmetric body's
#: bending pair, split by mesh asymmetry only (the default trunk: 3.808 / 3.822 Hz, 0.36 %).
#: Truncating between them keeps one bending direction and drops the other.
CLOSE_PAIR_RTOL: float = 1e-2

Progress = Callable[[str, float], None] | None


@dataclass(frozen=True)
class ModalBases:
    """Modal truncation bases of order ``r = 2k``.

    Attributes
    ----------
    V : (2n, r) float
        ``[[Φ, 0], [0, Φ]]``: columns ``0..k−1`` carry ``φ_i`` in ``v``, ``k..r−1`` in ``q``.
    W : (2n, r) float
        Descriptor left basis ``E⁻ᵀ W_r``.
    W_effective : (2n, r) float
        ``[[MΦ, 0], [0, MΦ]]``, ``W_rᵀ V = I``.
    omega : (k,) float, rad/s
        Natural angular frequencies ``ω_i``, increasing.
    frequency_hz : (k,) float, Hz
        ``ω_i / 2π``.
    damping_ratio : (k,) float
        ``ζ_i = φ_iᵀ D φ_i / (2 ω_i)`` (exact for Rayleigh damping).
    info : dict
    """

    V: np.ndarray
    W: np.ndarray
    W_effective: np.ndarray
    omega: np.ndarray
    frequency_hz: np.ndarray
    damping_ratio: np.ndarray
    info: dict = field(default_factory=dict)


def _check_mode_count(k: int, n: int) -> None:
    """The modes asked of the eigensolver for an order: ``1 ≤ k < n``."""
    if not 1 <= k < n:
        raise ParameterError("k", f"modal truncation needs 1 ≤ k < n = {n} modes, got {k}")


def _check_order(order) -> int:
    if not isinstance(order, (int, np.integer)) or isinstance(order, bool) or order < 2 or order % 2:
        raise ParameterError(
            "order", f"must be a positive even integer (each mode φ of the modal truncation enters "
            f"in v and in q), got {order!r}"
        )
    return int(order)


def _bases_from_modes(system, w2: np.ndarray, Phi: np.ndarray, k: int, shift: float) -> ModalBases:
    """Bases of order ``2k`` from (at least) the ``k`` lowest modes; a ``k+1``-th one, when
    given, tells whether the truncation splits a close pair."""
    model = system.model
    n, m = model.n, model.m
    if np.any(w2[:k] <= 0):
        raise NumericalError(f"modal truncation: nonpositive eigenvalue ω² = {w2[:k].min():.3e} (is K singular?)")
    omega = np.sqrt(w2[:k])
    P = Phi[:, :k]
    MPhi = np.asarray(model.M @ P)
    Dr = P.T @ (model.D @ P)
    zeta = np.diag(Dr) / (2.0 * omega)
    off = np.abs(Dr - np.diag(np.diag(Dr))).max() / max(np.abs(np.diag(Dr)).max(), 1e-300)
    Z = np.zeros((n, k))
    V = np.block([[P, Z], [Z, P]])
    W_eff = np.block([[MPhi, Z], [Z, MPhi]])
    W = left_basis_from_effective(system, W_eff)
    rank, sv = _input_rank(W_eff.T @ system.apply_B(np.eye(m)))
    splits = bool(w2.size > k and np.sqrt(w2[k]) - omega[k - 1] <= CLOSE_PAIR_RTOL * omega[k - 1])
    info = {
        "n_modes": k,
        "shift": float(shift),
        "frequency_hz": (omega / (2 * np.pi)).tolist(),
        "damping_ratio": zeta.tolist(),
        "modal_damping": bool(off <= MODAL_DAMPING_RTOL),
        "damping_offdiagonal_rel": float(off),
        "splits_close_pair": splits,
        "next_frequency_hz": float(np.sqrt(max(w2[k], 0.0)) / (2 * np.pi)) if w2.size > k else None,
    }
    info.update(_rank_info(rank, sv, m, 2 * k))
    return ModalBases(V, W, W_eff, omega, omega / (2 * np.pi), zeta, info)


def _input_rank(B_r: np.ndarray) -> tuple[int, np.ndarray]:
    sv = np.linalg.svd(B_r, compute_uv=False)
    rank = int(np.sum(sv > INPUT_RANK_RTOL * sv[0])) if sv.size and sv[0] > 0 else 0
    return rank, sv


def _rank_info(rank: int, sv: np.ndarray, m: int, r: int) -> dict:
    return {
        "rank_B_r": rank,
        "B_r_singular_values": sv.tolist(),
        "bound_split_possible": bool(rank == m and r > m),
        "bound_split_note": (
            f"B_r = [b; h b] in the (v, q) split has rank {rank} ≤ min(r/2, m) = {min(r // 2, m)}; "
            f"the split of method.md §4 needs rank m = {m}, i.e. r ≥ 2m = {2 * m}"
        ),
    }


def modal_bases(
    system,
    order: int,
    *,
    shift: float = 0.0,
    tol: float = EIGSH_TOL,
    progress: Progress = None,
) -> ModalBases:
    """Modal truncation bases of order ``r = 2k`` (method.md §3).

    Parameters
    ----------
    system : DiscreteSystem
        Factorised backward-Euler descriptor model (method.md §2).
    order : int
        ``r``, even (``k = r/2`` modes, each in ``v`` and in ``q``).
    shift : float, rad²/s²
        Shift of the shift-invert eigensolver.
    tol : float
        ARPACK tolerance.
    progress : callable(str, float) or None

    Returns
    -------
    ModalBases
        ``info["splits_close_pair"]`` is true when ``ω_{k+1} − ω_k ≤ CLOSE_PAIR_RTOL ω_k``:
        the basis then holds one member of a (nearly) symmetric pair, e.g. one bending
        direction of the trunk without the other.
    """
    k = _check_order(order) // 2
    model = system.model
    if progress is not None:
        progress(f"modal truncation: {k} lowest modes of K φ = ω² M φ", 0.0)
    k_solve = k + 1 if k + 1 < model.n else k
    _check_mode_count(k_solve, model.n)
    w2, Phi = lowest_modes(model.K, model.M, k_solve, shift=shift, backend=getattr(system, "backend", "auto"), tol=tol)
    bases = _bases_from_modes(system, w2, Phi, k, shift)
    if progress is not None:
        progress("modal truncation: bases", 1.0)
    return bases


def _finish(system, bases: ModalBases, design: str, coordinates: str):
    from .projection import make_reduced_model

    rm = make_reduced_model(
        system, bases.V, bases.W, "modal", design=design, coordinates=coordinates, info=dict(bases.info)
    )
    rank, sv = _input_rank(rm.B)
    info = dict(rm.info)
    info.update(_rank_info(rank, sv, rm.m, rm.r))
    return dataclasses.replace(rm, info=info)


def modal_truncation(
    system,
    order: int,
    *,
    design: str = "zoh",
    coordinates: str = "balanced",
    shift: float = 0.0,
    tol: float = EIGSH_TOL,
    progress: Progress = None,
):
    """Modal truncation of order ``r = 2k`` as a :class:`ReducedModel` (method.md §3).

    Parameters
    ----------
    system : DiscreteSystem
    order : int
        ``r``, even.
    design : {"zoh", "backward-euler"}
        Passed to ``make_reduced_model`` (method.md §8).
    coordinates : {"balanced", "as-is"}
        Passed to ``make_reduced_model``.
    shift, tol, progress
        As :func:`modal_bases`.

    Returns
    -------
    ReducedModel
        ``method="modal"``; ``info["rank_B_r"]`` is the rank of the returned ``B``.
    """
    bases = modal_bases(system, order, shift=shift, tol=tol, progress=progress)
    return _finish(system, bases, design, coordinates)


def modal_reducer(
    system,
    *,
    design: str = "zoh",
    coordinates: str = "balanced",
    shift: float = 0.0,
    tol: float = EIGSH_TOL,
    max_order: int | None = None,
    progress: Progress = None,
) -> Callable[[int], object]:
    """A callable ``r ↦ ReducedModel`` that solves the eigenproblem once per largest order.

    The eigenpairs are kept and solved again only for a larger order than seen before.
    Parameters as :func:`modal_truncation`, and

    max_order : int or None
        The largest order the callable will be asked (an H2 table's): the first call solves
        for that many modes at once, instead of once more for every larger order.
    """
    cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    model = system.model
    k_ahead = 0 if max_order is None else max(int(max_order), 0) // 2

    def reduce(order: int):
        k = _check_order(order) // 2
        k_solve = min(max(k, k_ahead) + 1, max(k, model.n - 1))
        if "modes" not in cache or cache["modes"][0].size < k_solve:
            _check_mode_count(k_solve, model.n)
            cache["modes"] = lowest_modes(
                model.K, model.M, k_solve, shift=shift, backend=getattr(system, "backend", "auto"), tol=tol
            )
            if progress is not None:
                progress(f"modal truncation: {k_solve} modes", 1.0)
        w2, Phi = cache["modes"]
        return _finish(system, _bases_from_modes(system, w2, Phi, k, shift), design, coordinates)

    return reduce
