"""The closed loop of controller and observer as the certificate sees it (method.md §7).

Closed loop (22)–(24). With ``ξ = (z, e_o) = (e_t, x_r*, x_i, e_ox, e_oD)`` ∈ R^{n_ξ}
(``n_ξ = 2r + p_t + r + N``) ::

    ξ⁺ = G ξ + B̃ s* + Ẽ ε,
    G  = [[A_c − B̄ K_c, B_e], [0, A_o − K_o C_o]],   B̃ = [B_s; 0],   Ẽ = [B_ε; [B_r⊥; 0]],

``B_e e_o = B̄ (L e_ox + (d_u − d̂_u))`` (method.md §6), ``B_s = [B_r N_ff − B_r*; B_r*; 0]``.
``T`` of (37) maps ``ζ = (x_r, x_r*, x_i, e_o)`` to ``ξ = T ζ``; ``C_x`` picks ``x_r`` out of ``ξ``.
For the model-following law (method.md §6b) ``ξ = (e_t, x_i, e_o)``: the reference generator
is outside the loop and ``s*`` does not enter it.

The matrices are computed from the stored gains of a :class:`~softtrack_cli.lmi.loop.LoopDesign`,
with rounding-error radii (:func:`closed_loop_bounded`) for the re-checks of
:mod:`~softtrack_cli.lmi.iss_verify`, or as plain floats (:func:`build_closed_loop`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..errors import InputError
from .loop import LoopDesign
from .observer import orthonormal_complement
from .verify import Bounded


class ClosedLoop(NamedTuple):
    """The matrices of (22)–(24) and (37).

    Attributes
    ----------
    G : (n_ξ, n_ξ) float
        State matrix on ``ξ = (e_t, x_r*, x_i, e_ox, e_oD)``.
    B_tilde : (n_ξ, m_s) float
        Input of ``s*``.
    E_tilde : (n_ξ, n_ε) float
        Input of ``ε``.
    T : (n_ξ, n_ξ) float
        (37): ``ξ = T ζ``, ``ζ = (x_r, x_r*, x_i, e_o)`` (``e_t = x_r − x_r*``).
    """

    G: np.ndarray
    B_tilde: np.ndarray
    E_tilde: np.ndarray
    T: np.ndarray


def bounded_blocks(rows: list[list[Bounded]]) -> Bounded:
    """The block matrix of Bounded blocks ``rows`` (``np.block`` of midpoints and of radii)."""
    return Bounded(np.block([[b.mid for b in row] for row in rows]),
                   np.block([[b.rad for b in row] for row in rows]))


def _zero(shape: tuple[int, int]) -> Bounded:
    return Bounded.exact(np.zeros(shape))


def _uncertainty_basis(design: LoopDesign, uncertainty: str) -> np.ndarray:
    B_r = np.asarray(design.reduced.B, float)
    if uncertainty == "complement":
        return orthonormal_complement(B_r)
    if uncertainty == "full":
        return np.eye(design.r)
    raise InputError(f"uncertainty must be 'complement' or 'full', got {uncertainty!r}")


def closed_loop_bounded(design: LoopDesign, uncertainty: str = "complement"
                         ) -> tuple[Bounded, Bounded, Bounded]:
    """``G, B̃, Ẽ`` of (22)–(24) computed from the stored matrices, with error radii."""
    X = Bounded.exact
    A_r, B_r = X(design.reduced.A), X(design.reduced.B)
    C_t = X(design.reduced.C_t)
    A_s, B_s, C_s = X(design.A_s), X(design.B_s), X(design.C_s)
    L, L_star, L_i = X(design.L), X(design.L_star), X(design.L_i)
    r, m, p_t = design.r, design.m, design.p_t
    n_o = design.n_observer
    N = n_o - r
    ms = design.B_s.shape[1]
    Bperp = X(_uncertainty_basis(design, uncertainty))
    ne = Bperp.shape[1]
    BL = B_r @ L
    Be_top = [BL, B_r, _zero((r, N - m))] if N > m else [BL, B_r]
    A_err = X(design.A_o) - X(design.K_o) @ X(design.C_o)
    if design.follows_model:
        # ξ = (e_t, x_i, e_o): the reference generator x_r* is outside the loop and s* does
        # not enter it (method.md §6b)
        nz = r + p_t
        G = bounded_blocks([[A_r - BL, -(B_r @ L_i)] + Be_top,
                     [C_t, X(np.eye(p_t)), _zero((p_t, n_o))],
                     [_zero((n_o, nz)), A_err]])
        Bt = _zero((nz + n_o, 0))
        Et = bounded_blocks([[Bperp], [_zero((p_t, ne))], [Bperp], [_zero((N, ne))]])
        return G, Bt, Et
    # A_c − B̄ K_c with K_c = [L, L + L*, L_i]
    row_e = [A_r - BL, (A_r - A_s) - B_r @ (L + L_star), -(B_r @ L_i)]
    row_s = [_zero((r, r)), A_s, _zero((r, p_t))]
    row_i = [C_t, C_t - C_s, X(np.eye(p_t))]
    # B_e = [[B_r L, B̃_r], 0, 0], B̃_r = [B_r, 0, …, 0]
    nz = 2 * r + p_t
    G = bounded_blocks([row_e + Be_top,
                 row_s + [_zero((r, n_o))],
                 row_i + [_zero((p_t, n_o))],
                 [_zero((n_o, nz)), A_err]])
    top = -B_s if design.feedforward is None else B_r @ X(design.feedforward) - B_s
    Bt = bounded_blocks([[top], [B_s], [_zero((p_t, ms))], [_zero((n_o, ms))]])
    Et = bounded_blocks([[Bperp], [_zero((r + p_t, ne))], [Bperp], [_zero((N, ne))]])
    return G, Bt, Et


def loop_state_count(design: LoopDesign) -> int:
    """States of ξ: ``2r + p_t + n_o`` (``r + p_t + n_o`` without the reference generator)."""
    return (1 if design.follows_model else 2) * design.r + design.p_t + design.n_observer


def transformation_T(design: LoopDesign) -> np.ndarray:
    """``T`` of (37): ``(x_r, x_r*, x_i, e_o) ↦ (e_t, x_r*, x_i, e_o)``, (n_ξ, n_ξ), exact.

    The identity for the model-following law: its ξ has no ``x_r*`` (method.md §6b).
    """
    r = design.r
    T = np.eye(loop_state_count(design))
    if not design.follows_model:
        T[:r, r:2 * r] = -np.eye(r)
    return T


def reduced_state_rows(design: LoopDesign) -> np.ndarray:
    """``C_x`` (r, n_ξ): ``x_r = e_t + x_r* = C_x ξ`` (the ``x_r`` rows of ``T⁻¹``).

    For the model-following law, the ``e_t`` rows: ``x_r = e_t + x_r*`` with ``x_r*`` the
    known reference state, bounded apart
    (:func:`~softtrack_cli.lmi.certificate.certify_iss`, ``reference_state_bound``).
    """
    r = design.r
    C = np.zeros((r, loop_state_count(design)))
    C[:, :r] = np.eye(r)
    if not design.follows_model:
        C[:, r:2 * r] = np.eye(r)
    return C


def build_closed_loop(design: LoopDesign, *, uncertainty: str = "complement") -> ClosedLoop:
    """The closed loop of controller and observer (22)–(24) and ``T`` of (37).

    Parameters
    ----------
    design : LoopDesign
    uncertainty : {"complement", "full"}
        ``ε`` enters through ``B_r⊥`` (the paper's (8)) or as the whole residual (identity).
        Must match the one used by stage ``bound`` for η.

    Returns
    -------
    ClosedLoop
        ``(G, B̃, Ẽ, T)``.
    """
    G, Bt, Et = closed_loop_bounded(design, uncertainty)
    return ClosedLoop(G.mid, Bt.mid, Et.mid, transformation_T(design))


def reference_state_gain(design: LoopDesign, *, rtol: float = 1e-12) -> float:
    """``Σ_j ‖A_r^j B_r‖₂``: ``‖x_r*,k‖ ≤ s̄`` times it for any reference with ``‖s*‖ ≤ s̄`` from
    rest (the model-following law's reference generator, method.md §6b).

    The sum is truncated when the terms fall below ``rtol`` of the first, and the rest bounded
    through a power ``q`` with ``θ = ‖A_r^q‖₂ < 1``: ``Σ_{j≥J} ≤ Σ_{i<q} ‖A_r^{J+i} B_r‖/(1 − θ)``.
    """
    A = np.asarray(design.reduced.A, float)
    X = np.asarray(design.reduced.B, float)
    total, first = 0.0, None
    for _ in range(1_000_000):
        t = float(np.linalg.norm(X, 2))
        first = t if first is None else first
        total += t
        X = A @ X
        if t <= rtol * first:
            break
    P, q, theta = A.copy(), 1, float(np.linalg.norm(A, 2))
    while theta >= 1.0 and q < 100_000:
        P, q = P @ A, q + 1
        theta = float(np.linalg.norm(P, 2))
    rest = 0.0
    for _ in range(q):
        rest += float(np.linalg.norm(X, 2))
        X = A @ X
    return total + rest / (1.0 - theta)


def spectral_radius(A: np.ndarray) -> float:
    """``max |λ(A)|`` of a small dense matrix."""
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0

