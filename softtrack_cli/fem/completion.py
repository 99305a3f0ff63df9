"""Square tracking for over-actuated robots: internal cable combinations tracked at 0.

With ``m`` cables and ``p_t < m`` tracked outputs the integral action of (20) cannot hold
``m`` inputs with ``p_t`` integrators: a direction of the tensions is left that the tracked
outputs do not see (method.md §6). This module adds ``k = m − p_t`` tracked rows, each a
combination ``c_jᵀ δ`` of the cable displacements ``δ = H q``, tracked at reference 0, so the
design is square. The derivation is in method.md §6 ("Completing the tracking"); in short:

- static gains, through one sparse factorisation of ``K``: the tracked outputs'
  ``G_t = C_t K⁻¹ Hᵀ`` (p_t × m) and the cables' ``G_H = H K⁻¹ Hᵀ`` (m × m, SPD);
- ``Z`` (m × k), an orthonormal basis of the null space of ``G_t``: the tension patterns
  that hold the tracked outputs still;
- ``c_j = G_H⁻¹ z_j``: then the combination's DC gain is ``c_jᵀ G_H = z_jᵀ``, so the added
  rows of the square DC gain are orthonormal and orthogonal to the rows of ``G_t``. After
  the designs' row normalisation (lmi/scaling.py) the square DC gain has the condition
  number of the tracked rows alone, which no completion can beat (interlacing), and the
  combinations at 0 leave at rest the least-norm tensions that hold the tracked outputs;
- the basis of the null space is made canonical by the eigenvectors of ``Zᵀ G_H Z``
  (the internal patterns ordered from the most to the least compliant), and each ``c_j``
  is scaled to a largest coefficient of +1 (the trunk's saddle: ``1, −1, 1, −1``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
import scipy.sparse as sp

from ..errors import DesignImpossibleError
from .types import MechanicalModel

#: The tracked outputs' DC gain (rows normalised) must have its smallest singular value
#: above this fraction of its largest: below it the tracked outputs are not independent at
#: DC, and neither integral action nor its completion exists. The same order as the
#: observer's ``dc_gain_rcond_tol`` default (1e-4) would refuse usable designs of stiff
#: bodies; 1e-8 only refuses rows that are linear combinations of each other.
TRACKED_RANK_RTOL: float = 1e-8
#: Name stem of the added rows: ``internal1``, ``internal2``, ...
NAME_STEM: str = "internal"


@dataclass(frozen=True)
class TrackingCompletion:
    """The internal combinations added to the tracked outputs.

    Attributes
    ----------
    names : tuple of str
        One per added row.
    coefficients : (k, m) float, dimensionless
        Row ``j`` is ``c_jᵀ``: the added output is ``Σ_i c_ji δ_i`` (cable displacements, m),
        scaled to a largest coefficient of +1.
    cable_names : tuple of str
        Column order of ``coefficients``.
    internal_patterns : (k, m) float
        Unit tension patterns ``z_j`` that the tracked outputs do not see at DC; the added
        row ``j`` sees exactly ``z_jᵀ u`` at DC (up to its scale ``dc_scale[j]``).
    compliance : (k,) float, m/N
        ``z_jᵀ G_H z_j``: cable travel per newton of pattern ``j``.
    dc_scale : (k,) float, m/N
        ``c_jᵀ G_H = dc_scale_j z_jᵀ``.
    tracked_singular_values : (p_t,) float
        Singular values of the row-normalised ``G_t``.
    condition_tracked : float
        Condition number of the row-normalised ``G_t`` (the lower bound).
    condition_square : float
        Condition number of the row-normalised square DC gain ``[G_t; C G_H]``.
    orthogonality : float
        ``max_j ‖G_t G_Hᵀ c_j‖ / (‖G_t‖₂ ‖G_H c_j‖)``: 0 up to rounding.
    """

    names: tuple[str, ...]
    coefficients: np.ndarray
    cable_names: tuple[str, ...]
    internal_patterns: np.ndarray
    compliance: np.ndarray
    dc_scale: np.ndarray
    tracked_singular_values: np.ndarray
    condition_tracked: float
    condition_square: float
    orthogonality: float

    def describe(self) -> list[str]:
        """One line per added row: its formula in the cables."""
        lines = []
        for name, row in zip(self.names, self.coefficients):
            terms = []
            for cable, c in zip(self.cable_names, row):
                if abs(c) < 5e-4:
                    continue
                sign = "−" if c < 0 else "+"
                mag = "" if abs(abs(c) - 1) < 5e-4 else f"{abs(c):.3f} "
                terms.append(f"{sign} {mag}{cable}")
            text = " ".join(terms)
            lines.append(f"{name} = {text[2:] if text.startswith('+ ') else text}")
        return lines


def static_gains(
    K: sp.spmatrix, H: sp.spmatrix, C_t: sp.spmatrix
) -> tuple[np.ndarray, np.ndarray]:
    """DC gains from the tensions: ``G_t = C_t K⁻¹ Hᵀ`` and ``G_H = H K⁻¹ Hᵀ``.

    Parameters
    ----------
    K : (n, n) sparse, N/m
        SPD stiffness on the free DOFs (factorised once).
    H : (m, n) sparse
    C_t : (p_t, n) sparse

    Returns
    -------
    G_t : (p_t, m) float, m/N
    G_H : (m, m) float, m/N
        Symmetric positive definite.
    """
    from ..linsolve import factorize

    X = factorize(sp.csc_matrix(K), spd=True).solve(np.asarray(sp.csr_matrix(H).T.toarray()))
    G_t = np.asarray(sp.csr_matrix(C_t) @ X)
    G_H = np.asarray(sp.csr_matrix(H) @ X)
    return G_t, 0.5 * (G_H + G_H.T)


def _fresh_names(k: int, taken: set[str]) -> tuple[str, ...]:
    names, i = [], 1
    while len(names) < k:
        name = f"{NAME_STEM}{i}"
        if name not in taken:
            names.append(name)
        i += 1
    return tuple(names)


def complete_tracking(
    G_t: np.ndarray,
    G_H: np.ndarray,
    cable_names: Sequence[str],
    tracked_names: Sequence[str],
    taken_names: Sequence[str] = (),
) -> TrackingCompletion:
    """Internal combinations that make the tracking square (module docstring).

    Parameters
    ----------
    G_t : (p_t, m) float, m/N
        DC gain of the tracked outputs, ``p_t < m``.
    G_H : (m, m) float, m/N
        DC gain of the cable displacements, SPD.
    cable_names : sequence of str
    tracked_names : sequence of str
        Named in the error when ``G_t`` is rank deficient.
    taken_names : sequence of str
        Names the added rows must not take.

    Returns
    -------
    TrackingCompletion

    Raises
    ------
    DesignImpossibleError
        ``G_t`` (rows normalised) is rank deficient: the tracked outputs are not
        independent at DC.
    ValueError
        ``p_t >= m`` (nothing to complete) or inconsistent shapes.
    """
    G_t = np.asarray(G_t, dtype=float)
    G_H = np.asarray(G_H, dtype=float)
    p_t, m = G_t.shape
    if G_H.shape != (m, m) or len(cable_names) != m:
        raise ValueError(f"G_H must be {m} × {m} with {m} cable names, got {G_H.shape} and {len(cable_names)}")
    if p_t >= m:
        raise ValueError(f"nothing to complete: {p_t} tracked outputs for {m} cables")
    row_norms = np.linalg.norm(G_t, axis=1)
    if np.any(row_norms == 0):
        dead = [tracked_names[i] for i in np.flatnonzero(row_norms == 0)]
        raise DesignImpossibleError(f"tracked outputs {dead} do not respond to the cables at all (zero DC gain)")
    G_n = G_t / row_norms[:, None]
    _, s, Vt = np.linalg.svd(G_n)
    if s[-1] <= TRACKED_RANK_RTOL * s[0]:
        raise DesignImpossibleError(
            f"the tracked outputs {list(tracked_names)} are not independent at DC (singular values of their "
            f"normalised DC gain {s[0]:.3g} … {s[-1]:.3g}): no square tracking exists; track fewer or other outputs"
        )
    Z = Vt[p_t:].T  # (m, k), orthonormal basis of null(G_t)
    # Canonical basis: internal patterns from the most to the least compliant.
    w, Q = np.linalg.eigh(Z.T @ G_H @ Z)
    order = np.argsort(-w, kind="stable")
    Z = Z @ Q[:, order]
    compliance = w[order]
    N = np.linalg.solve(G_H, Z)  # (m, k): c_j = G_H⁻¹ z_j
    coefficients = N.T.copy()
    for j in range(coefficients.shape[0]):
        row = coefficients[j]
        big = int(np.argmax(np.abs(row)))
        scale = row[big]
        coefficients[j] = row / scale
        Z[:, j] = Z[:, j] * np.sign(scale)
    dc_rows = coefficients @ G_H  # (k, m) = dc_scale_j z_jᵀ
    dc_scale = np.linalg.norm(dc_rows, axis=1)
    square = np.vstack([G_n, dc_rows / dc_scale[:, None]])
    s_sq = np.linalg.svd(square, compute_uv=False)
    leak = np.linalg.norm(G_t @ dc_rows.T, axis=0) / (np.linalg.norm(G_t, 2) * dc_scale)
    names = _fresh_names(m - p_t, set(taken_names) | set(tracked_names) | set(cable_names))
    return TrackingCompletion(
        names=names,
        coefficients=coefficients,
        cable_names=tuple(cable_names),
        internal_patterns=Z.T.copy(),
        compliance=compliance,
        dc_scale=dc_scale,
        tracked_singular_values=s,
        condition_tracked=float(s[0] / s[-1]),
        condition_square=float(s_sq[0] / s_sq[-1]),
        orthogonality=float(leak.max()),
    )


def complete_model(mech: MechanicalModel) -> tuple[MechanicalModel, TrackingCompletion | None]:
    """The model with its tracking completed when it has fewer tracked outputs than cables.

    Parameters
    ----------
    mech : MechanicalModel

    Returns
    -------
    MechanicalModel
        ``C_t`` with the rows ``coefficients @ H`` appended and their names in
        ``tracked_names``; the model itself when ``p_t >= m``.
    TrackingCompletion or None
    """
    p_t, m = mech.C_t.shape[0], mech.H.shape[0]
    if p_t >= m:
        return mech, None
    G_t, G_H = static_gains(mech.K, mech.H, mech.C_t)
    completion = complete_tracking(
        G_t, G_H, mech.cable_names, mech.tracked_names, taken_names=tuple(mech.measured_names)
    )
    rows = sp.csr_matrix(completion.coefficients) @ sp.csr_matrix(mech.H)
    C_t = sp.vstack([sp.csr_matrix(mech.C_t), rows]).tocsr()
    C_t.sort_indices()
    return replace(mech, C_t=C_t, tracked_names=tuple(mech.tracked_names) + completion.names), completion
