"""Parametric tapered trunk: the paper's robot (method.md §1, the paper's Section VI-A).

Geometry: a solid frustum along +z, base (fixed) at ``z = 0``, tip at ``z = length``,
diameter tapering linearly from ``base_diameter`` to ``tip_diameter``. Cables run parallel to
the surface (they follow the taper) at ``cable_radius_fraction`` of the local radius, in the
directions ``cable_angles_deg`` (0°, 90°, 180°, 270°: +x, +y, −x, −y), from the base to
``cable_length_fraction`` of the length. As in SOFA's usual modelling, a cable is a polyline
of points attached inside the solid (no channel is carved): its pulling point (fixed, where
the motor is) lies on the cable line just below the base, at ``z = −cable_pull_offset``, and
its other points sit one per axial layer from the base up to the cable's end.

Mesh (structured, vectorised): every axial layer is the same triangulated disk, scaled to the
local radius. The disk has a centre node and ``n_radial`` concentric rings; ring ``j`` carries
``n_sectors · j`` equally spaced nodes, which keeps the triangles close to equilateral (with
``n_sectors = 6``). Neighbouring rings are zipped together by angle. Each triangle extruded
between two layers is a prism, split into three tetrahedra by the rule "every quadrilateral
face is cut by the diagonal through its lowest-numbered node": two prisms sharing a face cut
it the same way, so the mesh is conforming.

Resolution: explicit divisions ``n_radial`` (rings), ``n_sectors`` (nodes on the first ring)
and ``n_axial`` (layers − 1). The default (3, 6, 41) gives 1554 nodes and 6642 tetrahedra
(the paper's mesh: 1557 nodes). :meth:`TrunkParams.refined` scales ``n_radial`` and
``n_axial`` by one factor: the node count grows as its cube (factor 4.4: about 98k nodes).

Nodes per layer: ``1 + n_sectors · n_radial (n_radial + 1) / 2``; nodes:
``(n_axial + 1)`` times that; tetrahedra: ``3 · n_axial · n_sectors · n_radial²``.

Quadratic elements: the generator knows its exact lateral surface (:class:`Frustum`), so the
mid-edge nodes of the edges on it are placed on the frustum, not on the chords
(:mod:`.quadratic`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from ..errors import ParameterError
from .types import BodyMesh

#: Axial grading choices: ``"taper"`` spaces the layers in proportion to the local radius
#: (elements of one shape from base to tip), ``"uniform"`` spaces them evenly.
AXIAL_GRADINGS = ("taper", "uniform")


@dataclass(frozen=True)
class TrunkParams:
    """Parameters of the tapered trunk.

    Attributes
    ----------
    length : float, m
        Length along +z (paper: 0.18).
    base_diameter, tip_diameter : float, m
        Diameters at ``z = 0`` and ``z = length`` (paper: 0.025 and 0.010).
    n_radial : int
        Concentric rings of a cross-section (elements across the radius), >= 1.
    n_sectors : int
        Nodes on the innermost ring; ring ``j`` has ``n_sectors · j`` nodes, >= 3.
    n_axial : int
        Element layers along the length, >= 1.
    axial_grading : {"taper", "uniform"}
        ``"taper"``: layer spacing proportional to the local radius (layers at radii in
        geometric progression); ``"uniform"``: equal spacing.
    cable_angles_deg : tuple of float, deg
        Angular position of each cable about +z, from +x towards +y.
    cable_radius_fraction : float
        Distance of the cables from the axis as a fraction of the local radius, in (0, 1).
    cable_length_fraction : float
        Where the cables end, as a fraction of the length, in (0, 1].
    cable_pull_offset : float, m
        Depth of the pulling points below the base plane, > 0.
    """

    length: float = 0.18
    base_diameter: float = 0.025
    tip_diameter: float = 0.010
    n_radial: int = 3
    n_sectors: int = 6
    n_axial: int = 41
    axial_grading: str = "taper"
    cable_angles_deg: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0)
    cable_radius_fraction: float = 0.75
    cable_length_fraction: float = 0.95
    cable_pull_offset: float = 0.002

    def __post_init__(self) -> None:
        def bad(name: str, msg: str) -> ParameterError:
            return ParameterError(name, f"{msg}, got {getattr(self, name)!r}")

        for name in ("length", "base_diameter", "tip_diameter", "cable_pull_offset"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise bad(name, "must be a positive finite length in m")
        for name, lo in (("n_radial", 1), ("n_sectors", 3), ("n_axial", 1)):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= lo):
                raise bad(name, f"must be an integer >= {lo}")
        if self.axial_grading not in AXIAL_GRADINGS:
            raise bad("axial_grading", f"must be one of {AXIAL_GRADINGS}")
        if not 0.0 < self.cable_radius_fraction < 1.0:
            raise bad("cable_radius_fraction", "must lie in (0, 1)")
        if not 0.0 < self.cable_length_fraction <= 1.0:
            raise bad("cable_length_fraction", "must lie in (0, 1]")
        if len(self.cable_angles_deg) < 1:
            raise bad("cable_angles_deg", "must name at least one cable")

    def refined(self, factor: float) -> "TrunkParams":
        """The same trunk with ``n_radial`` and ``n_axial`` scaled by ``factor`` (rounded).

        Parameters
        ----------
        factor : float
            > 0; the node count scales roughly as ``factor³``.
        """
        if not factor > 0:
            raise ParameterError("factor", f"must be > 0, got {factor!r}")
        return replace(
            self,
            n_radial=max(1, int(round(self.n_radial * factor))),
            n_axial=max(1, int(round(self.n_axial * factor))),
        )

    @property
    def n_nodes(self) -> int:
        """Number of mesh nodes these parameters give."""
        return (self.n_axial + 1) * (1 + self.n_sectors * self.n_radial * (self.n_radial + 1) // 2)

    @property
    def n_tets(self) -> int:
        """Number of tetrahedra these parameters give."""
        return 3 * self.n_axial * self.n_sectors * self.n_radial**2

    def radius_at(self, z: np.ndarray | float) -> np.ndarray:
        """Outer radius ``R(z) = R0 + (R1 − R0) z / L`` (m), linear also outside [0, L]."""
        r0 = 0.5 * self.base_diameter
        r1 = 0.5 * self.tip_diameter
        return r0 + (r1 - r0) * np.asarray(z, dtype=float) / self.length


@dataclass(frozen=True)
class Frustum:
    """The trunk's lateral surface ``r = R(z)``, ``0 ≤ z ≤ length`` (a :class:`.quadratic.Surface`).

    Attributes
    ----------
    params : TrunkParams
    """

    params: TrunkParams

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Radial distance ``|r − R(z)|`` (m) of points (k, 3) to the surface; ``inf`` beyond
        the ends (the end discs are flat)."""
        p = np.asarray(points, dtype=float)
        z = p[:, 2]
        d = np.abs(np.hypot(p[:, 0], p[:, 1]) - self.params.radius_at(z))
        tol = 1e-12 * self.params.length
        return np.where((z >= -tol) & (z <= self.params.length + tol), d, np.inf)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Points (k, 3) moved radially onto the surface at their own height, m."""
        p = np.array(points, dtype=float)
        r = np.hypot(p[:, 0], p[:, 1])
        if np.any(r <= 0):
            raise ValueError("a point on the trunk's axis has no radial projection onto its surface")
        p[:, :2] *= (self.params.radius_at(p[:, 2]) / r)[:, None]
        return p


def _disk(n_radial: int, n_sectors: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangulated unit disk: centre node and rings of ``n_sectors · j`` nodes.

    Returns
    -------
    rho : (P,) float
        Radial position of each node as a fraction of the radius.
    theta : (P,) float, rad
    triangles : (n_sectors · n_radial², 3) int64
    """
    rho = [np.zeros(1)]
    theta = [np.zeros(1)]
    tris = []
    start_prev = 0
    for j in range(1, n_radial + 1):
        n_out = n_sectors * j
        start = 1 + n_sectors * j * (j - 1) // 2
        k = np.arange(n_out)
        rho.append(np.full(n_out, j / n_radial))
        theta.append(2.0 * np.pi * k / n_out)
        outer = start + k
        outer_next = start + (k + 1) % n_out
        if j == 1:
            tris.append(np.column_stack([np.zeros(n_out, dtype=np.int64), outer, outer_next]))
        else:
            # Zip ring j-1 (n_in nodes) to ring j by the angles of the edge midpoints: each
            # edge of one ring gets as apex the node of the other ring reached at that angle.
            # The midpoint angles of the two rings never coincide.
            n_in = n_sectors * (j - 1)
            i = np.arange(n_in)
            mid_in = (i + 0.5) / n_in
            mid_out = (k + 0.5) / n_out
            apex_in = np.searchsorted(mid_in, mid_out) % n_in
            apex_out = np.searchsorted(mid_out, mid_in) % n_out
            tris.append(np.column_stack([outer, outer_next, start_prev + apex_in]))
            tris.append(
                np.column_stack([start_prev + i, start_prev + (i + 1) % n_in, start + apex_out])
            )
        start_prev = start
    return np.concatenate(rho), np.concatenate(theta), np.concatenate(tris).astype(np.int64)


def layer_heights(params: TrunkParams) -> np.ndarray:
    """Axial positions of the ``n_axial + 1`` layers (m), from 0 to ``length``.

    With ``axial_grading = "taper"`` the local radius at the layers is in geometric
    progression, ``R_l = R0 (R1/R0)^(l/n_axial)``, so the spacing is proportional to the local
    radius and every layer of elements has the same shape.
    """
    l = np.arange(params.n_axial + 1) / params.n_axial
    r0 = 0.5 * params.base_diameter
    r1 = 0.5 * params.tip_diameter
    if params.axial_grading == "uniform" or np.isclose(r0, r1, rtol=1e-9):
        z = params.length * l
    else:
        radii = r0 * (r1 / r0) ** l
        z = params.length * (r0 - radii) / (r0 - r1)
    z[0], z[-1] = 0.0, params.length
    return z


def trunk_geometry(params: TrunkParams) -> tuple[np.ndarray, np.ndarray, int]:
    """Nodes and (not yet oriented) tetrahedra of the trunk.

    Returns
    -------
    nodes : (N, 3) float, m
        Layer by layer from the base; in each layer the centre node first, then the rings.
    tets : (E, 4) int64
    nodes_per_layer : int
        The base layer (fixed nodes) is ``nodes[:nodes_per_layer]``.
    """
    rho, theta, tris = _disk(params.n_radial, params.n_sectors)
    npl = rho.size
    z = layer_heights(params)
    radius = params.radius_at(z)  # (L+1,)
    r = rho[None, :] * radius[:, None]  # (L+1, P)
    nodes = np.stack(
        [r * np.cos(theta)[None, :], r * np.sin(theta)[None, :], np.broadcast_to(z[:, None], r.shape)],
        axis=-1,
    ).reshape(-1, 3)
    # Prism split: with local indices a < b < c, the quadrilateral diagonals through the
    # lowest-numbered node are a-b', a-c', b-c', which gives (a,b,c,c'), (a,b,b',c'),
    # (a,a',b',c').
    t = np.sort(tris, axis=1)
    off = (np.arange(params.n_axial, dtype=np.int64) * npl)[:, None, None]  # (L, 1, 1)
    a, b, c = (t[None, :, i] + off[..., 0] for i in range(3))  # each (L, T)
    a2, b2, c2 = a + npl, b + npl, c + npl
    tets = np.stack(
        [
            np.stack([a, b, c, c2], axis=-1),
            np.stack([a, b, b2, c2], axis=-1),
            np.stack([a, a2, b2, c2], axis=-1),
        ],
        axis=2,
    ).reshape(-1, 4)
    return nodes, tets, npl


def trunk_cable_points(params: TrunkParams) -> list[tuple[str, np.ndarray]]:
    """Cable polylines: pulling point below the base, then one point per layer.

    Returns
    -------
    cables : list of (name, (k+1, 3) float array, m)
        Named ``cable1``, ``cable2``, ... in the order of ``cable_angles_deg``. Point 0 is the
        pulling point at ``z = −cable_pull_offset``; the others are at the layer heights from
        the base up to ``cable_length_fraction · length``, where the last point is placed.
    """
    z_layers = layer_heights(params)
    z_end = params.cable_length_fraction * params.length
    # A layer within 1e-9 of the length scale of the end is the end itself.
    gap = 1e-9 * params.length
    z_body = z_layers[z_layers < z_end - gap]
    z = np.concatenate([[-params.cable_pull_offset], z_body, [z_end]])
    radius = params.cable_radius_fraction * params.radius_at(z)
    cables = []
    for i, ang in enumerate(params.cable_angles_deg):
        phi = np.radians(ang)
        pts = np.column_stack([radius * np.cos(phi), radius * np.sin(phi), z])
        cables.append((f"cable{i + 1}", pts))
    return cables


def trunk_mesh(
    params: TrunkParams | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> BodyMesh:
    """Mesh the tapered trunk, with its fixed base, cables and tip marker (method.md §1).

    Parameters
    ----------
    params : TrunkParams, optional
        Default: the paper's trunk at about its resolution (1554 nodes).
    progress : callable (message, fraction), optional

    Returns
    -------
    BodyMesh
        ``fixed_nodes``: the base layer ``z = 0``; cables ``cable1…`` (see
        :func:`trunk_cable_points`); marker ``tip`` at ``(0, 0, length)``; ``source="trunk"``;
        ``mid_edge``: the mid-edge nodes, on the frustum where their edge is.
    """
    from .select import IndexSelector, build_body_mesh

    params = params or TrunkParams()
    if progress:
        progress("trunk: nodes and elements", 0.0)
    nodes, tets, npl = trunk_geometry(params)
    if progress:
        progress("trunk: checks and attachments", 0.5)
    body = build_body_mesh(
        nodes,
        tets,
        fixed=[IndexSelector(np.arange(npl), name="base")],
        cables=trunk_cable_points(params),
        markers=[("tip", np.array([0.0, 0.0, params.length]))],
        source="trunk",
        where="trunk",
    )
    from .quadratic import mid_edge_nodes

    body = replace(body, mid_edge=mid_edge_nodes(body.nodes, body.tets, body.fixed_nodes, surface=Frustum(params)))
    if progress:
        progress("trunk: done", 1.0)
    return body
