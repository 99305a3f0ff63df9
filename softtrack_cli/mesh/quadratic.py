"""Mid-edge nodes of a tetrahedral mesh: the geometry of quadratic (P2) elements (method.md §2b).

A 10-node tetrahedron has its four vertices and one node per edge. ``mesh`` owns the
geometry, so it makes the mid-edge nodes once and stores them with the mesh (the
``mid_edge`` group of the mesh artifact, docs/artifacts.md); ``assemble`` uses them when
``assemble.element`` is ``P2`` and ignores them for ``P1``.

Where the mid-edge nodes go:

- on an edge of the body's boundary that lies on a *known curved surface* (the trunk's
  frustum: :class:`softtrack_cli.mesh.trunk.Frustum`), the edge's midpoint is moved onto the
  surface; the elements touching it become curved (isoparametric) and the body's boundary is
  then met to third order in the mesh size instead of second;
- everywhere else (interior edges, the flat faces of the box and of the trunk's ends, and
  every edge of an imported or surface-meshed body, whose true surface softtrack does not
  know), at the straight midpoint.

Which mid-edge nodes are fixed (a clamped face fixes its own edges, nothing else): the node
of an edge is fixed when one fixed-node selector fixes *both* its end vertices and, for a
region selector (``box``, ``plane``), the mid-edge node itself lies in that region too. On a
clamped face this fixes exactly the face's edges, so the whole face is clamped (P2's trace on
a face is determined by its 6 face nodes). It does not fix a chord between two clamped
regions, nor an edge whose ends were fixed by two different selectors. Node-index lists
(``nodes``) and ``points`` name vertices of the P1 mesh; their mid-edge nodes follow the
"both ends fixed by the same selector" rule. Local edge order in an element is VTK's
(:data:`LOCAL_EDGES`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

import numpy as np

from ..errors import InputError

#: Local edges of a tetrahedron in VTK_QUADRATIC_TETRA order (meshio's ``tetra10``): node
#: ``4 + k`` of a 10-node element sits on the edge ``LOCAL_EDGES[k]``.
LOCAL_EDGES = np.array([[0, 1], [1, 2], [0, 2], [0, 3], [1, 3], [2, 3]], dtype=np.int64)

#: Local faces (vertex triples) of a tetrahedron: face ``i`` is opposite vertex ``i``.
_LOCAL_FACES = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]], dtype=np.int64)

#: A vertex lies on a known surface when its distance to it is below this fraction of the
#: body's bounding-box diagonal (the generators place surface nodes exactly, to rounding).
ON_SURFACE_REL_TOL = 1e-9

#: A mid-edge node is "curved" when it is off its edge's midpoint by more than this fraction
#: of the edge's length.
CURVED_REL_TOL = 1e-12


class Surface(Protocol):
    """A known curved part of a body's boundary."""

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) of ``points`` (k, 3) to the surface, (k,)."""

    def project(self, points: np.ndarray) -> np.ndarray:
        """The points (k, 3) moved onto the surface, (k, 3), m."""


@dataclass(frozen=True)
class MidEdgeNodes:
    """The mid-edge nodes of a tetrahedral mesh.

    Attributes
    ----------
    edges : (Ne, 2) int64
        Every edge once, as ``(i, j)`` with ``i < j``, sorted lexicographically.
    points : (Ne, 3) float, m
        Position of the node on each edge (the midpoint, or on the known surface).
    fixed : (k,) int64
        Sorted indices into ``edges`` of the fixed mid-edge nodes.
    curved_surface : bool
        True when some mid-edge nodes were placed on a known curved surface.
    """

    edges: np.ndarray
    points: np.ndarray
    fixed: np.ndarray
    curved_surface: bool = False


def mesh_edges(tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The edges of a tetrahedral mesh and each element's six edges.

    Parameters
    ----------
    tets : (E, 4) int

    Returns
    -------
    edges : (Ne, 2) int64
        ``i < j``, sorted lexicographically.
    tet_edges : (E, 6) int64
        ``edges[tet_edges[e, k]]`` is the local edge ``LOCAL_EDGES[k]`` of element ``e``.
    """
    tets = np.asarray(tets, dtype=np.int64)
    pairs = np.sort(tets[:, LOCAL_EDGES], axis=2).reshape(-1, 2)  # (6E, 2)
    n = int(tets.max()) + 1 if tets.size else 0
    keys = pairs[:, 0] * n + pairs[:, 1]
    unique, inverse = np.unique(keys, return_inverse=True)
    edges = np.column_stack([unique // n, unique % n]).astype(np.int64)
    return edges, inverse.reshape(len(tets), 6).astype(np.int64)


def element_edges(tets: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Each element's six edges as indices into a given edge list.

    Parameters
    ----------
    tets : (E, 4) int
    edges : (Ne, 2) int
        As :attr:`MidEdgeNodes.edges` (sorted pairs, sorted rows).

    Returns
    -------
    (E, 6) int64

    Raises
    ------
    InputError
        An element edge that is not in ``edges`` (mid-edge nodes of another mesh).
    """
    tets = np.asarray(tets, dtype=np.int64)
    edges = np.asarray(edges, dtype=np.int64)
    n = max(int(tets.max()), int(edges.max()) if edges.size else 0) + 1
    keys = edges[:, 0] * n + edges[:, 1]
    pairs = np.sort(tets[:, LOCAL_EDGES], axis=2)
    want = pairs[..., 0] * n + pairs[..., 1]
    pos = np.searchsorted(keys, want)
    pos = np.clip(pos, 0, len(keys) - 1)
    bad = keys[pos] != want
    if np.any(bad):
        e = int(np.flatnonzero(bad.any(axis=1))[0])
        raise InputError(
            f"mesh: element {e} has an edge without a mid-edge node ({int(bad.sum())} edges missing): "
            "the mid-edge nodes belong to another mesh; run `softtrack mesh` again"
        )
    return pos.astype(np.int64)


def boundary_faces(tets: np.ndarray) -> np.ndarray:
    """Faces that belong to one element only, (F, 3) int64 vertex triples (sorted)."""
    tets = np.asarray(tets, dtype=np.int64)
    faces = np.sort(tets[:, _LOCAL_FACES], axis=2).reshape(-1, 3)
    n = int(tets.max()) + 1
    keys = (faces[:, 0] * n + faces[:, 1]) * n + faces[:, 2]  # exact below 2 million nodes
    order = np.argsort(keys, kind="stable")
    k = keys[order]
    first = np.r_[True, k[1:] != k[:-1]]
    last = np.r_[k[1:] != k[:-1], True]
    return faces[order[first & last]]


def _diag(nodes: np.ndarray) -> float:
    return float(np.linalg.norm(nodes.max(axis=0) - nodes.min(axis=0)))


def surface_edges(nodes: np.ndarray, tets: np.ndarray, edges: np.ndarray, surface: Surface) -> np.ndarray:
    """Which edges lie on a known surface: edges of boundary faces whose three vertices do.

    Returns
    -------
    (Ne,) bool
    """
    faces = boundary_faces(tets)
    tol = ON_SURFACE_REL_TOL * _diag(nodes)
    on = np.asarray(surface.distance(nodes)) <= tol
    faces = faces[on[faces].all(axis=1)]
    if faces.size == 0:
        return np.zeros(len(edges), dtype=bool)
    pairs = np.sort(faces[:, [[0, 1], [1, 2], [0, 2]]], axis=2).reshape(-1, 2)
    n = int(max(edges.max(), pairs.max())) + 1
    keys = edges[:, 0] * n + edges[:, 1]
    return np.isin(keys, pairs[:, 0] * n + pairs[:, 1])


@dataclass(frozen=True)
class EdgeClamp:
    """What one fixed-node selector fixes, for the mid-edge nodes.

    Attributes
    ----------
    vertices : (k,) int
        The vertices the selector fixed.
    region : callable or None
        ``region(points (p, 3)) -> (p,) bool``: the selector's region (box, plane), which
        the mid-edge node must lie in as well; None for index and points selectors.
    """

    vertices: np.ndarray
    region: Callable[[np.ndarray], np.ndarray] | None = None


def fixed_edges(
    n_vertices: int, edges: np.ndarray, points: np.ndarray, clamps: Sequence[EdgeClamp]
) -> np.ndarray:
    """Indices of the fixed mid-edge nodes (module docstring: the rule).

    Parameters
    ----------
    n_vertices : int
    edges : (Ne, 2) int
    points : (Ne, 3) float, m
        Mid-edge node positions.
    clamps : sequence of EdgeClamp
        One per selector.

    Returns
    -------
    (k,) int64, sorted
    """
    fixed = np.zeros(len(edges), dtype=bool)
    for clamp in clamps:
        mask = np.zeros(n_vertices, dtype=bool)
        mask[np.asarray(clamp.vertices, dtype=np.int64)] = True
        both = mask[edges[:, 0]] & mask[edges[:, 1]]
        if clamp.region is not None and both.any():
            idx = np.flatnonzero(both)
            both[idx] = np.asarray(clamp.region(points[idx]), dtype=bool)
        fixed |= both
    return np.flatnonzero(fixed).astype(np.int64)


def mid_edge_nodes(
    nodes: np.ndarray,
    tets: np.ndarray,
    fixed_nodes: np.ndarray,
    *,
    surface: Surface | None = None,
    clamps: Sequence[EdgeClamp] | None = None,
) -> MidEdgeNodes:
    """Make the mid-edge nodes of a mesh.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int
    fixed_nodes : (k,) int
        Fixed vertices.
    surface : Surface, optional
        A known curved boundary: the mid-edge nodes of its edges are projected onto it.
    clamps : sequence of EdgeClamp, optional
        The selectors that fixed ``fixed_nodes`` (default: one clamp of all fixed vertices,
        no region: an edge is fixed when both its ends are).

    Returns
    -------
    MidEdgeNodes
    """
    nodes = np.asarray(nodes, dtype=float)
    edges, _ = mesh_edges(tets)
    points = 0.5 * (nodes[edges[:, 0]] + nodes[edges[:, 1]])
    curved = False
    if surface is not None:
        on = surface_edges(nodes, tets, edges, surface)
        if on.any():
            points[on] = surface.project(points[on])
            length = np.linalg.norm(nodes[edges[on, 1]] - nodes[edges[on, 0]], axis=1)
            moved = np.linalg.norm(points[on] - 0.5 * (nodes[edges[on, 0]] + nodes[edges[on, 1]]), axis=1)
            curved = bool(np.any(moved > CURVED_REL_TOL * length))
    if clamps is None:
        clamps = [EdgeClamp(np.asarray(fixed_nodes, dtype=np.int64))]
    fixed = fixed_edges(len(nodes), edges, points, clamps)
    return MidEdgeNodes(edges=edges, points=points, fixed=fixed, curved_surface=curved)
