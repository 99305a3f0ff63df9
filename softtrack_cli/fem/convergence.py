"""Mesh convergence of a finite-element quantity: observed order and Richardson extrapolation
(method.md §2c).

A quantity computed on meshes of size ``h_1 > h_2 > … `` behaves, in the asymptotic range, as
``f(h) = f* + C h^p``. From three meshes the observed order ``p`` solves

    (f_1 − f_2) / (f_2 − f_3) = (h_1^p − h_2^p) / (h_2^p − h_3^p),

(for a constant ratio ``r = h_1/h_2 = h_2/h_3``: ``p = log((f_1 − f_2)/(f_2 − f_3)) / log r``),
and the Richardson estimate of the converged value from the two finest is

    f* ≈ f_3 + (f_3 − f_2) / ((h_2 / h_3)^p − 1).

With two meshes only, ``p`` is taken from the theory (:data:`THEORETICAL_ORDERS`: natural
frequencies and energies converge at twice the element's order, ``O(h²)`` for P1 and
``O(h⁴)`` for P2, when the modes are smooth). Mesh size: ``h = (V / E)^{1/3}``, the edge of
the mean element's cube, which compares meshes of one family whatever their generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from ..errors import NumericalError

#: Asymptotic order of the error of eigenvalues (natural frequencies) and of compliances
#: (static displacements under a load) for smooth solutions: ``2k`` for degree-``k`` elements.
THEORETICAL_ORDERS = {"P1": 2.0, "P2": 4.0}

#: Range searched for an observed order: below 0.1 the sequence is not converging, above 12
#: it has converged to rounding.
ORDER_RANGE = (0.1, 12.0)


@dataclass(frozen=True)
class ConvergenceEstimate:
    """Observed order and extrapolated value of one quantity over a mesh sequence.

    Attributes
    ----------
    h : (k,) float, m
        Mesh sizes, decreasing.
    values : (k,) float
        The quantity on each mesh.
    order : float
        Observed order (three or more meshes, from the three finest) or the assumed one.
    order_observed : bool
        False when ``order`` is the theoretical one (two meshes, or a non-monotone sequence).
    estimate : float
        Richardson estimate of the converged value from the two finest meshes.
    """

    h: np.ndarray
    values: np.ndarray
    order: float
    order_observed: bool
    estimate: float

    def relative_error(self, value: float | np.ndarray) -> np.ndarray:
        """``value / estimate − 1``."""
        return np.asarray(value, dtype=float) / self.estimate - 1.0


def mesh_size(volume: float, n_elements: int) -> float:
    """``h = (V / E)^{1/3}``, m."""
    if not (volume > 0 and n_elements > 0):
        raise ValueError(f"need a positive volume and element count, got {volume}, {n_elements}")
    return float((volume / n_elements) ** (1.0 / 3.0))


def observed_order(h: np.ndarray, values: np.ndarray) -> float | None:
    """Observed convergence order from three meshes (module docstring).

    Parameters
    ----------
    h : (3,) float
        Decreasing mesh sizes.
    values : (3,) float

    Returns
    -------
    float or None
        None when the differences change sign or vanish (no asymptotic behaviour to see).
    """
    h = np.asarray(h, dtype=float)
    f = np.asarray(values, dtype=float)
    if h.shape != (3,) or f.shape != (3,) or not (h[0] > h[1] > h[2] > 0):
        raise ValueError(f"need three decreasing mesh sizes and three values, got {h}, {f}")
    d1, d2 = f[0] - f[1], f[1] - f[2]
    if d1 == 0 or d2 == 0 or np.sign(d1) != np.sign(d2):
        return None
    ratio = d1 / d2

    def gap(p: float) -> float:
        return (h[0] ** p - h[1] ** p) / (h[1] ** p - h[2] ** p) - ratio

    lo, hi = ORDER_RANGE
    if gap(lo) * gap(hi) > 0:
        return None
    return float(brentq(gap, lo, hi, xtol=1e-12))


def richardson(h: np.ndarray, values: np.ndarray, order: float) -> float:
    """Richardson estimate from the two finest meshes at a given order, ``f_k + (f_k − f_{k−1}) /
    ((h_{k−1}/h_k)^p − 1)``."""
    h = np.asarray(h, dtype=float)
    f = np.asarray(values, dtype=float)
    if h.size < 2 or not np.all(np.diff(h) < 0):
        raise ValueError(f"need at least two decreasing mesh sizes, got {h}")
    return float(f[-1] + (f[-1] - f[-2]) / ((h[-2] / h[-1]) ** order - 1.0))


def convergence_estimate(h: np.ndarray, values: np.ndarray, element: str) -> ConvergenceEstimate:
    """Observed order (three finest meshes, else the theory's) and Richardson estimate.

    Parameters
    ----------
    h : (k,) float, m
        Mesh sizes, decreasing, k >= 2.
    values : (k,) float
    element : {"P1", "P2"}
        Which theoretical order to fall back on.

    Raises
    ------
    NumericalError
        Fewer than two meshes, or non-finite values.
    """
    h = np.asarray(h, dtype=float)
    f = np.asarray(values, dtype=float)
    if h.size < 2 or h.size != f.size or not np.all(np.isfinite(f)):
        raise NumericalError(f"convergence: need two or more finite values, got {f.tolist()}")
    order = observed_order(h[-3:], f[-3:]) if h.size >= 3 else None
    observed = order is not None
    if order is None:
        order = THEORETICAL_ORDERS[element]
    return ConvergenceEstimate(h, f, float(order), observed, richardson(h, f, order))


@dataclass(frozen=True)
class ModelFigures:
    """What the convergence study measures on one model.

    Attributes
    ----------
    frequencies_hz : (k,) float, Hz
        The lowest natural frequencies.
    tip_displacement : (m, 3) float, m
        Static displacement of the marker under tensions ``λ0 + step e_i`` (cable ``i``
        pulled by ``step`` on top of the pretension of every cable), one row per cable.
    """

    frequencies_hz: np.ndarray
    tip_displacement: np.ndarray


def model_figures(
    K, M, H, C_marker, pretension: np.ndarray, step: float, n_modes: int
) -> ModelFigures:
    """Natural frequencies (shift-invert Lanczos) and static marker displacements of a model.

    Parameters
    ----------
    K, M : (n, n) sparse, N/m and kg
        On the free DOFs.
    H : (m, n) sparse
        Cable matrix.
    C_marker : (3, n) sparse
        The marker's displacement rows.
    pretension : (m,) float, N
        ``λ0``.
    step : float, N
        Tension step on each cable in turn.
    n_modes : int

    Returns
    -------
    ModelFigures
        ``tip_displacement[i] = C K⁻¹ Hᵀ (λ0 + step e_i)``, one sparse factorisation of K.
    """
    from ..linsolve import factorize
    from .modal import natural_frequencies

    freqs = natural_frequencies(K, M, n_modes).frequencies_hz
    m = H.shape[0]
    tensions = np.asarray(pretension, dtype=float)[:, None] + step * np.eye(m)  # (m, m): column i
    forces = np.asarray(H.T @ tensions)
    q = factorize(K, spd=True).solve(forces)
    return ModelFigures(np.asarray(freqs, dtype=float), np.asarray(C_marker @ q).T)
