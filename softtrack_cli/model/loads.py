"""External loads on the plant: load matrices, force directions, pushes (method.md §8).

An external force ``f = L_f F`` (``L_f`` (n, 3), ``F`` (3,) N) enters a plant exactly like
``Hᵀu``, as extra input columns ``[H; (L_f B_F)ᵀ]``. ``L_f`` is the work-conjugate of a
marker's displacement (:func:`point_load`) or a force spread over the free nodes near a
point (:func:`region_load`). ``B_F`` (3, q) is an orthonormal basis of the force directions
the plant will be pushed along (:func:`force_directions`; all three by default): a force
``F = B_F c`` in that span enters as ``c = B_Fᵀ F`` (:func:`force_coordinates`), so a run
whose pushes all share one direction needs one load column, not three (the same nodal
forces ``L_f F``). A :class:`Push` is such a force held over a time window.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..fem.types import MechanicalModel

#: A force lies in a plant's force directions when its part outside their span is at most
#: this fraction of its norm: rounding of ``B_F B_Fᵀ F`` is ~1e-16, and any real component
#: outside the span (one the plant would silently drop) is far larger.
FORCE_SPAN_RTOL = 1e-12


def finite_vector(value, m: int, name: str) -> np.ndarray:
    """``value`` as a finite (m,) float vector (a scalar is repeated), or InputError naming ``name``."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(m, float(arr))
    if arr.shape != (m,):
        raise InputError(f"{name} must be a scalar or have shape ({m},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite, got {arr}")
    return arr


def point_load(mech: MechanicalModel, marker: str = "tip") -> sp.csr_matrix:
    """Load matrix of a point force at a marker: ``L_f = C_markerᵀ``, (n, 3) sparse.

    A force ``F`` (3,) N at the marker point, distributed to the nodes of its tetrahedron by
    the barycentric weights, is the work-conjugate of the marker's displacement: nodal
    forces ``C_markerᵀ F``. The rows ``<marker>.x/.y/.z`` are taken from ``C_m`` or ``C_t``.

    Raises
    ------
    InputError
        The model has no rows ``<marker>.x``, ``.y``, ``.z``.
    """
    rows = []
    for axis in "xyz":
        name = f"{marker}.{axis}"
        if name in mech.measured_names:
            rows.append(mech.C_m.getrow(mech.measured_names.index(name)))
        elif name in mech.tracked_names:
            rows.append(mech.C_t.getrow(mech.tracked_names.index(name)))
        else:
            raise InputError(
                f"push: the model has no output row {name!r} (measured {list(mech.measured_names)}, "
                f"tracked {list(mech.tracked_names)}); add {marker}.x/.y/.z to the outputs")
    return sp.vstack(rows, format="csr").T.tocsr()


def region_load(nodes: np.ndarray, free_dofs: np.ndarray, center: np.ndarray,
                radius: float) -> sp.csr_matrix:
    """Load matrix of a force spread evenly over the free nodes within ``radius`` of a point.

    Parameters
    ----------
    nodes : (N, 3) float, m
        The model's nodes: the mesh nodes, or for a P2 model its vertices then mid-edge nodes
        (``softtrack_cli.fem.p2.QuadraticTets.nodes``, the numbering of its ``free_dofs``).
    free_dofs : (n,) int
        Global DOF indices ``3 node + axis`` of the model's free DOFs.
    center : (3,) float, m
        E.g. a marker's point.
    radius : float, m
        Nodes with ``‖X − center‖ ≤ radius`` share the force equally.

    Returns
    -------
    (n, 3) csr_matrix
        Nodal forces ``L_f F`` sum to ``F`` (the resultant is the force asked for).

    Raises
    ------
    InputError
        No free node within the radius.
    """
    nodes = np.asarray(nodes, float)
    free_dofs = np.asarray(free_dofs, np.int64)
    if not (np.isfinite(radius) and radius > 0):
        raise InputError(f"push radius must be positive, got {radius!r} m")
    dist = np.linalg.norm(nodes - np.asarray(center, float)[None, :], axis=1)
    position = np.full(3 * len(nodes), -1, dtype=np.int64)
    position[free_dofs] = np.arange(free_dofs.size)
    picked = [i for i in np.flatnonzero(dist <= radius) if position[3 * i] >= 0]
    if not picked:
        raise InputError(f"push: no free node within {radius:g} m of {np.asarray(center).tolist()} "
                         f"(nearest at {dist.min():.3g} m)")
    w = 1.0 / len(picked)
    rows, cols = [], []
    for i in picked:
        for axis in range(3):
            rows.append(position[3 * i + axis])
            cols.append(axis)
    return sp.csr_matrix((np.full(len(rows), w), (rows, cols)), shape=(free_dofs.size, 3))


def force_directions(forces) -> np.ndarray:
    """An orthonormal basis ``B_F`` of the span of the forces a run will apply, (3, q).

    Coordinate axes are taken exactly when the forces span the coordinate subspace of the
    axes they use (one push along y: ``B_F = e_y``, so ``c = F_y`` and the load column is
    column y of ``L_f``, without rounding); otherwise the right singular vectors of the
    stacked forces.

    Parameters
    ----------
    forces : iterable of (3,) float, N
        Zero forces are ignored.

    Returns
    -------
    (3, q) float, ``q ∈ {0, 1, 2, 3}``
        ``B_Fᵀ B_F = I``; ``q = 0`` when no force is nonzero.
    """
    rows = [finite_vector(f, 3, "force") for f in forces]
    F = np.array([f for f in rows if np.any(f)]).reshape(-1, 3)
    if F.shape[0] == 0:
        return np.zeros((3, 0))
    sv = np.linalg.svd(F, compute_uv=False)
    rank = int(np.sum(sv > FORCE_SPAN_RTOL * sv[0]))
    axes = np.flatnonzero(np.any(F != 0.0, axis=0))
    if axes.size == rank:
        return np.eye(3)[:, axes]
    return np.linalg.svd(F)[2][:rank].T


def force_coordinates(basis: np.ndarray, force: np.ndarray | None, where: str) -> np.ndarray:
    """``c = B_Fᵀ F`` for a force in the span of ``basis`` (3, q), (q,) N.

    Raises
    ------
    InputError
        ``F`` has a part outside the span: the plant was built without that load direction.
    """
    basis = np.asarray(basis, float)
    if force is None:
        return np.zeros(basis.shape[1])
    F = np.asarray(force, float).reshape(-1)
    c = basis.T @ F
    outside = np.linalg.norm(F - basis @ c)
    if outside > FORCE_SPAN_RTOL * np.linalg.norm(F):
        if basis.shape[1] == 0:
            raise InputError(f"{where}: this plant was built without a load matrix: pass load= to "
                             "apply an external force")
        raise InputError(
            f"{where}: the force {F.tolist()} N is not in the plant's force directions "
            f"{np.round(basis.T, 12).tolist()} (part outside {outside:.3g} N); build the plant with "
            "force_basis=force_directions(all the forces of the run)")
    return c


def first_load_period(forces: np.ndarray) -> int | None:
    """The first period of ``forces`` ((T, 3), N) with a nonzero force, or None."""
    loaded = np.flatnonzero(np.any(np.asarray(forces) != 0.0, axis=1))
    return int(loaded[0]) if loaded.size else None


@dataclass(frozen=True)
class Push:
    """An external force held on the tip region over a time window.

    Attributes
    ----------
    force : (3,) float, N
        ``F``; nodal forces ``L_f F`` (the plant's load matrix).
    start : float, s
        The force acts on every sample ``t_k ∈ [start, start + duration)`` (held over each
        period, like the input).
    duration : float, s
    """

    force: np.ndarray
    start: float
    duration: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "force", finite_vector(self.force, 3, "push force"))
        if not (np.isfinite(self.start) and self.start >= 0):
            raise InputError(f"push start must be ≥ 0 s, got {self.start!r}")
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise InputError(f"push duration must be > 0 s, got {self.duration!r}")

    @property
    def end(self) -> float:
        """``start + duration``, s."""
        return self.start + self.duration

    def series(self, T: int, h: float) -> np.ndarray:
        """The held force at samples ``0 … T−1``, (T, 3) N."""
        t = np.arange(T) * h
        on = (t >= self.start - 1e-9 * h) & (t < self.end - 1e-9 * h)
        return on[:, None] * self.force[None, :]

