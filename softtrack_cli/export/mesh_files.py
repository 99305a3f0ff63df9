"""Export of a body for viewing in ParaView (VTK XML ``.vtu`` through meshio).

Two files per body:

- the volume mesh (``tetra`` cells) with point data ``fixed`` (1 on Dirichlet nodes) and cell
  data ``min_dihedral_deg`` and ``radius_ratio`` (see :mod:`softtrack_cli.mesh.quality`); further point data
  (e.g. a displacement field, (N, 3) m) may be added;
- the attachments: each cable as a polyline (``line`` cells between consecutive points,
  cell data ``cable`` = cable index, point data ``kind`` = 0 fixed pulling point, 1 attached
  point, 2 marker) and each marker as a ``vertex`` cell (``cable`` = −1).

The quadratic (P2) body, :func:`body_to_meshio_quadratic`, is written as ``tetra10`` cells
(VTK_QUADRATIC_TETRA: the four vertices, then the nodes on the edges 01, 12, 02, 03, 13, 23),
with the mid-edge nodes where stage ``mesh`` placed them (on the trunk's frustum), so ParaView
draws the curved surface; point data ``fixed`` covers the mid-edge nodes too.

Writes are atomic: the file is written to a temporary name in the target folder, then moved
over the target with ``os.replace``, so a reader never sees a half-written file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from ..artifacts import atomic_target
from ..errors import InputError
from ..mesh.quality import element_quality
from ..mesh.types import BodyMesh


def atomic_write_mesh(mesh, path: str | Path) -> Path:
    """Write a ``meshio.Mesh`` as ``.vtu`` atomically.

    Parameters
    ----------
    mesh : meshio.Mesh
    path : str or Path
        Target file; its folder must exist.

    Returns
    -------
    Path
    """
    import meshio

    path = Path(path)
    if not path.parent.is_dir():
        raise InputError(f"cannot write {path}: folder {path.parent} does not exist")
    with atomic_target(path) as tmp:
        meshio.write(tmp, mesh, file_format="vtu")
    return path


def body_to_meshio(body: BodyMesh, point_data: Mapping[str, np.ndarray] | None = None):
    """The volume mesh of a body as a ``meshio.Mesh``.

    Parameters
    ----------
    body : BodyMesh
    point_data : mapping of str -> (N,) or (N, c) array, optional
        Extra nodal fields.

    Returns
    -------
    meshio.Mesh
    """
    import meshio

    n = body.nodes.shape[0]
    fixed = np.zeros(n, dtype=np.int8)
    fixed[body.fixed_nodes] = 1
    data = {"fixed": fixed}
    for name, values in (point_data or {}).items():
        v = np.asarray(values)
        if v.shape[0] != n:
            raise InputError(f"point data '{name}' has {v.shape[0]} rows, the mesh {n} nodes")
        data[name] = v
    q = element_quality(body.nodes, body.tets)
    return meshio.Mesh(
        body.nodes,
        [("tetra", body.tets)],
        point_data=data,
        cell_data={
            "min_dihedral_deg": [q["min_dihedral_deg"]],
            "radius_ratio": [q["radius_ratio"]],
        },
    )


def body_to_meshio_quadratic(body: BodyMesh, point_data: Mapping[str, np.ndarray] | None = None):
    """The volume mesh of a body as 10-node tetrahedra (meshio ``tetra10``).

    Parameters
    ----------
    body : BodyMesh
        Its ``mid_edge`` nodes are used (straight midpoints when it has none).
    point_data : mapping of str -> (N + Ne,) or (N + Ne, c) array, optional
        Extra nodal fields on the vertices then the mid-edge nodes (e.g. a P2 displacement).

    Returns
    -------
    meshio.Mesh
        Points: the vertices then the mid-edge nodes; cell data ``curved`` (1 for elements
        with a mid-edge node off its edge's midpoint).
    """
    import meshio

    from ..fem.p2 import body_quadratic_tets

    qt = body_quadratic_tets(body)
    fixed = np.zeros(qt.n_nodes, dtype=np.int8)
    fixed[qt.fixed_nodes] = 1
    data = {"fixed": fixed}
    for name, values in (point_data or {}).items():
        v = np.asarray(values)
        if v.shape[0] != qt.n_nodes:
            raise InputError(f"point data '{name}' has {v.shape[0]} rows, the P2 mesh {qt.n_nodes} nodes")
        data[name] = v
    return meshio.Mesh(
        qt.nodes, [("tetra10", qt.tets)], point_data=data, cell_data={"curved": [qt.curved.astype(np.int8)]}
    )


def attachments_to_meshio(body: BodyMesh):
    """Cables (polylines) and markers (vertices) of a body as a ``meshio.Mesh``.

    Returns
    -------
    meshio.Mesh
        Points: every cable's points then every marker; cells ``line`` and ``vertex``.
    """
    import meshio

    pts, kind, lines, line_cable = [], [], [], []
    offset = 0
    for i, cable in enumerate(body.cables):
        p = np.asarray(cable.points, dtype=float)
        pts.append(p)
        kind.append(np.r_[0 if cable.has_pull_point else 1, np.ones(p.shape[0] - 1, dtype=np.int8)])
        seg = offset + np.arange(p.shape[0] - 1)
        lines.append(np.column_stack([seg, seg + 1]))
        line_cable.append(np.full(seg.size, i, dtype=np.int32))
        offset += p.shape[0]
    marker_pts = np.array([m.point for m in body.markers], dtype=float).reshape(-1, 3)
    pts.append(marker_pts)
    kind.append(np.full(marker_pts.shape[0], 2, dtype=np.int8))
    vertices = (offset + np.arange(marker_pts.shape[0]))[:, None]
    cells, cable_id = [], []
    if lines:
        cells.append(("line", np.concatenate(lines)))
        cable_id.append(np.concatenate(line_cable))
    if marker_pts.shape[0]:
        cells.append(("vertex", vertices))
        cable_id.append(np.full(marker_pts.shape[0], -1, dtype=np.int32))
    points = np.concatenate(pts) if pts else np.zeros((0, 3))
    return meshio.Mesh(
        points,
        cells,
        point_data={"kind": np.concatenate(kind).astype(np.int8)},
        cell_data={"cable": cable_id} if cells else {},
    )


def export_body(
    body: BodyMesh,
    path: str | Path,
    point_data: Mapping[str, np.ndarray] | None = None,
) -> tuple[Path, Path | None]:
    """Write a body for ParaView: ``path`` (volume) and ``<stem>_attachments.vtu``.

    Parameters
    ----------
    body : BodyMesh
    path : str or Path
        Target ``.vtu`` of the volume mesh.
    point_data : mapping, optional
        Extra nodal fields for the volume file.

    Returns
    -------
    volume_path : Path
    attachments_path : Path or None
        None when the body has neither cables nor markers.
    """
    path = Path(path)
    if path.suffix.lower() != ".vtu":
        raise InputError(f"{path}: the export format is .vtu")
    vol = atomic_write_mesh(body_to_meshio(body, point_data), path)
    att = None
    if body.cables or body.markers:
        att = atomic_write_mesh(attachments_to_meshio(body), path.with_name(f"{path.stem}_attachments.vtu"))
    return vol, att
