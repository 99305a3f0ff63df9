"""The modelling error against the reach: ‖ε_k‖ binned by the tip's distance from rest (method.md §4).

η is one number, the largest ``‖ε_k‖`` anywhere in the sampled workspace. Where it is reached
says how the model fails: on the linear plant ε is linear in the trajectory, so its largest
values grow about in proportion to how far the tip goes; on the nonlinear robot the
corotational terms add an error that grows faster. Each step ``k → k+1`` (the residual (7)
links ``x_k`` and ``x_{k+1}``) is placed at the larger of the tip's two distances from rest,
``d_k = max(‖p_k‖, ‖p_{k+1}‖)`` (``p`` the marker's displacement from the equilibrium), the
ball the step stayed in, and the steps are binned by ``d_k`` in ``n_bins`` equal bins of
``[0, max d_k]`` (the largest distance in the last bin). Per bin: the number of steps, the
largest ``‖ε_k‖`` and its 95th percentile (linear interpolation between order statistics,
``numpy.percentile``'s default); an empty bin has NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..reduction.types import ReducedModel
from .residual import ProjectedTrajectories, complement_basis, residual_sequence, split_residual
from .workspace import marker_rows

#: Distance bins of the ε-against-reach table: fine enough to show the growth, coarse enough
#: that each bin of the default sweep (64 × 250 steps) holds hundreds of steps.
REACH_BINS: int = 12

#: The percentile reported per bin beside the maximum.
REACH_PERCENTILE: float = 95.0

__all__ = ["EpsilonReach", "eps_against_reach", "eps_norms", "tip_distance", "REACH_BINS"]


@dataclass(frozen=True, eq=False)
class EpsilonReach:
    """``‖ε_k‖`` binned by the tip's distance from rest (module notes).

    Attributes
    ----------
    edges : (n_bins + 1,) float, m
        Bin edges, ``0 … max d_k``.
    count : (n_bins,) int
        Steps per bin.
    eps_max : (n_bins,) float
        Largest ``‖ε_k‖`` in the bin (NaN when empty).
    eps_p95 : (n_bins,) float
        Its 95th percentile (NaN when empty).
    distance_max : float, m
        ``max d_k``.
    """

    edges: np.ndarray
    count: np.ndarray
    eps_max: np.ndarray
    eps_p95: np.ndarray
    distance_max: float

    @property
    def centres(self) -> np.ndarray:
        """Bin centres, m."""
        return 0.5 * (self.edges[:-1] + self.edges[1:])

    def as_dict(self) -> dict:
        """Plain arrays (artifact and YAML entries)."""
        return {"edges_m": np.asarray(self.edges, float), "count": np.asarray(self.count, np.int64),
                "eps_max": np.asarray(self.eps_max, float), "eps_p95": np.asarray(self.eps_p95, float),
                "distance_max_m": float(self.distance_max)}


def eps_against_reach(eps_norm: np.ndarray, distance: np.ndarray, n_bins: int = REACH_BINS) -> EpsilonReach:
    """Bin ``‖ε_k‖`` by the tip's distance from rest (module notes).

    Parameters
    ----------
    eps_norm : (T, k) float
        ``‖ε_k‖`` of step ``k → k+1`` of each trajectory.
    distance : (T+1, k) float, m
        The tip's distance from rest at every sample.
    n_bins : int ≥ 1

    Returns
    -------
    EpsilonReach

    Raises
    ------
    InputError
        Shapes that do not match, a negative or non-finite distance, ``n_bins < 1``.
    """
    E = np.asarray(eps_norm, dtype=float)
    D = np.asarray(distance, dtype=float)
    if E.ndim == 1:
        E = E[:, None]
    if D.ndim == 1:
        D = D[:, None]
    if isinstance(n_bins, bool) or int(n_bins) != n_bins or n_bins < 1:
        raise InputError(f"bound: the reach table needs n_bins ≥ 1, got {n_bins!r}")
    if D.shape != (E.shape[0] + 1, E.shape[1]) or E.shape[0] < 1:
        raise InputError(f"bound: distances must have shape (T+1, k) = ({E.shape[0] + 1}, {E.shape[1]}) for "
                         f"‖ε‖ of shape {E.shape}, got {D.shape}")
    if not (np.all(np.isfinite(D)) and np.all(D >= 0) and np.all(np.isfinite(E))):
        raise InputError("bound: the tip distances and ‖ε‖ must be finite and the distances ≥ 0")
    step = np.maximum(D[:-1], D[1:]).ravel()
    eps = E.ravel()
    top = float(step.max())
    nb = int(n_bins)
    edges = np.linspace(0.0, top, nb + 1)
    if top > 0:
        idx = np.minimum((step / top * nb).astype(int), nb - 1)
    else:  # the tip never moved: every step in the first bin
        idx = np.zeros(step.size, dtype=int)
    count = np.bincount(idx, minlength=nb)
    eps_max = np.full(nb, np.nan)
    eps_p95 = np.full(nb, np.nan)
    for b in np.flatnonzero(count):
        values = eps[idx == b]
        eps_max[b] = values.max()
        eps_p95[b] = np.percentile(values, REACH_PERCENTILE)
    return EpsilonReach(edges=edges, count=count, eps_max=eps_max, eps_p95=eps_p95, distance_max=top)


def eps_norms(projected: ProjectedTrajectories, reduced: ReducedModel) -> np.ndarray:
    """``‖ε_k‖`` (T, k) of projected trajectories, as :func:`~softtrack_cli.bound.residual.
    modelling_error_bound` computes it ((4), (6), (7))."""
    B_perp, _ = complement_basis(reduced.B)
    rho = residual_sequence(projected.reduced_states, projected.inputs, reduced.A, reduced.B)
    _, eps = split_residual(rho, reduced.B, B_perp)
    return np.linalg.norm(eps, axis=1)


def tip_distance(measured: np.ndarray, names, marker: str) -> np.ndarray:
    """The marker's distance from rest, (T+1, k), m, from its ``.x/.y/.z`` measured rows.

    Parameters
    ----------
    measured : (T+1, p_m, k) float
    names : sequence of str
        The measured rows' names.
    marker : str

    Raises
    ------
    ParameterError
        ``marker`` has no x, y, z rows (:func:`~softtrack_cli.bound.workspace.marker_rows`).
    """
    rows = marker_rows(list(names), marker)
    return np.linalg.norm(np.asarray(measured, float)[:, rows, :], axis=1)
