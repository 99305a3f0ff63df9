"""Import of tetrahedral volume meshes through meshio (method.md §1).

Formats: legacy VTK ``.vtk``, VTK XML ``.vtu`` and Gmsh ``.msh`` (versions 2.2 and 4.1).
Only the tetrahedral cells are taken (``tetra``; ``tetra10`` by its four corner nodes);
surface triangles, lines and points that such files also hold are ignored, and nodes that
no tetrahedron uses are dropped. Coordinates are multiplied by ``scale`` on load (SOFA meshes
are often in mm: ``scale = 1e-3``), so that everything afterwards is in metres.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..errors import InputError, ParameterError
from .quality import drop_unused_nodes
from .select import Selector, build_body_mesh
from .types import BodyMesh

#: File suffixes read by :func:`read_tet_mesh`, with the meshio format name of each.
TET_MESH_FORMATS = {".vtk": "vtk", ".vtu": "vtu", ".msh": "gmsh"}


def check_scale(scale: float) -> float:
    """Return ``scale`` as a float, or raise ParameterError if it is not positive and finite."""
    try:
        s = float(scale)
    except (TypeError, ValueError):
        raise ParameterError("scale", f"must be a positive number (unit factor to m), got {scale!r}") from None
    if not (np.isfinite(s) and s > 0):
        raise ParameterError("scale", f"must be a positive number (unit factor to m), got {scale!r}")
    return s


def read_tet_mesh(path: str | Path, scale: float = 1.0, *, return_kept: bool = False):
    """Read the tetrahedra of a mesh file.

    Parameters
    ----------
    path : str or Path
        ``.vtk``, ``.vtu`` or ``.msh``.
    scale : float
        Factor from the file's length unit to m (1e-3 for a file in mm).
    return_kept : bool
        Also return the file index of each node kept.

    Returns
    -------
    nodes : (N, 3) float, m
        Only the nodes used by the tetrahedra, in file order.
    tets : (E, 4) int64
        As in the file (orientation not yet checked: see :func:`.quality.check_mesh`).
    kept : (N,) int64, only with ``return_kept``
        ``kept[i]`` is the index in the file of node ``i`` (SOFA numbers a loader's points
        in file order, unused ones included).

    Raises
    ------
    InputError
        Missing file, unsupported suffix, unreadable file, no tetrahedra, or points that are
        not 3-D; the message names the path.
    """
    import meshio.gmsh
    import meshio.vtk
    import meshio.vtu

    readers = {"vtk": meshio.vtk.read, "vtu": meshio.vtu.read, "gmsh": meshio.gmsh.read}
    scale = check_scale(scale)
    path = Path(path)
    if not path.is_file():
        raise InputError(f"mesh file not found: {path}")
    fmt = TET_MESH_FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise InputError(
            f"{path}: unsupported mesh format {path.suffix!r}; expected one of "
            f"{sorted(TET_MESH_FORMATS)} (surfaces .stl/.obj go through the surface mesher)"
        )
    # The format's own reader: meshio.read() prints and exits the process on a bad file.
    # meshio's warnings (unknown sections, tags) go to stderr; keep the library quiet.
    try:
        with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
            m = readers[fmt](str(path))
    except Exception as err:  # meshio raises many types for corrupt files
        raise InputError(f"{path}: cannot read as {fmt} mesh: {type(err).__name__}: {err}") from None
    blocks = []
    for block in m.cells:
        if block.type == "tetra":
            blocks.append(np.asarray(block.data)[:, :4])
        elif block.type == "tetra10":  # corner nodes come first in VTK/Gmsh ordering
            blocks.append(np.asarray(block.data)[:, :4])
    if not blocks:
        found = sorted({b.type for b in m.cells}) or ["none"]
        raise InputError(f"{path}: no tetrahedra in the file (cell types found: {', '.join(found)})")
    points = np.asarray(m.points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"{path}: points must be 3-D, got shape {points.shape}")
    tets = np.concatenate(blocks).astype(np.int64)
    if tets.min() < 0 or tets.max() >= points.shape[0]:
        raise InputError(f"{path}: tetrahedra index points outside 0..{points.shape[0] - 1}")
    nodes, tets, kept = drop_unused_nodes(points, tets)
    if return_kept:
        return nodes * scale, tets, kept
    return nodes * scale, tets


def import_body_mesh(
    path: str | Path,
    fixed: Sequence[Selector],
    cables: Sequence[tuple[str, np.ndarray]] = (),
    markers: Sequence[tuple[str, np.ndarray]] = (),
    scale: float = 1.0,
    reorient: bool = True,
    progress: Callable[[str, float], None] | None = None,
) -> BodyMesh:
    """Read a tetrahedral mesh file and build a checked ``BodyMesh``.

    Parameters
    ----------
    path : str or Path
        ``.vtk``, ``.vtu`` or ``.msh``.
    fixed : sequence of selectors
        Dirichlet nodes, in m (after scaling).
    cables : sequence of (name, (k+1, 3) float), m
    markers : sequence of (name, (3,) float), m
    scale : float
        File unit to m.
    reorient : bool
        Re-orient negatively oriented elements (True) or refuse them.
    progress : callable (message, fraction), optional

    Returns
    -------
    BodyMesh
        ``source="import"``.
    """
    if progress:
        progress(f"import: reading {path}", 0.0)
    nodes, tets = read_tet_mesh(path, scale)
    if progress:
        progress("import: checks and attachments", 0.5)
    body = build_body_mesh(
        nodes, tets, fixed, cables, markers, source="import", reorient=reorient, where=str(path)
    )
    if progress:
        progress("import: done", 1.0)
    return body
