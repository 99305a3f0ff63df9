"""Two-step reduction: a structure-preserving pre-reduction from the impulse response (method.md §3).

The H2 norm (56) is computed from the impulse response ``x_k = A^k B`` (``norms.py``, one
solve with ``S`` per step, all m inputs at once). Its displacement blocks ``q_k`` (n × m each,
k = 0 … T−1) span the same space as the velocity blocks (``q_0 = h v_0``,
``q_k = q_{k−1} + h v_k``), so with an n × k basis ``Φ`` of ``span{q_k}`` the block basis ::

    V_0 = blockdiag(Φ, Φ),     W_0 = blockdiag(Φ, MΦ),     ΦᵀMΦ = I,

contains every state ``x_k`` of the impulse response. Its Petrov–Galerkin projection of the
descriptor model ``E x⁺ = F x + G u`` (method.md §2) is again a backward-Euler model of a
second-order system, the Galerkin projection of ``M q̈ + D q̇ + K q = Hᵀ u`` ::

    M_0 = ΦᵀMΦ = I,  D_0 = ΦᵀDΦ,  K_0 = ΦᵀKΦ,  H_0 = HΦ,  C_0 = CΦ,

(``W_0ᵀEV_0 = E_0``, ``W_0ᵀFV_0 = F_0``, ``W_0ᵀG = G_0`` exactly, for either scheme, and
``W_0ᵀF_eV_0`` is the exact-scheme ``F`` of the small model, so the reduce-then-discretise
design (method.md §8) carries over). It is stable (``M_0, K_0`` SPD, ``D_0`` PSD) and, as
``range V_0`` holds ``A^k B`` for k < T, it reproduces the Markov parameters ``Y_0 … Y_{T−1}``
exactly when ``Φ`` is not truncated. Any reducer run on it with bases ``V_1, W_1``
(2k × r) gives the full-model bases ::

    V = V_0 V_1,    W = W_0 W_1,

whose projection of the full model equals the reduced model of the small one, so the design
model, its balanced coordinates and its outputs are computed on the full model unchanged
(``projection.make_reduced_model``).

The basis ``Φ`` is the POD of the snapshots in the mass inner product ``⟨a, b⟩ = aᵀMb``
(mass-weighted displacement energy of the impulse response, the quantity the outputs
``y = C q`` see): with the Householder QR ``X = QR`` of the snapshot matrix, the Cholesky
factor ``QᵀMQ = LLᵀ`` and the SVD ``LᵀR = UΣZᵀ``, ``Φ = QL⁻ᵀU_k`` (only k × k and s × s
dense work besides the n × s blocks). Directions with ``σ_i < rtol σ_1`` are dropped.

Errors reported (relative H2, (56)): that of the pre-reduced model itself against the full
model, and (by the caller, ``norms.h2_errors``) that of the final model against the full
model, both from the stored full Markov parameters: the error system's impulse response
``Y_k − C_r A_r^k B_r`` needs no further sparse solve.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import PREREDUCE_SV_RTOL, PREREDUCE_MAX_BASIS
from ..errors import InputError, NumericalError
from ..model.descriptor import DescriptorModel, DiscreteSystem
from .norms import H2Error, ImpulseResponse, h2_errors

#: ``prereduce: auto`` turns the pre-reduction on from this many states 2n: the full-size
#: complex shifted factorisations of IRKA/BT cost 0.1 s each at 9k states but exceed 14 GB at
#: 590k states (bench/bench_reduce_large.py); at 100k states (n = 50k) one is ~10 s and 1-2 GB.
PREREDUCE_AUTO_MIN_STATES: int = 100_000

#: ``prereduce: auto`` also uses it below that size when its own relative H2 error is at most
#: this: an H2 error above 1e-7 then changes by under 1 % of itself (triangle inequality);
#: entries below that are near the ~1e-11 resolution of the impulse-response H2 error anyway.
PREREDUCE_NEGLIGIBLE_ERROR: float = 1e-9

#: ``ΦᵀMΦ`` may deviate from I by at most this (rounding of the Cholesky/SVD steps); beyond it
#: the basis is re-orthonormalised once more (Cholesky QR).
ORTHONORMALITY_TOL: float = 1e-12

PREREDUCE_MODES = ("auto", "on", "off")


@dataclass(frozen=True)
class PreReduction:
    """The pre-reduced second-order model and its basis (module docstring).

    Attributes
    ----------
    basis : (n, k) float
        ``Φ`` with ``ΦᵀMΦ = I`` (columns in metres per unit of reduced coordinate ×
        kg^{-1/2}: the mass-normalised displacement directions).
    model : DescriptorModel
        ``(ΦᵀMΦ, ΦᵀDΦ, ΦᵀKΦ, HΦ, C_mΦ, C_tΦ)`` at the same ``h`` and scheme (dense blocks
        stored sparse; k DOFs, 2k states).
    system : DiscreteSystem
        Its factorised form: every reducer runs on it unchanged.
    singular_values : (s,) float
        POD singular values of all s snapshot columns (mass inner product), decreasing.
    n_snapshots : int
        ``s = m T`` columns (T impulse steps).
    dropped_energy : float
        ``Σ_{i>k} σ_i² / Σ σ_i²``, the relative snapshot energy not in ``span Φ``.
    h2_error : H2Error
        The pre-reduced model's own H2 error (56) against the full model.
    orthonormality_error : float
        ``‖ΦᵀMΦ − I‖_max``.
    rtol : float
        The singular-value cut used.
    """

    basis: np.ndarray
    model: DescriptorModel
    system: DiscreteSystem
    singular_values: np.ndarray
    n_snapshots: int
    dropped_energy: float
    h2_error: H2Error
    orthonormality_error: float
    rtol: float = PREREDUCE_SV_RTOL
    _mass_basis: np.ndarray | None = None

    @property
    def k(self) -> int:
        """Size of the basis (the pre-reduced model has 2k states)."""
        return self.basis.shape[1]

    def lift(self, V1: np.ndarray, W1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Full-model bases ``V = V_0 V_1``, ``W = W_0 W_1`` from bases of the small model.

        Parameters
        ----------
        V1, W1 : (2k, r) float
            Right and (descriptor) left bases of the pre-reduced model.

        Returns
        -------
        V, W : (2n, r) float
            ``V_0 = blockdiag(Φ, Φ)``, ``W_0 = blockdiag(Φ, MΦ)``; the projection of the full
            model with ``(V, W)`` equals that of the small model with ``(V_1, W_1)``.
        """
        k = self.k
        V1, W1 = np.asarray(V1, dtype=float), np.asarray(W1, dtype=float)
        if V1.shape[0] != 2 * k or W1.shape[0] != 2 * k:
            raise InputError(f"prereduce: bases to lift must have {2 * k} rows, got {V1.shape} and {W1.shape}")
        Phi, MPhi = self.basis, self._mass_basis
        V = np.vstack([Phi @ V1[:k], Phi @ V1[k:]])
        W = np.vstack([Phi @ W1[:k], MPhi @ W1[k:]])
        return V, W

    def info(self) -> dict:
        """Plain-data summary (recorded in the reduced model's ``info``)."""
        return {
            "basis_size": int(self.k),
            "states": int(2 * self.k),
            "snapshots": int(self.n_snapshots),
            "inner_product": "mass",
            "sv_rtol": float(self.rtol),
            "dropped_energy": float(self.dropped_energy),
            "h2_error_relative": float(self.h2_error.relative),
            "orthonormality_error": float(self.orthonormality_error),
        }


def mass_pod_basis(
    snapshots: np.ndarray | list,
    M: sp.spmatrix,
    rtol: float = PREREDUCE_SV_RTOL,
    max_rank: int = PREREDUCE_MAX_BASIS,
) -> tuple[np.ndarray, np.ndarray, int]:
    """POD basis of snapshots in the mass inner product, ``ΦᵀMΦ = I``.

    Parameters
    ----------
    snapshots : (n, s) float array, or list of (n, m_j) blocks (consumed: emptied as copied)
        Displacement snapshots (m per N for an impulse response).
    M : (n, n) sparse SPD, kg
    rtol : float
        Keep singular values ``σ_i ≥ rtol σ_1``.
    max_rank : int
        At most this many columns.

    Returns
    -------
    Phi : (n, k) float
        ``X = QR`` (Householder), ``QᵀMQ = LLᵀ``, ``LᵀR = UΣZᵀ``, ``Φ = QL⁻ᵀU_k``.
    singular_values : (s,) float
        ``Σ``: ``Σ σ_i² = trace(XᵀMX)``.
    k : int
    """
    if not (0.0 < rtol < 1.0):
        raise InputError(f"prereduce: rtol must be in (0, 1), got {rtol}")
    if isinstance(snapshots, list):
        if not snapshots:
            raise InputError("prereduce: no snapshots")
        n = snapshots[0].shape[0]
        s = sum(b.shape[1] for b in snapshots)
        X = np.empty((n, s), order="F")
        col = 0
        while snapshots:  # copy and release block by block (one n × s copy at a time)
            b = snapshots.pop(0)
            X[:, col : col + b.shape[1]] = b
            col += b.shape[1]
            del b
    else:
        X = np.asfortranarray(snapshots, dtype=float)
    n, s = X.shape
    if s == 0 or not np.all(np.isfinite(X)):
        raise NumericalError("prereduce: the snapshots are empty or not finite")
    Q, R = sla.qr(X, mode="economic", overwrite_a=True, check_finite=False)
    del X
    G = Q.T @ (M @ Q)
    L = np.linalg.cholesky(0.5 * (G + G.T))
    U, sv, _ = np.linalg.svd(L.T @ R)
    if not sv[0] > 0:
        raise NumericalError("prereduce: the snapshots are all zero (no input reaches the outputs?)")
    k = int(min(max_rank, np.sum(sv >= rtol * sv[0])))
    T = sla.solve_triangular(L.T, U[:, :k], lower=False)
    Phi = Q @ T
    del Q
    # one Cholesky-QR pass in the mass inner product removes the rounding of the steps above
    G = Phi.T @ (M @ Phi)
    Lc = np.linalg.cholesky(0.5 * (G + G.T))
    Phi = sla.solve_triangular(Lc, Phi.T, lower=True).T
    return Phi, sv, k


def project_second_order(model: DescriptorModel, Phi: np.ndarray, MPhi: np.ndarray | None = None) -> DescriptorModel:
    """Galerkin projection ``(ΦᵀMΦ, ΦᵀDΦ, ΦᵀKΦ, HΦ, C_mΦ, C_tΦ)`` as a descriptor model.

    Parameters
    ----------
    model : DescriptorModel
        Full model (n DOFs).
    Phi : (n, k) float
    MPhi : (n, k) float or None
        ``MΦ`` if already computed.

    Returns
    -------
    DescriptorModel
        k DOFs, same ``h`` and scheme; symmetric blocks symmetrised.
    """
    MPhi = model.M @ Phi if MPhi is None else MPhi

    def sym(X: np.ndarray) -> np.ndarray:
        return 0.5 * (X + X.T)

    return DescriptorModel(
        M=sym(Phi.T @ MPhi),
        K=sym(Phi.T @ (model.K @ Phi)),
        D=sym(Phi.T @ (model.D @ Phi)),
        H=np.asarray(model.H @ Phi),
        C_m=np.asarray(model.C_m @ Phi),
        C_t=np.asarray(model.C_t @ Phi),
        h=model.h,
        scheme=model.scheme,
    )


def prereduce(
    system: DiscreteSystem,
    full: ImpulseResponse,
    snapshots: np.ndarray | list,
    *,
    rtol: float = PREREDUCE_SV_RTOL,
    max_basis: int = PREREDUCE_MAX_BASIS,
    progress: Callable[[str, float], None] | None = None,
) -> PreReduction:
    """Pre-reduce the full model onto the mass-POD basis of its impulse response.

    Parameters
    ----------
    system : DiscreteSystem
        Full-order backward-Euler model (n DOFs).
    full : ImpulseResponse
        Its impulse response (for the pre-reduction's own H2 error; no sparse solve here).
    snapshots : list of (n, m) blocks or (n, s) array
        The ``q_k`` blocks collected by ``norms.impulse_response(..., snapshots=[])``
        (a list is emptied as it is copied, to free memory).
    rtol, max_basis : float, int
        See :func:`mass_pod_basis`.
    progress : callable(str, float) or None

    Returns
    -------
    PreReduction
    """
    model = system.model
    if progress is not None:
        progress("pre-reduction: POD of the impulse response", 0.0)
    n_snap = sum(b.shape[1] for b in snapshots) if isinstance(snapshots, list) else np.shape(snapshots)[1]
    first = snapshots[0].shape[0] if isinstance(snapshots, list) and snapshots else np.shape(snapshots)[0]
    if first != model.n:
        raise InputError(f"prereduce: snapshots have {first} rows, the model has n = {model.n} DOFs")
    Phi, sv, k = mass_pod_basis(snapshots, model.M, rtol, max_basis)
    MPhi = np.asarray(model.M @ Phi)
    small = project_second_order(model, Phi, MPhi)
    ortho = float(np.max(np.abs(small.M.toarray() - np.eye(k))))
    if small.output_rows(full.which).shape[0] != model.output_rows(full.which).shape[0]:
        raise NumericalError(
            "prereduce: projected output rows merged (two outputs became equal on the basis); "
            "use prereduce: off"
        )
    if progress is not None:
        progress("pre-reduction: factorising the small model", 0.6)
    small_system = DiscreteSystem(small, backend="splu")
    A0, B0 = small.dense_state_space()
    C0 = small.output_matrix(full.which).toarray()
    err = h2_errors(system, [(A0, B0, C0)], full=full, which=full.which)[0]
    energy = float(np.sum(sv**2))
    dropped = float(np.sum(sv[k:] ** 2) / energy) if energy > 0 else 0.0
    if progress is not None:
        progress("pre-reduction: done", 1.0)
    return PreReduction(
        basis=Phi, model=small, system=small_system, singular_values=sv, n_snapshots=int(n_snap),
        dropped_energy=dropped, h2_error=err, orthonormality_error=ortho, rtol=float(rtol), _mass_basis=MPhi,
    )


def lift_irka(pre: PreReduction, result):
    """An ``IrkaResult`` of the pre-reduced model with its bases lifted to the full model.

    The reduced matrices, shifts, directions and H2 errors (computed against the full
    impulse response when IRKA was given it) are unchanged: the projection of the full model
    with the lifted bases is the same reduced model.
    """
    V, W = pre.lift(result.V, result.W)
    return replace(result, V=V, W=W)


def use_prereduction(mode: str, n_states: int) -> bool | None:
    """Whether to pre-reduce: True, False, or None for "decide from its own error".

    ``"on"``/``"off"`` are final; ``"auto"`` is True from ``PREREDUCE_AUTO_MIN_STATES``
    states and None below (use it when its error is ≤ ``PREREDUCE_NEGLIGIBLE_ERROR``).
    """
    if mode not in PREREDUCE_MODES:
        raise InputError(f"prereduce must be one of {PREREDUCE_MODES}, got {mode!r}")
    if mode == "on":
        return True
    if mode == "off":
        return False
    return True if n_states >= PREREDUCE_AUTO_MIN_STATES else None
