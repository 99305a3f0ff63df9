"""Stage ``assemble`` (FEM part): a :class:`MechanicalModel` from a :class:`BodyMesh`.

Builds, on the free DOFs (method.md §2, the linearisation (50) of (42)):

- ``K``: P1 linear elasticity (:mod:`.elasticity`), or P2 (:mod:`.p2`, method.md §2b);
- ``M``: consistent or lumped mass (:mod:`.mass`; P2: :mod:`.p2`, HRZ lumping);
- ``D = a_M M + a_K K``: Rayleigh damping;
- ``H``: the cable matrix (:mod:`.cables`);
- ``C_m``, ``C_t``: measured and tracked outputs from named rows (:mod:`.outputs`).

Two steps, so that damping can be chosen from the natural frequencies without assembling
twice: :func:`assemble_structure` (``K``, ``M`` on the free DOFs), then
:func:`model_from_structure`. :func:`build_mechanical_model` does both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..mesh.types import BodyMesh
from .types import MechanicalModel
from .cables import cable_matrix
from .elasticity import (
    assemble_stiffness,
    block_pattern,
    free_dofs_from_fixed_nodes,
    restrict,
    shape_gradients,
)
from .elements import DEFAULT_ELEMENT, ELEMENTS
from .mass import assemble_mass, rayleigh_damping
from .p2 import QuadraticTets, assemble_mass_p2, assemble_stiffness_p2, body_quadratic_tets, element_volumes_p2
from .outputs import OutputCombination, base_output_rows, build_output_matrix

Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class Structure:
    """Stiffness and mass of a body on its free DOFs.

    Attributes
    ----------
    K : (n, n) csr_matrix, N/m
    M : (n, n) csr_matrix, kg
    free_dofs : (n,) int64
        Indices ``3 * node + axis``.
    n_nodes : int
    volume : float, m³
    lumped_mass : bool
    element : {"P1", "P2"}
    interpolation : QuadraticTets or None
        For P2: the 10-node mesh (``free_dofs`` index its nodes, vertices first); None for P1.
    """

    K: sp.csr_matrix
    M: sp.csr_matrix
    free_dofs: np.ndarray
    n_nodes: int
    volume: float
    lumped_mass: bool
    element: str = "P1"
    interpolation: QuadraticTets | None = None


def _sub(progress: Progress | None, lo: float, hi: float) -> Progress | None:
    if progress is None:
        return None
    return lambda msg, frac: progress(msg, lo + (hi - lo) * frac)


def assemble_structure(
    mesh: BodyMesh,
    *,
    young_modulus: float,
    poisson_ratio: float,
    density: float,
    lumped_mass: bool = False,
    element: str = DEFAULT_ELEMENT,
    progress: Progress | None = None,
) -> Structure:
    """Assemble ``K`` and ``M`` and eliminate the fixed nodes (method.md §2, §2b).

    Parameters
    ----------
    mesh : BodyMesh
    young_modulus : float, Pa
    poisson_ratio : float
        In (-1, 0.5).
    density : float, kg/m³
    lumped_mass : bool
        Lumped mass instead of the consistent one (row sums for P1, HRZ for P2).
    element : {"P1", "P2"}
        Linear or quadratic tetrahedra. P2 uses the body's mid-edge nodes
        (``mesh.mid_edge``, on the known surface), or straight midpoints when it has none;
        its fixed nodes are the fixed vertices and the fixed mid-edge nodes.
    progress : callable, optional
        ``progress(message, fraction)``.

    Returns
    -------
    Structure

    Raises
    ------
    InputError
        No fixed node, an inverted or degenerate element, or a node used by no element.
    ValueError
        For out-of-range material parameters.
    """
    nodes = np.asarray(mesh.nodes, dtype=float)
    tets = np.asarray(mesh.tets, dtype=np.int64)
    if nodes.ndim != 2 or nodes.shape[1] != 3 or tets.ndim != 2 or tets.shape[1] != 4:
        raise InputError(f"mesh: nodes must be (N, 3) and tets (E, 4), got {nodes.shape} and {tets.shape}")
    if len(mesh.fixed_nodes) == 0:
        raise InputError("mesh: no fixed nodes; the body needs a Dirichlet boundary (K would be singular)")
    used = np.zeros(len(nodes), dtype=bool)
    used[tets.ravel()] = True
    if not used.all():
        raise InputError(
            f"mesh: {int((~used).sum())} nodes belong to no tetrahedron (first: {int(np.flatnonzero(~used)[0])}); "
            "M would be singular"
        )
    if element not in ELEMENTS:
        raise ValueError(f"element must be one of {ELEMENTS}, got {element!r}")
    if progress is not None:
        progress("element geometry", 0.0)
    gradients = shape_gradients(nodes, tets)
    if element == "P2":
        qt = body_quadratic_tets(mesh)
        pattern = block_pattern(qt.tets, qt.n_nodes)
        K_full = assemble_stiffness_p2(
            qt, young_modulus, poisson_ratio, pattern=pattern, progress=_sub(progress, 0.05, 0.65)
        )
        M_full = assemble_mass_p2(qt, density, lumped=lumped_mass, pattern=pattern, progress=_sub(progress, 0.65, 0.9))
        free = free_dofs_from_fixed_nodes(qt.n_nodes, qt.fixed_nodes)
        K, M = restrict(K_full, free), restrict(M_full, free)
        if progress is not None:
            progress("eliminated fixed DOFs", 1.0)
        volume = float(element_volumes_p2(qt).sum())
        return Structure(K, M, free, qt.n_nodes, volume, lumped_mass, "P2", qt)
    pattern = block_pattern(tets, len(nodes))
    K_full = assemble_stiffness(
        nodes, tets, young_modulus, poisson_ratio, pattern=pattern, gradients=gradients,
        progress=_sub(progress, 0.05, 0.65),
    )
    M_full = assemble_mass(
        nodes, tets, density, lumped=lumped_mass, pattern=pattern, gradients=gradients,
        progress=_sub(progress, 0.65, 0.9),
    )
    free = free_dofs_from_fixed_nodes(len(nodes), mesh.fixed_nodes)
    K = restrict(K_full, free)
    M = restrict(M_full, free)
    if progress is not None:
        progress("eliminated fixed DOFs", 1.0)
    return Structure(K, M, free, len(nodes), float(gradients[1].sum()), lumped_mass)


def _per_cable(value: float | Sequence[float] | np.ndarray, m: int, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return np.full(m, float(arr))
    arr = arr.ravel()
    if arr.size != m:
        raise ValueError(f"{what} has {arr.size} entries, the body has {m} cables")
    return arr.copy()


def cable_tensions(
    pretension: float | Sequence[float],
    tension_min: float | Sequence[float],
    tension_max: float | Sequence[float],
    cable_names: Sequence[str],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-cable ``(λ0, λ_min, λ_max)``, N, from one value or one per cable, checked.

    Raises
    ------
    ValueError
        A list of the wrong length, or tensions that do not satisfy
        ``0 <= λ_min <= λ0 <= λ_max`` and ``λ_min < λ_max``.
    """
    m = len(cable_names)
    lam0 = _per_cable(pretension, m, "pretension")
    lo = _per_cable(tension_min, m, "tension_min")
    hi = _per_cable(tension_max, m, "tension_max")
    for i, name in enumerate(cable_names):
        if not (0.0 <= lo[i] <= lam0[i] <= hi[i] and lo[i] < hi[i]):
            raise ValueError(
                f"cable '{name}': tensions must satisfy 0 <= tension_min <= pretension <= tension_max "
                f"and tension_min < tension_max; got {lo[i]}, {lam0[i]}, {hi[i]} N"
            )
    return lam0, lo, hi


def model_from_structure(
    structure: Structure,
    mesh: BodyMesh,
    *,
    rayleigh_mass: float,
    rayleigh_stiffness: float,
    measured: Sequence[str | OutputCombination],
    tracked: Sequence[str | OutputCombination],
    pretension: float | Sequence[float],
    tension_min: float | Sequence[float],
    tension_max: float | Sequence[float],
) -> MechanicalModel:
    """Complete a :class:`Structure` into the linear model of method.md §2.

    Parameters
    ----------
    structure : Structure
    mesh : BodyMesh
        The mesh the structure was assembled from (cables and markers).
    rayleigh_mass : float, 1/s
        ``a_M >= 0``.
    rayleigh_stiffness : float, s
        ``a_K >= 0``.
    measured, tracked : sequence of str or OutputCombination
        Output specs (see :func:`.outputs.build_output_matrix`), e.g.
        ``["tip", "cable1", "cable2", "cable3", "cable4"]`` and
        ``["tip", "saddle = cable1 - cable2 + cable3 - cable4"]``.
    pretension, tension_min, tension_max : float or (m,) float, N
        ``λ0``, ``λ_min``, ``λ_max`` (one value for all cables or one per cable);
        ``0 <= λ_min <= λ0 <= λ_max``, ``λ_min < λ_max``.

    Returns
    -------
    MechanicalModel

    Raises
    ------
    InputError
        From cable and marker location.
    UnknownOutputError, OutputSpecError
        From the output specs (``.name``, ``.index`` locate the entry; ``context`` is
        ``"measured"`` or ``"tracked"``).
    ValueError
        For inconsistent tensions or negative damping coefficients.
    """
    free = structure.free_dofs
    H, cable_names, _ = cable_matrix(mesh, free, structure.interpolation)
    lam0, lo, hi = cable_tensions(pretension, tension_min, tension_max, cable_names)
    rows = base_output_rows(mesh, H, cable_names, free, structure.interpolation)
    C_m, measured_names = build_output_matrix(measured, rows, context="measured")
    C_t, tracked_names = build_output_matrix(tracked, rows, context="tracked")
    D = rayleigh_damping(structure.M, structure.K, rayleigh_mass, rayleigh_stiffness)
    return MechanicalModel(
        M=structure.M,
        K=structure.K,
        D=D,
        H=H,
        C_m=C_m,
        C_t=C_t,
        measured_names=measured_names,
        tracked_names=tracked_names,
        cable_names=cable_names,
        free_dofs=free,
        n_nodes=structure.n_nodes,
        pretension=lam0,
        tension_min=lo,
        tension_max=hi,
        rayleigh_mass=float(rayleigh_mass),
        rayleigh_stiffness=float(rayleigh_stiffness),
    )


def build_mechanical_model(
    mesh: BodyMesh,
    *,
    young_modulus: float,
    poisson_ratio: float,
    density: float,
    rayleigh_mass: float,
    rayleigh_stiffness: float,
    lumped_mass: bool,
    measured: Sequence[str | OutputCombination],
    tracked: Sequence[str | OutputCombination],
    pretension: float | Sequence[float],
    tension_min: float | Sequence[float],
    tension_max: float | Sequence[float],
    element: str = DEFAULT_ELEMENT,
    progress: Progress | None = None,
) -> MechanicalModel:
    """Assemble the large-scale linear model of method.md §2 from a mesh.

    ``M q'' + D q' + K q = Hᵀ u``, ``y_m = C_m q``, ``y_t = C_t q`` on the free DOFs, with
    ``u = λ − λ0``. Equivalent to :func:`assemble_structure` followed by
    :func:`model_from_structure`; see those for the parameters and errors.

    Parameters
    ----------
    mesh : BodyMesh
    young_modulus : float, Pa
    poisson_ratio : float
    density : float, kg/m³
    rayleigh_mass : float, 1/s
    rayleigh_stiffness : float, s
    lumped_mass : bool
    measured, tracked : sequence of str or OutputCombination
    pretension, tension_min, tension_max : float or (m,) float, N
    element : {"P1", "P2"}
    progress : callable, optional

    Returns
    -------
    MechanicalModel
    """
    structure = assemble_structure(
        mesh,
        young_modulus=young_modulus,
        poisson_ratio=poisson_ratio,
        density=density,
        lumped_mass=lumped_mass,
        element=element,
        progress=_sub(progress, 0.0, 0.9),
    )
    model = model_from_structure(
        structure,
        mesh,
        rayleigh_mass=rayleigh_mass,
        rayleigh_stiffness=rayleigh_stiffness,
        measured=measured,
        tracked=tracked,
        pretension=pretension,
        tension_min=tension_min,
        tension_max=tension_max,
    )
    if progress is not None:
        progress("model assembled", 1.0)
    return model
