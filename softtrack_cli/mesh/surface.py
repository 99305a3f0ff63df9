"""Closed surface (``.stl``, ``.obj``) → tetrahedral volume mesh (method.md §1).

The surface is loaded with trimesh and checked before meshing: it must be one closed
(watertight), manifold, consistently oriented shell without degenerate triangles. An
inside-out shell (normals pointing inward, negative enclosed volume) is turned the right way
round. It is then tetrahedralised by Netgen (``netgen-mesher`` on PyPI, LGPL-2.1, an
optional extra: ``softtrack[surface]``), whose output goes through the same checks as any
mesh (:func:`.quality.check_mesh`; Netgen's elements come out negatively oriented and are
re-oriented there).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..errors import InputError, ParameterError
from .importers import check_scale
from .quality import drop_unused_nodes
from .select import Selector, build_body_mesh
from .types import BodyMesh

#: Surface suffixes read by :func:`load_surface`.
SURFACE_FORMATS = (".stl", ".obj")
#: Triangles with area below this fraction of the squared bounding-box diagonal are
#: degenerate (zero-area slivers from bad exports make the shell's normals undefined).
DEGENERATE_FACE_REL_AREA: float = 1e-14
#: Netgen's mesh grading (how fast the element size may change), its own default.
DEFAULT_GRADING: float = 0.3
#: The requirement the optional extra ``surface`` declares (tested with 6.2.2608).
NETGEN_REQUIREMENT = "netgen-mesher>=6.2.2608"


def check_surface(vertices: np.ndarray, faces: np.ndarray, where: str = "surface"):
    """Check that a triangle surface encloses one solid, and orient it outward.

    Parameters
    ----------
    vertices : (V, 3) float, m
    faces : (F, 3) int
    where : str
        Origin of the surface (file path), for error messages.

    Returns
    -------
    trimesh.Trimesh
        Merged vertices, outward normals (positive enclosed volume).

    Raises
    ------
    InputError
        Empty surface, degenerate triangles, boundary edges (not watertight), edges shared
        by more than two triangles (not manifold), inconsistent winding, or several
        separate shells; the message gives the counts.
    """
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces, np.int64), process=True)
    if mesh.faces.shape[0] == 0:
        raise InputError(f"{where}: the surface has no triangles")
    diag = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]))
    tiny = np.flatnonzero(mesh.area_faces <= DEGENERATE_FACE_REL_AREA * diag**2)
    if tiny.size:
        raise InputError(
            f"{where}: {tiny.size} degenerate (zero-area) triangles, first: triangle {int(tiny[0])}"
        )
    edges = np.sort(mesh.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    n_boundary = int((counts == 1).sum())
    n_nonmanifold = int((counts > 2).sum())
    if n_boundary or n_nonmanifold:
        raise InputError(
            f"{where}: the surface is not a closed manifold shell: {n_boundary} boundary edges "
            f"(used by one triangle: holes or cracks) and {n_nonmanifold} non-manifold edges "
            f"(used by more than two triangles), of {counts.size} edges; repair it (close "
            f"holes, merge duplicate vertices) before meshing"
        )
    if not mesh.is_winding_consistent:
        raise InputError(
            f"{where}: the triangles are not consistently oriented (neighbouring triangles "
            f"traverse their shared edge in the same direction); fix the normals first"
        )
    n_bodies = int(mesh.body_count)
    if n_bodies != 1:
        raise InputError(f"{where}: the surface has {n_bodies} separate shells; expected one body")
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def load_surface(path: str | Path, scale: float = 1.0):
    """Load and check a closed surface file.

    Parameters
    ----------
    path : str or Path
        ``.stl`` (ASCII or binary) or ``.obj``.
    scale : float
        File unit to m.

    Returns
    -------
    trimesh.Trimesh
        Checked (see :func:`check_surface`), in m.
    """
    import trimesh

    scale = check_scale(scale)
    path = Path(path)
    if not path.is_file():
        raise InputError(f"surface file not found: {path}")
    if path.suffix.lower() not in SURFACE_FORMATS:
        raise InputError(
            f"{path}: unsupported surface format {path.suffix!r}; expected one of {SURFACE_FORMATS}"
        )
    try:
        loaded = trimesh.load(path, force="mesh", process=True)
    except Exception as err:
        raise InputError(f"{path}: cannot read the surface: {type(err).__name__}: {err}") from None
    if not isinstance(loaded, trimesh.Trimesh) or loaded.faces.shape[0] == 0:
        raise InputError(f"{path}: no triangles in the file")
    return check_surface(np.asarray(loaded.vertices) * scale, loaded.faces, where=str(path))


def tetrahedralize_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    target_size: float,
    grading: float = DEFAULT_GRADING,
    where: str = "surface",
    progress: Callable[[str, float], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Tetrahedralise a checked closed surface with Netgen.

    Parameters
    ----------
    vertices : (V, 3) float, m
    faces : (F, 3) int
        Outward oriented, closed (see :func:`check_surface`).
    target_size : float, m
        Largest element edge Netgen aims at (its ``maxh``); smaller where the surface is
        finer or more curved.
    grading : float
        In (0, 1]: how fast the element size may grow away from fine regions.
    where : str
    progress : callable (message, fraction), optional

    Returns
    -------
    nodes : (N, 3) float, m
    tets : (E, 4) int64
        Unchecked, as Netgen returns them.
    """
    if not (np.isfinite(target_size) and target_size > 0):
        raise ParameterError("target_size", f"must be a positive length in m, got {target_size!r}")
    if not (np.isfinite(grading) and 0 < grading <= 1):
        raise ParameterError("grading", f"must lie in (0, 1], got {grading!r}")
    try:
        import netgen.meshing as ngm
        from netgen.stl import STLGeometry
    except ImportError:
        raise InputError(
            f"meshing a surface needs Netgen, the optional extra softtrack[surface] "
            f"(pip install '{NETGEN_REQUIREMENT}')"
        ) from None
    import trimesh

    if progress:
        progress("surface: tetrahedralising with Netgen", 0.0)
    ngm.SetMessageImportance(0)
    surf = trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces, np.int64), process=False)
    with tempfile.TemporaryDirectory(prefix="softtrack-surface-") as tmp:
        stl = os.path.join(tmp, "surface.stl")
        surf.export(stl, file_type="stl")
        try:
            geometry = STLGeometry(stl)
            mesh = geometry.GenerateMesh(ngm.MeshingParameters(maxh=float(target_size), grading=float(grading)))
        except Exception as err:
            raise InputError(f"{where}: Netgen could not mesh the surface: {type(err).__name__}: {err}") from None
    elements = mesh.Elements3D().NumPy()
    if elements.size == 0:
        raise InputError(f"{where}: Netgen produced no tetrahedra (is the surface closed and outward?)")
    kinds = np.unique(elements["type"])
    tets = np.asarray(elements["nodes"], dtype=np.int64)[:, :4] - 1  # Netgen numbers from 1
    nodes = np.asarray(mesh.Coordinates(), dtype=float)
    if tets.min() < 0 or kinds.size != 1:
        raise InputError(f"{where}: Netgen returned elements other than tetrahedra (types {kinds.tolist()})")
    nodes, tets, _ = drop_unused_nodes(nodes, tets)
    if progress:
        progress("surface: tetrahedralised", 1.0)
    return nodes, tets


def mesh_surface_file(
    path: str | Path,
    target_size: float,
    scale: float = 1.0,
    grading: float = DEFAULT_GRADING,
    progress: Callable[[str, float], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Load, check and tetrahedralise a closed surface file.

    Parameters
    ----------
    path : str or Path
        ``.stl`` or ``.obj``.
    target_size : float, m
        Netgen's largest element size.
    scale : float
        File unit to m.
    grading : float
        Netgen's size grading, in (0, 1].
    progress : callable (message, fraction), optional

    Returns
    -------
    nodes : (N, 3) float, m
    tets : (E, 4) int64
        Unchecked (pass them to :func:`.quality.check_mesh`).
    """
    surf = load_surface(path, scale)
    return tetrahedralize_surface(
        surf.vertices, surf.faces, target_size, grading, where=str(path), progress=progress
    )


def surface_body_mesh(
    path: str | Path,
    target_size: float,
    fixed: Sequence[Selector],
    cables: Sequence[tuple[str, np.ndarray]] = (),
    markers: Sequence[tuple[str, np.ndarray]] = (),
    scale: float = 1.0,
    grading: float = DEFAULT_GRADING,
    progress: Callable[[str, float], None] | None = None,
) -> BodyMesh:
    """Load a closed surface, tetrahedralise it and build a checked ``BodyMesh``.

    Parameters
    ----------
    path : str or Path
        ``.stl`` or ``.obj``.
    target_size : float, m
        Netgen's largest element size.
    fixed : sequence of selectors
        Dirichlet nodes, in m.
    cables : sequence of (name, (k+1, 3) float), m
    markers : sequence of (name, (3,) float), m
    scale : float
        File unit to m.
    grading : float
        Netgen's size grading, in (0, 1].
    progress : callable (message, fraction), optional

    Returns
    -------
    BodyMesh
        ``source="surface"``.
    """
    nodes, tets = mesh_surface_file(path, target_size, scale, grading, progress)
    return build_body_mesh(nodes, tets, fixed, cables, markers, source="surface", where=str(path))
