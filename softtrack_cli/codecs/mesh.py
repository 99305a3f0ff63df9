"""``mesh.h5``: the :class:`~softtrack_cli.mesh.types.BodyMesh` (docs/artifacts.md)."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ..mesh.types import BodyMesh, Cable, Marker
from . import as_payload


def body_to_payload(body: BodyMesh, attachment: Mapping[str, Any]) -> dict[str, Any]:
    """The ``mesh`` artifact payload; ``attachment`` (where each cable point and marker is
    attached, :func:`softtrack_cli.stages.mesh_stage.attachment_report`) is stored beside
    the body."""
    extra: dict[str, Any] = {}
    if body.mid_edge is not None:
        me = body.mid_edge
        extra["mid_edge"] = {
            "edges": np.asarray(me.edges, dtype=np.int64),
            "points": np.asarray(me.points, dtype=np.float64),
            "fixed": np.asarray(me.fixed, dtype=np.int64),
            "curved_surface": int(me.curved_surface),
        }
    return extra | {
        "cable_has_pull_point": np.array([c.has_pull_point for c in body.cables], dtype=bool),
        "attach_tolerance": body.attach_tolerance,
        "attachment": attachment,
        "nodes": np.asarray(body.nodes, dtype=np.float64),
        "tets": np.asarray(body.tets, dtype=np.int64),
        "fixed_nodes": np.asarray(body.fixed_nodes, dtype=np.int64),
        "cable_names": [c.name for c in body.cables] or ["__none__"],
        "cables": {c.name: np.asarray(c.points, dtype=np.float64) for c in body.cables},
        "marker_names": [m.name for m in body.markers] or ["__none__"],
        "markers": {m.name: np.asarray(m.point, dtype=np.float64) for m in body.markers},
        "quality": {k: float(v) for k, v in body.quality.items()},
        "source": body.source,
    }


def body_from_payload(source: Mapping[str, Any] | Any) -> BodyMesh:
    """Inverse of :func:`body_to_payload` (a payload, or a ``mesh`` artifact read whole)."""
    from ..mesh.quadratic import MidEdgeNodes

    data = as_payload(source)
    cable_names = [n for n in data["cable_names"] if n != "__none__"]
    marker_names = [n for n in data["marker_names"] if n != "__none__"]
    pull = np.asarray(data["cable_has_pull_point"], dtype=bool).reshape(-1)
    tol = data.get("attach_tolerance")
    me = data.get("mid_edge")
    mid_edge = None
    if me is not None:
        mid_edge = MidEdgeNodes(
            edges=np.asarray(me["edges"], dtype=np.int64), points=np.asarray(me["points"], dtype=float),
            fixed=np.asarray(me["fixed"], dtype=np.int64), curved_surface=bool(int(me["curved_surface"])),
        )
    return BodyMesh(
        nodes=data["nodes"],
        tets=data["tets"],
        fixed_nodes=data["fixed_nodes"],
        cables=tuple(Cable(n, data["cables"][n], bool(pull[i])) for i, n in enumerate(cable_names)),
        markers=tuple(Marker(n, data["markers"][n]) for n in marker_names),
        quality={str(k): float(v) for k, v in data.get("quality", {}).items()},
        source=str(data["source"]),
        attach_tolerance=None if tol is None else float(tol),
        mid_edge=mid_edge,
    )
