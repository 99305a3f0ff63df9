"""The cable matrix ``H`` (method.md §2), with SoftRobots ``CableConstraint`` semantics.

Cable ``i`` is a polyline ``p_0 … p_k``. The pulling point ``p_0`` is fixed (the motor);
``p_1 … p_k`` are attached to the body by barycentric coordinates ``β`` in the tetrahedra
that contain them, so ``dp_j = Σ_a β_ja dq_{node a}``. With unit tangents
``t_j = (p_{j+1} − p_j) / ‖p_{j+1} − p_j‖`` of the segments, the cable's length is
``L = Σ_j ‖p_{j+1} − p_j‖`` and its shortening, linearised at rest,

    δ_i = −Σ_j t_jᵀ (dp_{j+1} − dp_j) = −dL,

so row ``i`` of ``H`` is ``−∂L/∂q``: the attached point ``p_j`` contributes
``−(t_{j−1} − t_j)`` (``t_k`` := 0 at the cable's end) spread on its tetrahedron's nodes by
``β_j``. ``f = Hᵀ λ`` is the force of tension ``λ`` on the nodes and does work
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
from ..mesh.locate import locate_points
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
        ``points[0]`` is the fixed pulling point.
    tet_index : (k,) int64
        Tetrahedron of each attached point ``points[1:]``.
    barycentric : (k, 4) float
        Barycentric coordinates of ``points[1:]`` in those tetrahedra.
    """

    name: str
    points: np.ndarray
    tet_index: np.ndarray
    barycentric: np.ndarray


def attach_cable(nodes: np.ndarray, tets: np.ndarray, cable: Cable) -> AttachedCable:
    """Locate a cable's attached points in the mesh.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int
    cable : Cable

    Returns
    -------
    AttachedCable

    Raises
    ------
    InputError
        If the cable has fewer than two points, a degenerate segment, or an attached point
        outside the body (the message names the cable).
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
    tet_index, bary = locate_points(nodes, tets, pts[1:], label=f"cable '{cable.name}' attached point")
    return AttachedCable(cable.name, pts, tet_index, bary)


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
        barycentric interpolation, the pulling point stays.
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
        pts[1:] += np.einsum("ka,kai->ki", w, u[node])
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
    outgoing = np.vstack([tangents[1:], np.zeros((1, 3))])  # t_j for attached point j = 1..k
    dL_dp = tangents - outgoing  # ∂L/∂p_j = t_{j-1} - t_j, (k, 3)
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
        With at least one cable.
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
        No cables, duplicate names, a cable not inside the body, or a cable that acts on
        fixed nodes only.
    """
    if not mesh.cables:
        raise InputError("mesh: no cables; at least one cable is needed to actuate the body")
    names = tuple(c.name for c in mesh.cables)
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InputError(f"mesh: duplicate cable names {dup}")
    n_nodes = len(mesh.nodes) if interpolation is None else interpolation.n_nodes
    attached = tuple(attach_cable(mesh.nodes, mesh.tets, c) for c in mesh.cables)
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
