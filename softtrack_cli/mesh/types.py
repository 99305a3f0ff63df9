"""Domain objects of stage ``mesh`` (method.md §1)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .quadratic import MidEdgeNodes


@dataclass(frozen=True)
class Cable:
    """One actuation cable, as in SoftRobots' ``CableConstraint``.

    Attributes
    ----------
    name : str
    points : (k+1, 3) float, m
        ``points[0]`` is the pulling point; ``points[1:]`` are attached to the body by
        barycentric coordinates in their tetrahedron (the one containing them, or for a
        point outside the nearest one, as SOFA's ``BarycentricMapping`` does).
    has_pull_point : bool
        SoftRobots' ``hasPullPoint``: ``points[0]`` is fixed in space, where the motor is
        (True, the default), or is itself attached to the body (False).
    """

    name: str
    points: np.ndarray
    has_pull_point: bool = True


@dataclass(frozen=True)
class Marker:
    """An output marker attached to the body by barycentric coordinates.

    Attributes
    ----------
    name : str
    point : (3,) float, m
    """

    name: str
    point: np.ndarray


@dataclass(frozen=True)
class BodyMesh:
    """A P1 tetrahedral body with everything geometric the later stages need.

    Attributes
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int64
        Positively oriented (every signed volume > 0).
    fixed_nodes : (k,) int64
        Sorted, unique indices of Dirichlet nodes (k >= 1).
    cables : tuple of Cable
    markers : tuple of Marker
    quality : dict of str -> float
        Mesh statistics (``min_dihedral_deg``, ``max_dihedral_deg``, ``min_radius_ratio``,
        ``mean_radius_ratio``, ``volume_m3``, ...).
    source : str
        ``"trunk"``, ``"import"`` or ``"surface"``.
    attach_tolerance : float or None, m
        Largest distance outside the body of an attached cable point or marker; None for
        the default of :func:`.locate.attach_points` (one element edge).
    mid_edge : MidEdgeNodes or None
        The mid-edge nodes of quadratic (P2) elements (:mod:`.quadratic`); None: straight
        midpoints, made by ``assemble`` when it needs them.
    """

    nodes: np.ndarray
    tets: np.ndarray
    fixed_nodes: np.ndarray
    cables: tuple[Cable, ...]
    markers: tuple[Marker, ...]
    quality: dict[str, float] = field(default_factory=dict)
    source: str = "trunk"
    attach_tolerance: float | None = None
    mid_edge: MidEdgeNodes | None = None
