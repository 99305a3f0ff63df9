"""The cable matrix ``H`` (method.md §2), with SoftRobots ``CableConstraint`` semantics.

Cable ``i`` is a polyline ``p_0 … p_k``. With ``has_pull_point`` (SoftRobots' default,
``hasPullPoint=true``) the pulling point ``p_0`` is fixed in space (the motor) and
``p_1 … p_k`` are attached to the body; without it ``p_0`` is the first point of the cable
and is attached to the body like the others (``hasPullPoint=false``: the cable starts on
the body). Attached points follow the body by barycentric coordinates ``β`` in their
element (:func:`..mesh.locate.attach_points`: the containing element, or for a point
outside the nearest one, extrapolated as SOFA's ``BarycentricMapping`` does), so
``dp_j = Σ_a β_ja dq_{node a}``. With unit tangents
``t_j = (p_{j+1} − p_j) / ‖p_{j+1} − p_j‖`` of the segments, the cable's length is
``L = Σ_j ‖p_{j+1} − p_j‖`` and its shortening, linearised at rest,

    δ_i = −Σ_j t_jᵀ (dp_{j+1} − dp_j) = −dL,

so row ``i`` of ``H`` is ``−∂L/∂q``: the attached point ``p_j`` contributes
``−(t_{j−1} − t_j)`` (``t_k`` := 0 at the cable's end, ``t_{−1}`` := 0 for an attached
``p_0``) spread on its tetrahedron's nodes by ``β_j``. ``f = Hᵀ λ`` is the force of tension ``λ`` on the nodes and does work
``fᵀ dq = λ δ``: a pulled cable (``λ > 0``) shortens.

With quadratic elements (method.md §2b) the attached points move with the element's ten
nodes, ``dp_j = Σ_i N_i(ξ_j) dq_{node i}``: pass an ``interpolation``
(:class:`softtrack_cli.fem.p2.QuadraticTets`) whose ``point_weights(tet_index, β)`` gives
the nodes and weights of a point from its element and barycentric coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..mesh.locate import attach_points
from ..mesh.types import BodyMesh, Cable

#: Shortest admissible cable segment relative to the mesh's bounding-box diagonal: a shorter
#: segment has no reliable tangent (two points given twice, or a typo).
MIN_RELATIVE_SEGMENT = 1e-9

#: Largest |entry| of a row of H restricted to the free DOFs, relative to the row before
#: restriction, below which the cable is declared to act on fixed nodes only.
MIN_FREE_ROW_FRACTION = 1e-12


class PointInterpolation(Protocol):
    """How a displacement field moves a point of the body (P1 is the default, inline)."""

    @property
    def n_nodes(self) -> int:
        """Number of nodes of the field."""

    def point_weights(self, tet_index: np.ndarray, barycentric: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(nodes (k, l) int, weights (k, l) float)`` of points given by element and β."""


def point_weights(
    tets: np.ndarray, tet_index: np.ndarray, barycentric: np.ndarray, interpolation: PointInterpolation | None
) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights that move located points: barycentric (P1) or an interpolation's."""
    if interpolation is None:
        return np.asarray(tets)[tet_index], np.asarray(barycentric, dtype=float)
    return interpolation.point_weights(tet_index, barycentric)


@dataclass(frozen=True)
class AttachedCable:
    """A cable located in the mesh.

    Attributes
    ----------
    name : str
    points : (k+1, 3) float, m
        ``points[0]`` is the pulling point.
    tet_index : (k,) or (k+1,) int64
        Tetrahedron of each attached point: ``points[1:]``, or every point when the pulling
        point is attached too (``has_pull_point`` false).
    barycentric : (k, 4) or (k+1, 4) float
        Barycentric coordinates of the attached points in those tetrahedra.
    has_pull_point : bool
        ``points[0]`` fixed in space (True) or attached to the body (False).
    distance : (k,) or (k+1,) float, m
        Distance of each attached point to the body (0 inside).
    """

    name: str
    points: np.ndarray
    tet_index: np.ndarray
    barycentric: np.ndarray
    has_pull_point: bool = True
    distance: np.ndarray | None = None

    @property
    def first_attached(self) -> int:
        """Index in ``points`` of the first attached point (1, or 0 without a pull point)."""
        return 1 if self.has_pull_point else 0


def attach_cable(
    nodes: np.ndarray, tets: np.ndarray, cable: Cable, tolerance: float | None = None
) -> AttachedCable:
    """Locate a cable's attached points in the mesh.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int
    cable : Cable
    tolerance : float, optional, m
        Attachment tolerance of points outside the body (:func:`..mesh.locate.attach_points`).

    Returns
    -------
    AttachedCable

    Raises
    ------
    InputError
        If the cable has fewer than two points, a degenerate segment, or an attached point
        farther outside the body than the tolerance (the message names the cable; an
        :class:`..mesh.locate.AttachmentError` with the point's index in ``points``).
    """
    pts = np.asarray(cable.points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
        raise InputError(
            f"cable '{cable.name}': needs a pulling point and at least one attached point, "
            f"shape (k+1, 3) with k >= 1; got {pts.shape}"
        )
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    scale = float(np.linalg.norm(np.ptp(nodes, axis=0)))
    short = np.flatnonzero(seg <= MIN_RELATIVE_SEGMENT * scale)
    if short.size:
        j = int(short[0])
        raise InputError(
            f"cable '{cable.name}': segment {j} (points {j} -> {j + 1}) has length {seg[j]:.3e} m; "
            "consecutive cable points must be distinct"
        )
    first = 1 if cable.has_pull_point else 0
    att = attach_points(
        nodes, tets, pts[first:], tolerance=tolerance, label=f"cable '{cable.name}' point", index_offset=first
    )
    return AttachedCable(cable.name, pts, att.tet_index, att.barycentric, cable.has_pull_point, att.distance)


def cable_length(
    nodes: np.ndarray,
    tets: np.ndarray,
    cable: AttachedCable,
    displacement: np.ndarray | None = None,
    interpolation: PointInterpolation | None = None,
) -> float:
    """Length of a cable whose attached points follow a displacement field.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int
    cable : AttachedCable
    displacement : (3N,) float, m, optional
        Nodal displacements ``q`` (DOF ``3 * node + axis``); attached points move by
        barycentric interpolation, a fixed pulling point stays.
    interpolation : PointInterpolation, optional
        For a field on other nodes than the vertices (P2: ``3 n_nodes`` DOFs).

    Returns
    -------
    float, m
        ``Σ_j ‖p_{j+1} − p_j‖``.
    """
    pts = cable.points.copy()
    if displacement is not None:
        u = np.asarray(displacement, dtype=float).reshape(-1, 3)
        node, w = point_weights(tets, cable.tet_index, cable.barycentric, interpolation)
        pts[cable.first_attached:] += np.einsum("ka,kai->ki", w, u[node])
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def cable_row(
    tets: np.ndarray, cable: AttachedCable, n_nodes: int, interpolation: PointInterpolation | None = None
) -> sp.csr_matrix:
    """Row of ``H`` of one cable over all DOFs (before eliminating fixed ones).

    Parameters
    ----------
    tets : (E, 4) int
    cable : AttachedCable
    n_nodes : int
    interpolation : PointInterpolation, optional
        P2 attachment (default P1, barycentric).

    Returns
    -------
    (1, 3N) csr_matrix, dimensionless
        ``−∂L/∂q`` at rest.
    """
    seg = np.diff(cable.points, axis=0)
    tangents = seg / np.linalg.norm(seg, axis=1, keepdims=True)  # (k, 3): t_0 .. t_{k-1}
    zero = np.zeros((1, 3))
    incoming = np.vstack([zero, tangents])  # t_{j-1} for point j = 0..k (none into p_0)
    outgoing = np.vstack([tangents, zero])  # t_j for point j = 0..k (none out of p_k)
    dL_dp = (incoming - outgoing)[cable.first_attached:]  # ∂L/∂p_j = t_{j-1} - t_j
    node, w = point_weights(tets, cable.tet_index, cable.barycentric, interpolation)  # (k, l)
    coeff = -w[:, :, None] * dL_dp[:, None, :]  # (k, l, 3)
    cols = (3 * node[:, :, None] + np.arange(3)[None, None, :]).ravel()
    row = sp.coo_matrix(
        (coeff.ravel(), (np.zeros(cols.size, dtype=np.int64), cols)), shape=(1, 3 * n_nodes)
    ).tocsr()
    row.sum_duplicates()
    return row


def cable_matrix(
    mesh: BodyMesh, free_dofs: np.ndarray, interpolation: PointInterpolation | None = None
) -> tuple[sp.csr_matrix, tuple[str, ...], tuple[AttachedCable, ...]]:
    """The cable matrix ``H`` on the free DOFs (method.md §2).

    Parameters
    ----------
    mesh : BodyMesh
        With at least one cable; its ``attach_tolerance`` applies to points outside.
    free_dofs : (n,) int
        Indices ``3 * node + axis`` of the free DOFs.
    interpolation : PointInterpolation, optional
        P2 attachment; ``free_dofs`` then index its nodes.

    Returns
    -------
    H : (m, n) csr_matrix, dimensionless
        Row ``i`` maps ``q`` to the shortening ``δ_i`` (m per m); ``Hᵀ λ`` are the nodal
        forces of tensions ``λ`` (N).
    names : tuple of str
        Cable names, one per row.
    attached : tuple of AttachedCable
        The located cables (for outputs and checks).

    Raises
    ------
    InputError
        No cables, duplicate names, a cable point too far outside the body, or a cable that
        acts on fixed nodes only.
    """
    if not mesh.cables:
        raise InputError("mesh: no cables; at least one cable is needed to actuate the body")
    names = tuple(c.name for c in mesh.cables)
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InputError(f"mesh: duplicate cable names {dup}")
    n_nodes = len(mesh.nodes) if interpolation is None else interpolation.n_nodes
    attached = tuple(attach_cable(mesh.nodes, mesh.tets, c, mesh.attach_tolerance) for c in mesh.cables)
    full = sp.vstack([cable_row(mesh.tets, c, n_nodes, interpolation) for c in attached]).tocsr()
    H = full[:, np.asarray(free_dofs)].tocsr()
    H.sort_indices()
    full_norm = abs(full).max(axis=1).toarray().ravel()
    free_norm = abs(H).max(axis=1).toarray().ravel()
    dead = np.flatnonzero(free_norm <= MIN_FREE_ROW_FRACTION * full_norm)
    if dead.size:
        raise InputError(
            f"cable '{names[dead[0]]}': all its attached points move with fixed nodes only, "
            "so it cannot actuate the body"
        )
    return H, names, attached
