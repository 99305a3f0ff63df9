"""How large a model will be before it is built: its nodes, and the memory its stages need.

A mesh a thousand times too fine (``element_size: 1e-5`` on a 6 cm finger, ``refinement:
20`` on the trunk) is not an error any stage would catch: the mesher and the assembly just
grow until the machine swaps or kills them. Its size is known beforehand, though, exactly
for the generators and within some tens of percent for a surface:

- the trunk: ``(n_axial + 1)(1 + n_sectors · n_radial (n_radial + 1) / 2)`` vertices
  (:attr:`..mesh.trunk.TrunkParams.n_nodes`); the box: ``(n_x + 1)(n_y + 1)(n_z + 1)``;
- a closed surface meshed with edge length ``a``: about ``V / a³`` vertices
  (:data:`SURFACE_VERTICES_PER_SIZE_CUBED`);
- the finite-element model's nodes: the vertices for P1, and one more node per edge for P2
  (about :data:`P2_EDGES_PER_VERTEX` edges per vertex in a tetrahedral mesh; counted exactly
  once the mesh exists);
- the peak memory of a stage: :func:`peak_memory_bytes`, from measured runs of the trunk.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

#: Default largest finite-element model, in nodes (vertices, and mid-edge nodes for P2). The
#: method is meant for 10⁴ to 10⁵ nodes (the trunk at refinement 4.4 has about 10⁵); two and
#: a half times that leaves room, and a config raises it with ``limits.max_nodes``.
DEFAULT_MAX_NODES: int = 250_000

#: Vertices of a Netgen mesh of a closed surface per ``V / a³`` (V its volume, a the element
#: size): 0.9 to 1.3 on the finger (meshes/finger.stl, 260 to 3500 vertices; coarser meshes
#: have relatively more surface vertices).
SURFACE_VERTICES_PER_SIZE_CUBED: float = 1.0

#: Edges per vertex of a tetrahedral mesh (one P2 node each): 4.5 to 5.9 on Netgen meshes of
#: a few thousand vertices, 6.2 on the structured trunk, tending to about 7 on large meshes
#: (Euler's relation with about 6 tetrahedra per vertex).
P2_EDGES_PER_VERTEX: float = 7.0

#: Peak resident memory of the largest stage, measured on the trunk (P1, 3 DOFs per node):
#: 214 MB at 1554 nodes, 690 MB at 10,541 nodes (``reduce``; assembly 553 MB), of which
#: about 150 MB is the interpreter and its libraries. The rest grows as the sparse factors do,
#: about n^(4/3) for a 3-D mesh: :data:`MEMORY_PER_NODE_BYTES` per node at
#: :data:`MEMORY_REFERENCE_NODES` nodes.
MEMORY_BASE_BYTES: float = 150e6
MEMORY_PER_NODE_BYTES: float = 60e3
MEMORY_REFERENCE_NODES: float = 1.0e4


@dataclass(frozen=True)
class ModelSize:
    """The size of a finite-element model, estimated or counted.

    Attributes
    ----------
    vertices : int
        Mesh vertices.
    nodes : int
        Finite-element nodes (vertices, plus one per edge for P2).
    memory_bytes : float
        Estimated peak memory of the largest stage, bytes.
    exact : bool
        Counted on the mesh (True) or estimated before meshing (False).
    """

    vertices: int
    nodes: int
    memory_bytes: float
    exact: bool


def box_vertices(divisions: tuple[int, int, int]) -> int:
    """Vertices of the box generator's mesh with ``divisions`` hexahedra along x, y, z."""
    nx, ny, nz = (int(d) for d in divisions)
    return (nx + 1) * (ny + 1) * (nz + 1)


def surface_vertices(volume_m3: float, element_size_m: float) -> int:
    """Estimated vertices of a closed surface of ``volume_m3`` (m³) meshed with edge
    ``element_size_m`` (m)."""
    return int(np.ceil(SURFACE_VERTICES_PER_SIZE_CUBED * float(volume_m3) / float(element_size_m) ** 3))


def count_edges(tets: np.ndarray) -> int:
    """Distinct edges of a tetrahedral mesh, ``tets`` (E, 4) int."""
    tets = np.asarray(tets, dtype=np.int64)
    pairs = np.sort(tets[:, [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]].reshape(-1, 2), axis=1)
    n = int(tets.max()) + 1 if tets.size else 0
    return int(np.unique(pairs[:, 0] * n + pairs[:, 1]).size)


def peak_memory_bytes(nodes: int) -> float:
    """Estimated peak memory, bytes, of the largest stage on a model of ``nodes`` nodes."""
    n = float(nodes)
    return MEMORY_BASE_BYTES + MEMORY_PER_NODE_BYTES * n * (n / MEMORY_REFERENCE_NODES) ** (1.0 / 3.0)


def model_size(vertices: int, element: str, *, edges: int | None = None, vertices_exact: bool = True) -> ModelSize:
    """The model's nodes and memory from its vertices (and its edges when counted).

    Parameters
    ----------
    vertices : int
    element : {"P1", "P2"}
    edges : int, optional
        The mesh's edge count (exact P2 nodes); estimated from ``vertices`` when not given.
    vertices_exact : bool
        False when ``vertices`` is itself an estimate (a surface not meshed yet).
    """
    vertices = int(vertices)
    if element == "P2":
        extra = edges if edges is not None else int(np.ceil(P2_EDGES_PER_VERTEX * vertices))
    else:
        extra = 0
    nodes = vertices + int(extra)
    exact = vertices_exact and (edges is not None or element != "P2")
    return ModelSize(vertices=vertices, nodes=nodes, memory_bytes=peak_memory_bytes(nodes), exact=exact)


def physical_memory_bytes() -> float | None:
    """This machine's physical memory, bytes (None where unknown)."""
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None
