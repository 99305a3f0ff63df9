"""Point location in a tetrahedral mesh: which element holds a point, and where in it.

Cable points and output markers (method.md §1) are attached to the body by barycentric
coordinates in the tetrahedron that contains them: a point ``p`` in tetrahedron ``t`` with
vertices ``x_0 … x_3`` is ``p = Σ_i β_i x_i`` with ``Σ_i β_i = 1``, and its displacement is
``dp = Σ_i β_i du_i`` (the rows of ``H`` and ``C`` in §2).

Algorithm (vectorised): a k-d tree on the element centroids proposes the ``_K_NEAREST``
nearest elements of every point; the barycentric test is evaluated on all of them at once.
Points that none of them contains fall back to every element whose centroid lies within that
element's reach (its largest centroid-to-vertex distance) plus the tolerance, searched per
reach class (factors of two): that set holds every element that can contain the point, so a
point still unresolved is outside the body.

Points outside the body (:func:`attach_points`) are attached as SOFA's ``BarycentricMapping``
attaches them (``BarycentricMapperMeshTopology::init``; the ``TetrahedronSetTopology``
mapper applies the same rule within a hashed neighbourhood of the point): every element
scores ``d = max_i(−β_i)``, which is ``≤ 0`` exactly for the elements containing the point,
and an element with ``d > 0`` scores the squared distance from the point to its centroid
instead; the lowest score wins, the first element on a tie. So a point inside keeps its
containing element, and a point outside goes to the element whose centroid is nearest, with
its barycentric coordinates in that element extrapolated (not clipped: some are negative,
``Σ β_i = 1`` still holds and ``Σ β_i x_i`` is the point itself). Its distance to the body is
reported, and a point farther than the attachment tolerance is refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .quality import boundary_faces

# Tolerances ------------------------------------------------------------------------------
#: Default inside tolerance relative to the mesh's bounding-box diagonal: points on a face,
#: edge or node computed in floating point land a few ulps outside; 1e-6 of the body's size
#: (0.2 µm on the 18 cm trunk) accepts them and nothing a user could mean as "outside".
LOCATE_REL_TOL: float = 1e-6
#: Elements with |6·volume| below this fraction of their longest edge cubed are degenerate
#: and never reported as containing a point (their barycentric coordinates are undefined).
DEGENERATE_REL_VOLUME: float = 1e-12
#: Candidates proposed by the k-d tree per point before the exhaustive fallback.
_K_NEAREST: int = 16
#: Point-element pairs evaluated per vectorised batch (bounds the temporary memory, ~100 MB).
_PAIR_CHUNK: int = 400_000
#: Default attachment tolerance of a point outside the body, as a multiple of the longest
#: edge of the element it attaches to. Within one element size the extrapolated coordinates
#: stay O(1) (|β| ≲ 2) and the point moves with the body's local deformation, as a cable
#: channel beside the mesh does in SOFA; farther out the point's motion is dominated by
#: extrapolation, which is a modelling error rather than an attachment.
ATTACH_EDGE_FACTOR: float = 1.0
#: Nearest centroids examined per outside point for SOFA's nearest-centroid rule (the
#: nearest is among them; the others settle exact ties by the lowest element index).
_K_CENTROID: int = 8
#: Nearest boundary-face centroids tried first for the distance to the body (the exact
#: minimum then comes from a ball search bounded by the best distance found).
_K_FACES: int = 8


def _as_mesh_arrays(nodes: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    nodes = np.asarray(nodes, dtype=float)
    tets = np.asarray(tets)
    if nodes.ndim != 2 or nodes.shape[1] != 3:
        raise InputError(f"mesh nodes must have shape (N, 3), got {nodes.shape}")
    if tets.ndim != 2 or tets.shape[1] != 4 or tets.shape[0] == 0:
        raise InputError(f"mesh tetrahedra must have shape (E, 4) with E >= 1, got {tets.shape}")
    tets = tets.astype(np.int64, copy=False)
    if tets.min() < 0 or tets.max() >= nodes.shape[0]:
        raise InputError(
            f"mesh tetrahedra index nodes outside 0..{nodes.shape[0] - 1} "
            f"(min {tets.min()}, max {tets.max()})"
        )
    return nodes, tets


def _default_tol(nodes: np.ndarray) -> float:
    diag = float(np.linalg.norm(nodes.max(axis=0) - nodes.min(axis=0)))
    return LOCATE_REL_TOL * diag


def _face_planes(nodes: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inward unit normals, offsets and heights of the four faces of each element.

    Face ``i`` is the face opposite vertex ``i``. The signed distance of ``p`` to the plane of
    face ``i``, positive on the side of vertex ``i``, is ``normals[:, i] @ p - offsets[:, i]``,
    and ``β_i = distance / heights[:, i]``.

    Returns
    -------
    normals : (m, 4, 3) float
    offsets : (m, 4) float, m
    heights : (m, 4) float, m
        Distance of vertex ``i`` to the opposite face; NaN for degenerate elements.
    """
    x = nodes[tets]  # (m, 4, 3)
    opp = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
    a = x[:, opp[:, 0]]
    b = x[:, opp[:, 1]]
    c = x[:, opp[:, 2]]
    n = np.cross(b - a, c - a)  # (m, 4, 3), area-weighted normal of each face
    area2 = np.linalg.norm(n, axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / area2[:, :, None]
        # Orient towards the opposite vertex.
        h = np.einsum("mij,mij->mi", n, x - a)
        sign = np.sign(h)
        n = n * sign[:, :, None]
        h = np.abs(h)
    edges = x[:, [1, 2, 3, 2, 3, 3]] - x[:, [0, 0, 0, 1, 1, 2]]
    longest = np.linalg.norm(edges, axis=2).max(axis=1)
    vol6 = np.abs(np.einsum("mi,mi->m", x[:, 1] - x[:, 0], np.cross(x[:, 2] - x[:, 0], x[:, 3] - x[:, 0])))
    degenerate = ~(vol6 > DEGENERATE_REL_VOLUME * longest**3)
    h[degenerate] = np.nan
    offsets = np.einsum("mij,mij->mi", n, a)
    return n, offsets, h


def _test_pairs(
    nodes: np.ndarray,
    tets: np.ndarray,
    points: np.ndarray,
    pt_idx: np.ndarray,
    tet_idx: np.ndarray,
    tol: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Evaluate the inside test on (point, element) pairs.

    Returns, per pair, the worst outward distance (m; ``<= tol`` means inside), the
    barycentric coordinates (4,) and the inside flag.
    """
    worst = np.empty(pt_idx.size)
    bary = np.empty((pt_idx.size, 4))
    for s in range(0, pt_idx.size, _PAIR_CHUNK):
        sl = slice(s, s + _PAIR_CHUNK)
        n, off, h = _face_planes(nodes, tets[tet_idx[sl]])
        d = np.einsum("mij,mj->mi", n, points[pt_idx[sl]]) - off  # signed distances, inward +
        with np.errstate(invalid="ignore"):
            bary[sl] = d / h
        w = -d.min(axis=1)  # outward distance beyond the worst face plane
        w[np.isnan(h).any(axis=1)] = np.inf
        worst[sl] = w
    return worst, bary, worst <= tol


def locate_points_masked(
    nodes: np.ndarray,
    tets: np.ndarray,
    points: np.ndarray,
    tol: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Locate points in a tetrahedral mesh without raising for points outside it.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int
        Element connectivity (any orientation).
    points : (k, 3) float, m
    tol : float, optional, m
        A point counts as inside an element when it lies at most ``tol`` outside each of the
        element's four face planes. Default ``LOCATE_REL_TOL`` times the bounding-box
        diagonal of ``nodes``. Points on a face, edge or node are inside.

    Returns
    -------
    tet_index : (k,) int64
        Containing element, ``-1`` for points outside. Where several elements contain a
        point (on a shared face, edge or node) the one it is deepest inside is chosen.
    barycentric : (k, 4) float
        ``β`` with ``points = Σ_i β_i nodes[tets[tet_index, i]]`` and ``Σ β_i = 1``, exactly
        (not clipped: within the tolerance a coordinate may be slightly negative); NaN for
        points outside.
    inside : (k,) bool
    """
    return MeshLocator(nodes, tets).locate_masked(points, tol)


class MeshLocator:
    """A mesh prepared for repeated point location (the k-d tree is built once).

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int
    """

    def __init__(self, nodes: np.ndarray, tets: np.ndarray) -> None:
        from scipy.spatial import cKDTree

        self.nodes, self.tets = _as_mesh_arrays(nodes, tets)
        t = self.tets
        n = self.nodes
        self.centroids = 0.25 * (n[t[:, 0]] + n[t[:, 1]] + n[t[:, 2]] + n[t[:, 3]])
        self.tree = cKDTree(self.centroids)
        self.default_tol = _default_tol(self.nodes)
        self._reach_levels: list | None = None  # (members, tree, reach) per reach class
        self._surface: _BodySurface | None = None

    def surface(self) -> "_BodySurface":
        """The body's boundary triangles, prepared once, for distances to the body."""
        if self._surface is None:
            self._surface = _BodySurface(self.nodes, self.tets)
        return self._surface

    def _levels(self) -> list:
        from scipy.spatial import cKDTree

        # Elements binned by reach (largest centroid-to-vertex distance, factors of 2), so
        # that a few large elements do not widen the exhaustive search for all.
        if self._reach_levels is None:
            n, t, c = self.nodes, self.tets, self.centroids
            reach = np.max(
                np.stack([np.linalg.norm(n[t[:, i]] - c, axis=1) for i in range(4)], axis=1), axis=1
            )
            level = np.floor(np.log2(reach / reach.min())).astype(np.int64)
            self._reach_levels = []
            for lev in np.unique(level):
                members = np.flatnonzero(level == lev)
                self._reach_levels.append(
                    (members, cKDTree(self.centroids[members]), float(reach[members].max()))
                )
        return self._reach_levels

    def locate_masked(
        self, points: np.ndarray, tol: float | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """See :func:`locate_points_masked`."""
        nodes, tets = self.nodes, self.tets
        points = np.asarray(points, dtype=float)
        if points.ndim == 1 and points.size == 3:
            points = points[None, :]
        if points.ndim != 2 or points.shape[1] != 3:
            raise InputError(f"points must have shape (k, 3), got {points.shape}")
        if not np.isfinite(points).all():
            bad = int(np.flatnonzero(~np.isfinite(points).all(axis=1))[0])
            raise InputError(f"point {bad} has non-finite coordinates {points[bad].tolist()}")
        if tol is None:
            tol = self.default_tol
        k = points.shape[0]
        tet_index = np.full(k, -1, dtype=np.int64)
        barycentric = np.full((k, 4), np.nan)
        depth = np.full(k, np.inf)  # worst outward distance of the chosen element, m
        if k == 0:
            return tet_index, barycentric, np.zeros(0, dtype=bool)

        kk = min(_K_NEAREST, tets.shape[0])
        _, cand = self.tree.query(points, k=kk)
        cand = np.asarray(cand).reshape(k, kk)
        pt_idx = np.repeat(np.arange(k), kk)
        _resolve(nodes, tets, points, pt_idx, cand.ravel(), tol, tet_index, barycentric, depth)

        todo = np.flatnonzero(tet_index < 0)
        if todo.size:
            # Exhaustive fallback: every element whose centroid is within its own reach plus
            # tol of the point.
            for members, sub_tree, reach in self._levels():
                lists = sub_tree.query_ball_point(points[todo], r=reach + 2.0 * tol)
                counts = np.fromiter((len(c) for c in lists), dtype=np.int64, count=todo.size)
                if counts.sum() == 0:
                    continue
                pt_idx = np.repeat(todo, counts)
                tet_idx = members[np.concatenate([np.asarray(c, dtype=np.int64) for c in lists])]
                _resolve(nodes, tets, points, pt_idx, tet_idx, tol, tet_index, barycentric, depth)
        return tet_index, barycentric, tet_index >= 0


def _resolve(nodes, tets, points, pt_idx, tet_idx, tol, tet_index, barycentric, depth) -> None:
    """Test the pairs; keep, per point, the containing element it is deepest inside."""
    worst, bary, ok = _test_pairs(nodes, tets, points, pt_idx, tet_idx, tol)
    if not ok.any():
        return
    pt_ok, tet_ok, worst_ok, bary_ok = pt_idx[ok], tet_idx[ok], worst[ok], bary[ok]
    order = np.lexsort((worst_ok, pt_ok))  # by point, then deepest (smallest worst) first
    pt_sorted = pt_ok[order]
    first = order[np.r_[True, pt_sorted[1:] != pt_sorted[:-1]]]
    better = worst_ok[first] < depth[pt_ok[first]]
    first = first[better]
    p = pt_ok[first]
    tet_index[p] = tet_ok[first]
    barycentric[p] = bary_ok[first]
    depth[p] = worst_ok[first]


def locate_points(
    nodes: np.ndarray,
    tets: np.ndarray,
    points: np.ndarray,
    tol: float | None = None,
    label: str = "point",
) -> tuple[np.ndarray, np.ndarray]:
    """Locate points in a tetrahedral mesh; raise if any lies outside the body.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int
    points : (k, 3) float, m
    tol : float, optional, m
        See :func:`locate_points_masked`.
    label : str
        How the points are named in the error message (e.g. ``"cable 'cable1' point"``).

    Returns
    -------
    tet_index : (k,) int64
        Containing element of each point.
    barycentric : (k, 4) float
        ``points = Σ_i β_i nodes[tets[tet_index, i]]``, ``Σ β_i = 1``.

    Raises
    ------
    InputError
        If a point lies outside the body by more than ``tol``; the message names the first
        such point's index and coordinates and how many points are outside.
    """
    tet_index, barycentric, inside = locate_points_masked(nodes, tets, points, tol)
    if not inside.all():
        outside = np.flatnonzero(~inside)
        i = int(outside[0])
        p = np.asarray(points, dtype=float).reshape(-1, 3)[i]
        lo = np.asarray(nodes).min(axis=0)
        hi = np.asarray(nodes).max(axis=0)
        raise InputError(
            f"{label} {i} at ({p[0]:.6g}, {p[1]:.6g}, {p[2]:.6g}) m is outside the body "
            f"({outside.size} of {inside.size} points outside; mesh bounding box "
            f"[{lo[0]:.4g}, {hi[0]:.4g}] x [{lo[1]:.4g}, {hi[1]:.4g}] x [{lo[2]:.4g}, {hi[2]:.4g}] m)"
        )
    return tet_index, barycentric


def points_inside(
    nodes: np.ndarray,
    tets: np.ndarray,
    points: np.ndarray,
    tol: float | None = None,
) -> np.ndarray:
    """Boolean mask of the points that lie inside the body (within ``tol``), for validation.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int
    points : (k, 3) float, m
    tol : float, optional, m

    Returns
    -------
    inside : (k,) bool
    """
    return locate_points_masked(nodes, tets, points, tol)[2]


# --------------------------------------------------------------------------------------
# attachment of points inside or outside the body (SOFA's BarycentricMapping rule)
# --------------------------------------------------------------------------------------


def point_triangle_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Euclidean distance from points to triangles, pair by pair.

    The closest point of triangle ``abc`` to ``p`` lies in one of seven Voronoi regions
    (three vertices, three edges, the interior); the region follows from the signs of the
    projections of ``p − a``, ``p − b``, ``p − c`` on the edges ``ab``, ``ac`` (Ericson,
    *Real-Time Collision Detection*, §5.1.5).

    Parameters
    ----------
    points, a, b, c : (k, 3) float, m

    Returns
    -------
    (k,) float, m
    """
    p = np.asarray(points, dtype=float)
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c

    def dot(u, v):
        return np.einsum("ij,ij->i", u, v)

    d1, d2 = dot(ab, ap), dot(ac, ap)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(invalid="ignore", divide="ignore"):
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        denom = va + vb + vc
        v_in, w_in = vb / denom, vc / denom
    # Regions in the order of the classification; the first that applies wins.
    regions = [
        (d1 <= 0) & (d2 <= 0),  # vertex a
        (d3 >= 0) & (d4 <= d3),  # vertex b
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),  # edge ab
        (d6 >= 0) & (d5 <= d6),  # vertex c
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),  # edge ac
        (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),  # edge bc
    ]
    closest = [
        a,
        b,
        a + t_ab[:, None] * ab,
        c,
        a + t_ac[:, None] * ac,
        b + t_bc[:, None] * (c - b),
    ]
    q = a + v_in[:, None] * ab + w_in[:, None] * ac  # interior
    taken = np.zeros(p.shape[0], dtype=bool)
    for mask, point in zip(regions, closest):
        use = mask & ~taken
        q[use] = point[use]
        taken |= use
    return np.linalg.norm(p - q, axis=1)


class AttachmentError(InputError):
    """A point lies farther outside the body than the attachment tolerance.

    Attributes
    ----------
    index : int
        Position of the first such point in the list given (plus the caller's offset).
    point : (3,) float, m
    distance : float, m
        Its distance to the body.
    tolerance : float, m
        The tolerance it exceeds.
    """

    def __init__(self, message: str, index: int, point: np.ndarray, distance: float, tolerance: float):
        super().__init__(message)
        self.index = index
        self.point = point
        self.distance = distance
        self.tolerance = tolerance


@dataclass(frozen=True)
class Attachment:
    """Points attached to a tetrahedral body (SOFA's ``BarycentricMapping`` rule).

    Attributes
    ----------
    tet_index : (k,) int64
        Element of each point: the one containing it, else the one whose centroid is
        nearest.
    barycentric : (k, 4) float
        ``points = Σ_i β_i nodes[tets[tet_index, i]]``, ``Σ_i β_i = 1``; extrapolated
        (some ``β_i < 0``) for points outside.
    distance : (k,) float, m
        Distance from each point to the body (0 for points inside, within the locate
        tolerance).
    inside : (k,) bool
    """

    tet_index: np.ndarray
    barycentric: np.ndarray
    distance: np.ndarray
    inside: np.ndarray

    @property
    def n_outside(self) -> int:
        """How many points lie outside the body."""
        return int((~self.inside).sum())


def _longest_edges(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    x = nodes[tets]
    edges = x[:, [1, 2, 3, 2, 3, 3]] - x[:, [0, 0, 0, 1, 1, 2]]
    return np.linalg.norm(edges, axis=2).max(axis=1)


def _format_length(value: float) -> str:
    return f"{value * 1e3:.3g} mm" if abs(value) < 0.1 else f"{value:.4g} m"


class _BodySurface:
    """The boundary triangles of a body, prepared for exact point-to-body distances."""

    def __init__(self, nodes: np.ndarray, tets: np.ndarray) -> None:
        from scipy.spatial import cKDTree

        self.faces = boundary_faces(tets, nodes.shape[0])
        self.nodes = nodes
        tri = nodes[self.faces]  # (F, 3, 3)
        self.centroids = tri.mean(axis=1)
        self.reach = float(np.linalg.norm(tri - self.centroids[:, None, :], axis=2).max())
        self.tree = cKDTree(self.centroids)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance of each point to the nearest boundary triangle, m (exact)."""
        k = min(_K_FACES, self.faces.shape[0])
        _, cand = self.tree.query(points, k=k)
        cand = np.asarray(cand).reshape(points.shape[0], k)
        best = self._pairs(points, np.repeat(np.arange(points.shape[0]), k), cand.ravel(), points.shape[0])
        # Any face closer than ``best`` has its centroid within best + reach of the point.
        lists = self.tree.query_ball_point(points, r=best + self.reach)
        counts = np.fromiter((len(c) for c in lists), dtype=np.int64, count=points.shape[0])
        idx = np.repeat(np.arange(points.shape[0]), counts)
        faces = np.concatenate([np.asarray(c, dtype=np.int64) for c in lists]) if counts.sum() else np.zeros(0, np.int64)
        return np.minimum(best, self._pairs(points, idx, faces, points.shape[0]))

    def _pairs(self, points, pt_idx, face_idx, k) -> np.ndarray:
        out = np.full(k, np.inf)
        if pt_idx.size == 0:
            return out
        f = self.faces[face_idx]
        d = point_triangle_distance(points[pt_idx], self.nodes[f[:, 0]], self.nodes[f[:, 1]], self.nodes[f[:, 2]])
        np.minimum.at(out, pt_idx, d)
        return out


def _nearest_centroid(locator: "MeshLocator", points: np.ndarray) -> np.ndarray:
    """SOFA's choice for points outside every element: the nearest centroid (squared
    distance), the lowest element index on an exact tie."""
    k = min(_K_CENTROID, locator.tets.shape[0])
    _, cand = locator.tree.query(points, k=k)
    cand = np.asarray(cand).reshape(points.shape[0], k)
    d2 = ((locator.centroids[cand] - points[:, None, :]) ** 2).sum(axis=2)
    best = d2.min(axis=1, keepdims=True)
    tied = np.where(d2 == best, cand, np.iinfo(np.int64).max)
    return tied.min(axis=1)


def attach_points(
    nodes: np.ndarray,
    tets: np.ndarray,
    points: np.ndarray,
    *,
    tolerance: float | None = None,
    label: str = "point",
    locator: "MeshLocator | None" = None,
    index_offset: int = 0,
) -> Attachment:
    """Attach points to a body as SOFA's ``BarycentricMapping`` does (module docstring).

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int
    points : (k, 3) float, m
    tolerance : float, optional, m
        Largest distance to the body of an attached point. Default: ``ATTACH_EDGE_FACTOR``
        times the longest edge of the element the point attaches to.
    label : str
        How the points are named in the error message (``"cable 'cable1' point"``).
    locator : MeshLocator, optional
        A prepared locator of the same mesh.
    index_offset : int
        Added to a point's position in ``points`` where the error names it (a cable's
        attached points start at 1 when its pulling point is fixed).

    Returns
    -------
    Attachment

    Raises
    ------
    AttachmentError
        A point farther from the body than the tolerance; the message names the point's
        index, coordinates, distance and the tolerance.
    """
    loc = locator if locator is not None else MeshLocator(nodes, tets)
    pts = np.asarray(points, dtype=float)
    if pts.ndim == 1 and pts.size == 3:
        pts = pts[None, :]
    tet_index, bary, inside = loc.locate_masked(pts)
    distance = np.zeros(pts.shape[0])
    out = np.flatnonzero(~inside)
    if out.size:
        chosen = _nearest_centroid(loc, pts[out])
        _, b_out, _ = _test_pairs(loc.nodes, loc.tets, pts, out, chosen, np.inf)
        tet_index[out] = chosen
        bary[out] = b_out
        distance[out] = loc.surface().distance(pts[out])
        if tolerance is None:
            limit = ATTACH_EDGE_FACTOR * _longest_edges(loc.nodes, loc.tets[chosen])
            how = f"{ATTACH_EDGE_FACTOR:g} × the longest edge of its nearest element; set mesh.attach_tolerance to change it"
        else:
            limit = np.full(out.size, float(tolerance))
            how = "mesh.attach_tolerance"
        far = np.flatnonzero(distance[out] > limit)
        if far.size:
            j = int(far[0])
            i = int(out[j])
            p = pts[i]
            raise AttachmentError(
                f"{label} {i + index_offset} at ({p[0]:.6g}, {p[1]:.6g}, {p[2]:.6g}) m is "
                f"{_format_length(distance[i])} outside the body, beyond the attachment tolerance "
                f"{_format_length(limit[j])} ({how}); {far.size} of {pts.shape[0]} points are that far out",
                i + index_offset, p.copy(), float(distance[i]), float(limit[j]),
            )
    return Attachment(tet_index, bary, distance, inside)
