"""The reachable tip workspace of the linear model (method.md §4, §8, the paper's Fig. 10–11).

Two point clouds of a marker's displacement from its rest position (the equilibrium at
pretension), in the marker rows ``<marker>.x``, ``<marker>.y``, ``<marker>.z`` of an output
matrix acting on ``q``:

- static: the steady state of every distinct sampled tension. The DC response is linear,
  ``K q = Hᵀ u``, so the static output gain ``G = C K⁻¹Hᵀ`` (p × m) is computed once, with one
  factorisation of ``K`` and one solve with ``m`` right-hand sides, and every sampled
  tension costs a p × m product. Its exact radius over the tension box is attained at a
  corner (a convex function of ``u`` on a box), so the corners are evaluated too.
- dynamic: the marker outputs along the simulated trajectories of stage ``bound``
  (:class:`~softtrack_cli.bound.residual.ProjectedTrajectories`).

Reported: the clouds, their extent per axis (cm), the radius around rest (m) and that radius
as a fraction of the body length (the paper finds about 6 cm, 33 % of its 18 cm trunk).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product
from typing import Sequence

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..errors import ParameterError
from ..linsolve import factorize
from .sampling import TensionBox

#: Corners of the tension box evaluated exactly for the static radius up to this many cables
#: (2^16 products of a p × m matrix are instantaneous); beyond, the sampled tensions only.
MAX_EXACT_CORNER_CABLES: int = 16

#: Stored point clouds are thinned (evenly, deterministically) to at most this many points;
#: extents and radii are always computed from every point.
MAX_STORED_POINTS: int = 20000

AXES = ("x", "y", "z")

__all__ = ["TipWorkspace", "marker_rows", "static_output_gain", "tip_workspace"]


def marker_rows(names: Sequence[str], marker: str) -> np.ndarray:
    """Row indices of ``<marker>.x``, ``<marker>.y``, ``<marker>.z`` among ``names``.

    Raises
    ------
    ParameterError
        (parameter ``marker``) when one of the three rows is missing; the message lists the
        markers that do have three rows.
    """
    names = list(names)
    idx = []
    for axis in AXES:
        key = f"{marker}.{axis}"
        if key not in names:
            prefixes = sorted({nm.rsplit(".", 1)[0] for nm in names if "." in nm})
            complete = [mk for mk in prefixes if all(f"{mk}.{a}" in names for a in AXES)]
            raise ParameterError("marker", f"no output row {key!r}; markers with x, y, z rows: {complete}")
        idx.append(names.index(key))
    return np.array(idx)


def static_output_gain(
    K: sp.spmatrix, H: sp.spmatrix | np.ndarray, C: sp.spmatrix | np.ndarray, backend: str = "auto"
) -> np.ndarray:
    """The DC gain ``G = C K⁻¹ Hᵀ`` from input to output, (p, m).

    Parameters
    ----------
    K : (n, n) sparse SPD, N/m
    H : (m, n), dimensionless
    C : (p, n), output rows on ``q``
    backend : {"auto", "cholmod", "cvxopt", "splu"}

    Returns
    -------
    (p, m) float, m/N for marker rows
    """
    K = sp.csc_matrix(K, dtype=float)
    Ht = sp.csr_matrix(H, dtype=float).T.toarray()
    if Ht.shape[0] != K.shape[0]:
        raise InputError(f"workspace: H has {Ht.shape[0]} columns, K has {K.shape[0]} rows")
    C = sp.csr_matrix(C, dtype=float)
    if C.shape[1] != K.shape[0]:
        raise InputError(f"workspace: the output matrix has {C.shape[1]} columns, K has {K.shape[0]} rows")
    Z = np.asarray(factorize(K, spd=True, backend=backend).solve(Ht)).reshape(K.shape[0], -1)
    return np.asarray(C @ Z)


def _thin(points: np.ndarray, max_points: int) -> np.ndarray:
    if points.shape[0] <= max_points:
        return points
    keep = np.linspace(0, points.shape[0] - 1, max_points).round().astype(int)
    return points[keep]


def _extent_cm(points: np.ndarray) -> np.ndarray:
    if points.shape[0] == 0:
        return np.zeros(3)
    return 100.0 * (points.max(axis=0) - points.min(axis=0))


@dataclass(frozen=True, eq=False)
class TipWorkspace:
    """The reachable displacements of one marker.

    Attributes
    ----------
    marker : str
    static_points : (N, 3) float, m
        DC displacement for the distinct sampled tensions (thinned to ``MAX_STORED_POINTS``).
    trajectory_points : (M, 3) float, m
        Displacement along the trajectories (empty if none were given; thinned likewise).
    static_extent_cm, trajectory_extent_cm, extent_cm : (3,) float, cm
        ``max − min`` per axis of the static cloud, the trajectory cloud, and both.
    static_radius, trajectory_radius, radius : float, m
        Largest distance from rest in each cloud and in both.
    corner_radius : float or None, m
        Exact largest static distance over the tension box (its corners), when a box was
        given and ``m ≤ MAX_EXACT_CORNER_CABLES``.
    body_length : float, m
    radius_fraction : float
        ``radius / body_length``.
    static_radius_fraction : float
        ``max(static_radius, corner_radius) / body_length``: the static (quasi-steady)
        workspace, comparable to the paper's 6 cm, 33 %.
    rest_position : (3,) float or None, m
        The marker's rest position, if given (the clouds are displacements from it).
    n_static, n_trajectory : int
        Points before thinning.
    """

    marker: str
    static_points: np.ndarray
    trajectory_points: np.ndarray
    static_extent_cm: np.ndarray
    trajectory_extent_cm: np.ndarray
    extent_cm: np.ndarray
    static_radius: float
    trajectory_radius: float
    radius: float
    corner_radius: float | None
    body_length: float
    radius_fraction: float
    static_radius_fraction: float
    rest_position: np.ndarray | None
    n_static: int
    n_trajectory: int


def tip_workspace(
    K: sp.spmatrix,
    H: sp.spmatrix | np.ndarray,
    C: sp.spmatrix | np.ndarray,
    names: Sequence[str],
    inputs: np.ndarray,
    body_length: float,
    *,
    marker: str = "tip",
    trajectory_outputs: np.ndarray | None = None,
    box: TensionBox | None = None,
    rest_position: np.ndarray | None = None,
    backend: str = "auto",
) -> TipWorkspace:
    """The static and dynamic workspace of ``marker``.

    Parameters
    ----------
    K : (n, n) sparse SPD, N/m
    H : (m, n), dimensionless
    C : (p, n)
        Output rows on ``q`` containing ``<marker>.x/.y/.z`` (e.g. ``MechanicalModel.C_m``).
    names : sequence of str, length p
        Row names of ``C`` (``MechanicalModel.measured_names``).
    inputs : (T, m, k) float, N
        The sampled inputs ``u = λ − λ0`` (stage ``bound``'s sweep).
    body_length : float, m
        Length of the body (the trunk: 0.18 m), for the radius fraction.
    marker : str
    trajectory_outputs : (T+1, p, k) float or None, m
        The same output rows along the simulated trajectories
        (``ProjectedTrajectories.measured`` when ``C = C_m``).
    box : TensionBox or None
        When given, the static radius is also evaluated exactly at the box corners.
    rest_position : (3,) float or None, m
        Recorded only (the clouds are displacements from rest).
    backend : {"auto", "cholmod", "cvxopt", "splu"}

    Returns
    -------
    TipWorkspace
    """
    if not (np.isfinite(body_length) and body_length > 0):
        raise ParameterError("body_length", f"must be positive (m), got {body_length!r}")
    names = list(names)
    C = sp.csr_matrix(C, dtype=float)
    if len(names) != C.shape[0]:
        raise InputError(f"workspace: {len(names)} output names for {C.shape[0]} output rows")
    rows = marker_rows(names, marker)
    U = np.asarray(inputs, dtype=float)
    if U.ndim == 2:
        U = U[:, :, None]
    m = sp.csr_matrix(H).shape[0]
    if U.ndim != 3 or U.shape[1] != m:
        raise InputError(f"workspace: inputs must have shape (T, m={m}, k), got {np.shape(inputs)}")
    G = static_output_gain(K, H, C[rows], backend=backend)  # (3, m)
    distinct = np.unique(U.transpose(0, 2, 1).reshape(-1, m), axis=0)
    static = distinct @ G.T
    corner_radius = None
    if box is not None and box.m == m and m <= MAX_EXACT_CORNER_CABLES:
        bits = np.array(list(product((0.0, 1.0), repeat=m)))
        corners = box.u_min + bits * (box.u_max - box.u_min)
        corner_radius = float(np.linalg.norm(corners @ G.T, axis=1).max())
    if trajectory_outputs is not None:
        Y = np.asarray(trajectory_outputs, dtype=float)
        if Y.ndim != 3 or Y.shape[1] != C.shape[0]:
            raise InputError(f"workspace: trajectory outputs must have shape (T+1, p={C.shape[0]}, k), got {Y.shape}")
        dynamic = Y[:, rows, :].transpose(0, 2, 1).reshape(-1, 3)
    else:
        dynamic = np.zeros((0, 3))
    both = np.vstack([static, dynamic])
    radius_of = lambda P: float(np.linalg.norm(P, axis=1).max()) if P.shape[0] else 0.0  # noqa: E731
    r_static, r_dyn = radius_of(static), radius_of(dynamic)
    radius = max(r_static, r_dyn)
    r_quasi = max(r_static, corner_radius or 0.0)
    return TipWorkspace(
        marker=marker,
        static_points=_thin(static, MAX_STORED_POINTS),
        trajectory_points=_thin(dynamic, MAX_STORED_POINTS),
        static_extent_cm=_extent_cm(static),
        trajectory_extent_cm=_extent_cm(dynamic),
        extent_cm=_extent_cm(both),
        static_radius=r_static,
        trajectory_radius=r_dyn,
        radius=radius,
        corner_radius=corner_radius,
        body_length=float(body_length),
        radius_fraction=radius / float(body_length),
        static_radius_fraction=r_quasi / float(body_length),
        rest_position=None if rest_position is None else np.asarray(rest_position, dtype=float).reshape(3),
        n_static=int(static.shape[0]),
        n_trajectory=int(dynamic.shape[0]),
    )
