"""Checks and statistics of a P1 tetrahedral mesh (method.md §1).

Every mesh, whatever its source (the trunk generator, an imported file, a tetrahedralised
surface), goes through :func:`check_mesh` before the later stages see it:

- indices in range, four distinct nodes per element, finite coordinates;
- signed volumes ``V = det[x1 − x0, x2 − x0, x3 − x0] / 6`` positive (§1): negative elements
  are re-oriented by swapping their last two nodes, or refused;
- no degenerate element (volume negligible against the element's own edge lengths);
- every node used by some element (an unused node would be a zero row of ``K``);
- conforming: no face shared by more than two elements;
- one connected body, elements connected through shared faces (a body in several pieces has
  rigid-body modes that the fixed nodes of one piece do not remove).

Statistics: dihedral angles, radius ratio ``3 r_in / r_out`` (1 for the regular
tetrahedron, 0 for a flat one), edge lengths, total volume, counts.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

# Tolerances ------------------------------------------------------------------------------
#: An element is degenerate when its normalised volume 6√2·|V| / l_rms³ (1 for the regular
#: tetrahedron) is below this: such an element makes the stiffness matrix numerically
#: singular long before it is exactly flat, and no mesher produces one on purpose.
DEGENERATE_NORMALISED_VOLUME: float = 1e-6
#: A sliver is an element whose smallest dihedral angle is below this, deg: nearly flat across
#: a pair of opposite edges, it is stiff and ill-conditioned, and it stiffens the model
#: locally. The trunk generator's elements have 26° and more, the box's 45°, Netgen's
#: 10–20°; TetGen and failed optimisation passes leave 1–3°.
SLIVER_DIHEDRAL_DEG: float = 5.0
#: Bodies outside this extent, m, most likely have the wrong length unit (a mesh in mm read
#: with scale 1 is a thousand times too long): soft robots measure millimetres to metres.
PLAUSIBLE_BODY_EXTENT_M: tuple[float, float] = (1e-3, 5.0)
#: Elements measured per vectorised batch (bounds the temporaries to a few hundred MB).
_QUALITY_CHUNK: int = 500_000

# Local node pairs of the six edges, and the node triples of the four faces (face i is
# opposite node i).
_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
_FACES = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (faster than ``np.cross`` on large stacks)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _norm(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...i,...i->...", a, a))


def signed_volumes(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed element volumes ``det[x1 − x0, x2 − x0, x3 − x0] / 6``.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int

    Returns
    -------
    volumes : (E,) float, m³
        Positive for positively oriented elements.
    """
    x0 = nodes[tets[:, 0]]
    return _signed_volumes_x(nodes[tets[:, 1]] - x0, nodes[tets[:, 2]] - x0, nodes[tets[:, 3]] - x0)


def _signed_volumes_x(e1: np.ndarray, e2: np.ndarray, e3: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", e1, _cross(e2, e3)) / 6.0


def _edge_lengths(x: np.ndarray) -> np.ndarray:
    """(E, 6) edge lengths from the (E, 4, 3) element coordinates."""
    return np.stack([_norm(x[:, j] - x[:, i]) for i, j in _EDGES], axis=1)


def element_quality(nodes: np.ndarray, tets: np.ndarray) -> dict[str, np.ndarray]:
    """Per-element shape measures of positively or negatively oriented tetrahedra.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int

    Returns
    -------
    dict with
        ``volume`` (E,) m³ (signed); ``min_dihedral_deg``, ``max_dihedral_deg`` (E,) deg;
        ``radius_ratio`` (E,) ``3 r_in / r_out``, dimensionless in [0, 1];
        ``edge_min``, ``edge_max`` (E,) m.
    """
    parts = [
        _element_quality(nodes, tets[s : s + _QUALITY_CHUNK])
        for s in range(0, tets.shape[0], _QUALITY_CHUNK)
    ]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _element_quality(nodes: np.ndarray, tets: np.ndarray) -> dict[str, np.ndarray]:
    x = nodes[tets]  # (E, 4, 3)
    e1 = x[:, 1] - x[:, 0]
    e2 = x[:, 2] - x[:, 0]
    e3 = x[:, 3] - x[:, 0]
    vol = _signed_volumes_x(e1, e2, e3)
    # Face normals (area-weighted), oriented outward: face i is opposite node i.
    a = x[:, _FACES[:, 0]]
    n = _cross(x[:, _FACES[:, 1]] - a, x[:, _FACES[:, 2]] - a)  # (E, 4, 3)
    side = np.einsum("eij,eij->ei", n, x - a)  # > 0 when n points towards node i
    n *= -np.sign(side)[:, :, None]
    areas = 0.5 * _norm(n)  # (E, 4)
    with np.errstate(invalid="ignore", divide="ignore"):
        un = n / (2.0 * areas[:, :, None])
        # The edge (i, j) is shared by the faces opposite the two other nodes k, l; the
        # interior dihedral angle there is π minus the angle between their outward normals.
        k = np.array([2, 1, 1, 0, 0, 0])
        l_ = np.array([3, 3, 2, 3, 2, 1])
        cosang = np.einsum("eij,eij->ei", un[:, k], un[:, l_])
        # Extreme angles come from extreme cosines: take arccos of two columns only.
        min_dihedral = np.degrees(np.pi - np.arccos(np.clip(cosang.min(axis=1), -1.0, 1.0)))
        max_dihedral = np.degrees(np.pi - np.arccos(np.clip(cosang.max(axis=1), -1.0, 1.0)))
        # In-radius r = 3|V| / Σ A; circumradius from |a²(b×c) + b²(c×a) + c²(a×b)| / (12|V|).
        r_in = 3.0 * np.abs(vol) / areas.sum(axis=1)
        num = (
            np.einsum("ij,ij->i", e1, e1)[:, None] * _cross(e2, e3)
            + np.einsum("ij,ij->i", e2, e2)[:, None] * _cross(e3, e1)
            + np.einsum("ij,ij->i", e3, e3)[:, None] * _cross(e1, e2)
        )
        r_out = _norm(num) / (12.0 * np.abs(vol))
        ratio = np.nan_to_num(3.0 * r_in / r_out, nan=0.0, posinf=0.0)
    lengths = _edge_lengths(x)
    return {
        "volume": vol,
        "min_dihedral_deg": np.nan_to_num(min_dihedral, nan=0.0),
        "max_dihedral_deg": np.nan_to_num(max_dihedral, nan=180.0),
        "radius_ratio": ratio,
        "edge_min": lengths.min(axis=1),
        "edge_max": lengths.max(axis=1),
    }


def face_keys(tets: np.ndarray, n_nodes: int) -> np.ndarray:
    """One integer key per element face, equal for the two elements that share a face.

    Parameters
    ----------
    tets : (E, 4) int
    n_nodes : int

    Returns
    -------
    keys : (E, 4) int64 or (E, 4, 3) int64
        Sorted node triples encoded as ``a·N² + b·N + c`` when that fits in int64, else the
        sorted triples themselves.
    """
    tri = np.sort(tets[:, _FACES], axis=2).astype(np.int64)  # (E, 4, 3)
    if n_nodes < 2_000_000:  # N³ < 2^63
        return (tri[..., 0] * n_nodes + tri[..., 1]) * n_nodes + tri[..., 2]
    return tri


def boundary_faces(tets: np.ndarray, n_nodes: int) -> np.ndarray:
    """Faces that belong to exactly one element, oriented with outward normals.

    Parameters
    ----------
    tets : (E, 4) int
        Positively oriented elements.
    n_nodes : int

    Returns
    -------
    faces : (F, 3) int64
        Node triples, counter-clockwise seen from outside.
    """
    keys = face_keys(tets, n_nodes).reshape(tets.shape[0] * 4, -1)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    once = counts[inverse.ravel()] == 1
    # For a positive tet (0,1,2,3) the outward faces are (1,2,3), (0,3,2), (0,1,3), (0,2,1).
    outward = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    faces = tets[:, outward].reshape(-1, 3)
    return faces[once].astype(np.int64)


def _face_adjacency(tets: np.ndarray, n_nodes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs of elements sharing a face, and the multiplicity of every face."""
    e = tets.shape[0]
    keys = face_keys(tets, n_nodes).reshape(e * 4, -1)
    if keys.shape[1] == 1:
        keys = keys.ravel()
        order = np.argsort(keys, kind="stable")
        sk = keys[order]
        new = np.r_[True, sk[1:] != sk[:-1]]
    else:
        order = np.lexsort(keys.T[::-1])
        sk = keys[order]
        new = np.r_[True, np.any(sk[1:] != sk[:-1], axis=1)]
    group = np.cumsum(new) - 1
    counts = np.bincount(group)
    owner = order // 4
    # Consecutive entries of the same group are elements sharing that face.
    same = ~new[1:]
    a = owner[:-1][same]
    b = owner[1:][same]
    return a, b, counts


def drop_unused_nodes(nodes: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Remove nodes that no element uses and renumber the elements.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int

    Returns
    -------
    nodes : (N', 3) float, m
    tets : (E, 4) int64
    kept : (N',) int64
        Old index of each kept node.
    """
    used = np.zeros(nodes.shape[0], dtype=bool)
    used[tets.ravel()] = True
    kept = np.flatnonzero(used).astype(np.int64)
    new_index = np.full(nodes.shape[0], -1, dtype=np.int64)
    new_index[kept] = np.arange(kept.size)
    return nodes[kept], new_index[tets], kept


def check_mesh(
    nodes: np.ndarray,
    tets: np.ndarray,
    reorient: bool = True,
    where: str = "mesh",
) -> tuple[np.ndarray, dict[str, float]]:
    """Validate a tetrahedral mesh, fix the orientation of its elements, and measure it.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int
    reorient : bool
        Swap the last two nodes of negatively oriented elements (True) or refuse them.
    where : str
        Where the mesh came from (a file path, ``"trunk"``), for the error messages.

    Returns
    -------
    tets : (E, 4) int64
        Every signed volume > 0 (method.md §1).
    quality : dict of str -> float
        ``n_nodes``, ``n_tets``, ``n_reoriented``, ``n_boundary_faces``, ``volume_m3``,
        ``min_dihedral_deg``, ``max_dihedral_deg``, ``min_radius_ratio``,
        ``mean_radius_ratio``, ``min_edge_m``, ``max_edge_m``.

    Raises
    ------
    InputError
        Bad shapes or indices, repeated nodes in an element, non-finite coordinates,
        negative elements with ``reorient=False``, a degenerate element, unused nodes, a face
        shared by more than two elements, or a body in several pieces; the message names
        the first offending element or node, and the component count and sizes.
    """
    nodes = np.asarray(nodes, dtype=float)
    tets = np.asarray(tets)
    if nodes.ndim != 2 or nodes.shape[1] != 3 or nodes.shape[0] < 4:
        raise InputError(f"{where}: nodes must have shape (N, 3) with N >= 4, got {nodes.shape}")
    if tets.ndim != 2 or tets.shape[1] != 4 or tets.shape[0] < 1:
        raise InputError(f"{where}: tetrahedra must have shape (E, 4) with E >= 1, got {tets.shape}")
    if not np.issubdtype(tets.dtype, np.integer):
        raise InputError(f"{where}: tetrahedra must be integer node indices, got {tets.dtype}")
    tets = tets.astype(np.int64, copy=True)
    n_nodes = nodes.shape[0]
    if not np.isfinite(nodes).all():
        bad = int(np.flatnonzero(~np.isfinite(nodes).all(axis=1))[0])
        raise InputError(f"{where}: node {bad} has non-finite coordinates {nodes[bad].tolist()}")
    if tets.min() < 0 or tets.max() >= n_nodes:
        bad = int(np.flatnonzero((tets < 0).any(axis=1) | (tets >= n_nodes).any(axis=1))[0])
        raise InputError(
            f"{where}: element {bad} {tets[bad].tolist()} indexes a node outside 0..{n_nodes - 1}"
        )
    st = np.sort(tets, axis=1)
    rep = np.flatnonzero((st[:, 1:] == st[:, :-1]).any(axis=1))
    if rep.size:
        raise InputError(
            f"{where}: element {int(rep[0])} {tets[rep[0]].tolist()} repeats a node "
            f"({rep.size} such elements)"
        )

    vol = signed_volumes(nodes, tets)
    lengths = _edge_lengths(nodes[tets])
    l_rms = np.sqrt(np.mean(lengths**2, axis=1))
    normalised = 6.0 * np.sqrt(2.0) * np.abs(vol) / l_rms**3
    degenerate = np.flatnonzero(~(normalised >= DEGENERATE_NORMALISED_VOLUME))
    if degenerate.size:
        i = int(degenerate[0])
        raise InputError(
            f"{where}: element {i} (nodes {tets[i].tolist()}) is degenerate: volume "
            f"{vol[i]:.3e} m³ with rms edge {l_rms[i]:.3e} m, normalised volume "
            f"{normalised[i]:.2e} < {DEGENERATE_NORMALISED_VOLUME:g} "
            f"({degenerate.size} degenerate elements)"
        )
    negative = np.flatnonzero(vol < 0)
    if negative.size:
        if not reorient:
            raise InputError(
                f"{where}: {negative.size} of {tets.shape[0]} elements are negatively oriented "
                f"(first: element {int(negative[0])}, volume {vol[negative[0]]:.3e} m³) and "
                f"re-orientation is off"
            )
        tets[negative[:, None], [2, 3]] = tets[negative[:, None], [3, 2]]
        vol[negative] = -vol[negative]

    used = np.zeros(n_nodes, dtype=bool)
    used[tets.ravel()] = True
    unused = np.flatnonzero(~used)
    if unused.size:
        raise InputError(
            f"{where}: {unused.size} of {n_nodes} nodes belong to no element (first: node "
            f"{int(unused[0])} at {nodes[unused[0]].tolist()}); drop them first"
        )

    a, b, counts = _face_adjacency(tets, n_nodes)
    if counts.max() > 2:
        raise InputError(
            f"{where}: {int((counts > 2).sum())} faces are shared by more than two elements "
            f"(up to {int(counts.max())}): the mesh is not conforming"
        )
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    e = tets.shape[0]
    graph = sp.coo_matrix((np.ones(a.size), (a, b)), shape=(e, e))
    n_comp, labels = connected_components(graph, directed=False)
    if n_comp > 1:
        sizes = np.sort(np.bincount(labels))[::-1]
        shown = ", ".join(str(int(s)) for s in sizes[:5]) + (", ..." if n_comp > 5 else "")
        raise InputError(
            f"{where}: the mesh is {n_comp} separate bodies (elements per body: {shown}); "
            f"elements must connect through shared faces into one body"
        )

    q = element_quality(nodes, tets)
    quality = {
        "n_nodes": float(n_nodes),
        "n_tets": float(e),
        "n_reoriented": float(negative.size),
        "n_boundary_faces": float(int((counts == 1).sum())),
        "volume_m3": float(vol.sum()),
        "min_dihedral_deg": float(q["min_dihedral_deg"].min()),
        "max_dihedral_deg": float(q["max_dihedral_deg"].max()),
        "min_radius_ratio": float(q["radius_ratio"].min()),
        "mean_radius_ratio": float(q["radius_ratio"].mean()),
        "min_edge_m": float(q["edge_min"].min()),
        "max_edge_m": float(q["edge_max"].max()),
    }
    return tets, quality


def slivers(nodes: np.ndarray, tets: np.ndarray, threshold_deg: float = SLIVER_DIHEDRAL_DEG) -> tuple[np.ndarray, np.ndarray]:
    """Elements whose smallest dihedral angle is below ``threshold_deg``.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int
    threshold_deg : float, deg

    Returns
    -------
    index : (S,) int64
        The slivers, the worst first.
    min_dihedral_deg : (S,) float, deg
        Their smallest dihedral angles.
    """
    angle = element_quality(nodes, tets)["min_dihedral_deg"]
    index = np.flatnonzero(angle < threshold_deg)
    order = np.argsort(angle[index], kind="stable")
    return index[order].astype(np.int64), angle[index[order]]


def implausible_extent(nodes: np.ndarray) -> float | None:
    """The body's largest extent, m, when it lies outside :data:`PLAUSIBLE_BODY_EXTENT_M`
    (likely a wrong length unit), else None."""
    extent = float(np.ptp(np.asarray(nodes, dtype=float), axis=0).max())
    lo, hi = PLAUSIBLE_BODY_EXTENT_M
    return extent if not lo <= extent <= hi else None
