"""Quadratic (10-node, P2) tetrahedra: shape functions, stiffness, mass (method.md §2b).

Shape functions in the barycentric coordinates ``λ_0 … λ_3`` of an element, vertices first,
then the edges in VTK order (:data:`softtrack_cli.mesh.quadratic.LOCAL_EDGES`):

    N_a = λ_a (2 λ_a − 1)          (a = 0..3),        N_{4+k} = 4 λ_i λ_j    (edge k = (i, j)).

The element is isoparametric: ``x(λ) = Σ_i N_i(λ) X_i`` through its 10 nodes, straight
(affine, ``x = Σ_a λ_a X_a``) when every mid-edge node is at its edge's midpoint, curved
where ``mesh`` placed mid-edge nodes on the body's true surface. With ``ξ = (λ_1, λ_2, λ_3)``
as reference coordinates (``λ_0 = 1 − Σ ξ``), ``J = ∂x/∂ξ`` and ``∇N_i = J^{-T} ∂N_i/∂ξ``.

- Stiffness ``K_ab[i, j] = ∫ (λ ∂_i N_a ∂_j N_b + μ ∂_j N_a ∂_i N_b + μ δ_ij ∇N_a·∇N_b) dV``
  by the 4-point rule exact for degree 2 (:data:`.quadrature.DEGREE_2`): exact on straight
  elements, and of the degree ``2k − 2`` that keeps P2's optimal convergence on curved ones.
- Consistent mass ``M_ab = ρ ∫ N_a N_b dV · I₃`` by the 14-point rule exact for degree 5
  (:data:`.quadrature.DEGREE_5`): exact on straight elements (degree 4).
- Lumped mass (``assemble.mass: lumped``): row-sum lumping of P2 gives every vertex a
  negative mass (on a straight element ``ρ ∫ N_a dV = −ρV/20`` per vertex, ``ρV/5`` per
  mid-edge node), so P2 uses HRZ lumping instead (Hinton, Rock and Zienkiewicz 1976): the
  diagonal of the consistent element mass, scaled so that it sums to the element's mass
  ``ρ V``. Every nodal mass is positive (on a straight element ``ρV/36`` per vertex and
  ``4ρV/27`` per mid-edge node).

A point of the body is attached (cables, markers) through the P2 shape functions at its
reference coordinates in its element: :meth:`QuadraticTets.point_weights` takes the element
and the barycentric coordinates of the point in the straight tetrahedron of the element's
vertices (what :mod:`softtrack_cli.mesh.locate` returns) and, in a curved element, solves
``x(ξ) = p`` for the reference coordinates by Newton's method.

Everything is vectorised over elements, a chunk at a time (no Python loop over elements).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp

from ..errors import InputError, NumericalError
from ..mesh.quadratic import CURVED_REL_TOL, LOCAL_EDGES, MidEdgeNodes, element_edges, mid_edge_nodes
from ..mesh.types import BodyMesh
from .elasticity import BlockPattern, assemble_blocks, block_pattern
from .quadrature import DEGREE_2, DEGREE_5, QuadratureRule

Progress = Callable[[str, float], None]

#: Elements per assembly chunk for P2: 100 blocks × 9 components × 8 bytes per element, so
#: 8192 elements are 59 MB of block values (and as much in temporaries).
P2_ASSEMBLY_CHUNK = 8192

#: Newton's method for the reference coordinates of a point in a curved element: stop when
#: the point is matched to this fraction of the element's longest edge.
INVERSE_MAP_REL_TOL = 1e-13
#: ... or after this many iterations (the map is a mild perturbation of an affine one: 3-4
#: iterations reach rounding).
INVERSE_MAP_MAX_ITER = 25

#: Smallest admissible ``det J`` at a quadrature point relative to the straight element's
#: ``6 V``: a curved element folded on itself has none of its shape functions meaningful.
MIN_RELATIVE_JACOBIAN = 1e-6


# --------------------------------------------------------------------------------------
# shape functions
# --------------------------------------------------------------------------------------


def shape_values(lam: np.ndarray) -> np.ndarray:
    """P2 shape functions at barycentric points.

    Parameters
    ----------
    lam : (..., 4) float
        Barycentric coordinates (summing to 1).

    Returns
    -------
    (..., 10) float
        Vertices 0–3, then the edges in VTK order; they sum to 1.
    """
    lam = np.asarray(lam, dtype=float)
    vertex = lam * (2.0 * lam - 1.0)
    edge = 4.0 * lam[..., LOCAL_EDGES[:, 0]] * lam[..., LOCAL_EDGES[:, 1]]
    return np.concatenate([vertex, edge], axis=-1)


def reference_gradients(lam: np.ndarray) -> np.ndarray:
    """Derivatives of the P2 shape functions with respect to ``ξ = (λ_1, λ_2, λ_3)``.

    Parameters
    ----------
    lam : (..., 4) float

    Returns
    -------
    (..., 10, 3) float
        ``∂N_i/∂ξ_k = ∂N_i/∂λ_k − ∂N_i/∂λ_0`` (λ taken as independent in ``∂/∂λ``).
    """
    lam = np.asarray(lam, dtype=float)
    d = np.zeros(lam.shape[:-1] + (10, 4))
    for a in range(4):
        d[..., a, a] = 4.0 * lam[..., a] - 1.0
    for k, (i, j) in enumerate(LOCAL_EDGES):
        d[..., 4 + k, i] = 4.0 * lam[..., j]
        d[..., 4 + k, j] = 4.0 * lam[..., i]
    return d[..., 1:] - d[..., :1]


# --------------------------------------------------------------------------------------
# the quadratic mesh
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class QuadraticTets:
    """A mesh of 10-node tetrahedra.

    Attributes
    ----------
    nodes : (N + Ne, 3) float, m
        The ``n_vertices`` vertices of the P1 mesh (same indices), then one node per edge
        (in the order of :attr:`MidEdgeNodes.edges`).
    tets : (E, 10) int64
        Vertices, then the edge nodes in VTK order (meshio ``tetra10``).
    n_vertices : int
    curved : (E,) bool
        Elements with a mid-edge node off its edge's midpoint (isoparametric, curved).
    fixed_nodes : (k,) int64
        Fixed vertices and fixed mid-edge nodes, in the numbering of ``nodes``.
    """

    nodes: np.ndarray
    tets: np.ndarray
    n_vertices: int
    curved: np.ndarray
    fixed_nodes: np.ndarray

    @property
    def n_nodes(self) -> int:
        """Number of nodes (vertices and mid-edge nodes)."""
        return self.nodes.shape[0]

    def jacobians(self, lam: np.ndarray, elements: slice | np.ndarray) -> np.ndarray:
        """``J = ∂x/∂ξ`` of some elements at barycentric points.

        Parameters
        ----------
        lam : (q, 4) float
        elements : slice or (c,) int

        Returns
        -------
        (c, q, 3, 3) float, ``J[e, q, i, k] = ∂x_i/∂ξ_k``
        """
        X = self.nodes[self.tets[elements]]  # (c, 10, 3)
        return np.einsum("cai,qak->cqik", X, reference_gradients(lam))

    def point_weights(self, tet_index: np.ndarray, barycentric: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nodes and shape-function weights of points of the body.

        Parameters
        ----------
        tet_index : (k,) int
            Element of each point.
        barycentric : (k, 4) float
            Barycentric coordinates of each point in the straight tetrahedron of its
            element's vertices (as :func:`softtrack_cli.mesh.locate.locate_points` returns
            them; they may be slightly outside [0, 1] for points on a face).

        Returns
        -------
        nodes : (k, 10) int64
        weights : (k, 10) float
            ``x = Σ_i weights_i X_{nodes_i}``, and a displacement field ``u`` moves the point
            by ``Σ_i weights_i u_{nodes_i}``; the weights sum to 1.
        """
        tet_index = np.asarray(tet_index, dtype=np.int64).ravel()
        lam = np.array(barycentric, dtype=float).reshape(-1, 4)
        curved = self.curved[tet_index]
        if np.any(curved):
            lam[curved] = self._reference_coordinates(tet_index[curved], lam[curved])
        return self.tets[tet_index], shape_values(lam)

    def _reference_coordinates(self, elements: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """Solve ``x(λ) = Σ_a λ⁰_a X_a`` (the straight-element point) in curved elements."""
        X = self.nodes[self.tets[elements]]  # (k, 10, 3)
        target = np.einsum("ka,kai->ki", lam, X[:, :4])
        longest = np.max(np.linalg.norm(X[:, LOCAL_EDGES[:, 1]] - X[:, LOCAL_EDGES[:, 0]], axis=2), axis=1)
        lam = lam.copy()
        for _ in range(INVERSE_MAP_MAX_ITER):
            residual = np.einsum("ka,kai->ki", shape_values(lam), X) - target
            if np.all(np.linalg.norm(residual, axis=1) <= INVERSE_MAP_REL_TOL * longest):
                return lam
            J = np.einsum("kai,kaj->kij", X, reference_gradients(lam))
            step = np.linalg.solve(J, residual[..., None])[..., 0]
            lam[:, 1:] -= step
            lam[:, 0] = 1.0 - lam[:, 1:].sum(axis=1)
        raise NumericalError(
            f"P2: the reference coordinates of {len(elements)} attached points in curved elements "
            f"did not converge in {INVERSE_MAP_MAX_ITER} Newton iterations (first element {int(elements[0])})"
        )

    def interpolate(self, tet_index: np.ndarray, barycentric: np.ndarray, field: np.ndarray) -> np.ndarray:
        """A nodal field (``n_nodes``, c) at points given as in :meth:`point_weights`, (k, c)."""
        nodes, w = self.point_weights(tet_index, barycentric)
        return np.einsum("ka,kac->kc", w, np.asarray(field)[nodes])


def quadratic_tets(
    nodes: np.ndarray, tets: np.ndarray, fixed_nodes: np.ndarray, mid_edge: MidEdgeNodes | None = None
) -> QuadraticTets:
    """The 10-node mesh of a P1 mesh and its mid-edge nodes.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int
        Positively oriented.
    fixed_nodes : (k,) int
        Fixed vertices.
    mid_edge : MidEdgeNodes, optional
        From ``mesh``; default: straight midpoints, an edge fixed when both ends are.

    Returns
    -------
    QuadraticTets

    Raises
    ------
    InputError
        Mid-edge nodes of another mesh.
    """
    nodes = np.asarray(nodes, dtype=float)
    tets = np.asarray(tets, dtype=np.int64)
    if mid_edge is None:
        mid_edge = mid_edge_nodes(nodes, tets, fixed_nodes)
    tet_edges = element_edges(tets, mid_edge.edges)
    n = len(nodes)
    all_nodes = np.vstack([nodes, np.asarray(mid_edge.points, dtype=float)])
    tets10 = np.hstack([tets, n + tet_edges])
    X = all_nodes[tets10]
    mid = 0.5 * (X[:, LOCAL_EDGES[:, 0]] + X[:, LOCAL_EDGES[:, 1]])
    length = np.linalg.norm(X[:, LOCAL_EDGES[:, 1]] - X[:, LOCAL_EDGES[:, 0]], axis=2)
    curved = np.any(np.linalg.norm(X[:, 4:] - mid, axis=2) > CURVED_REL_TOL * length, axis=1)
    fixed = np.unique(np.concatenate([np.asarray(fixed_nodes, np.int64), n + np.asarray(mid_edge.fixed, np.int64)]))
    return QuadraticTets(all_nodes, tets10, n, curved, fixed)


def body_quadratic_tets(body: BodyMesh) -> QuadraticTets:
    """:func:`quadratic_tets` of a body, with its own mid-edge nodes when ``mesh`` made them."""
    return quadratic_tets(body.nodes, body.tets, body.fixed_nodes, body.mid_edge)


# --------------------------------------------------------------------------------------
# element geometry and assembly
# --------------------------------------------------------------------------------------


def element_geometry(
    qt: QuadraticTets, rule: QuadratureRule, elements: slice
) -> tuple[np.ndarray, np.ndarray]:
    """Physical gradients of the shape functions and quadrature weights of some elements.

    Parameters
    ----------
    qt : QuadraticTets
    rule : QuadratureRule
    elements : slice

    Returns
    -------
    grads : (c, q, 10, 3) float, 1/m
        ``∇N_i`` at each quadrature point.
    wdet : (c, q) float, m³
        ``w_q det J / 6``: the volume each quadrature point stands for.

    Raises
    ------
    InputError
        An element whose Jacobian is not positive at a quadrature point (inverted, or a
        curved element folded on itself).
    """
    J = qt.jacobians(rule.points, elements)  # (c, q, 3, 3)
    det = np.linalg.det(J)
    X = qt.nodes[qt.tets[elements, :4]]
    det_straight = np.abs(np.linalg.det(X[:, 1:] - X[:, :1]))  # 6 V of the straight element
    bad = ~(det > MIN_RELATIVE_JACOBIAN * det_straight[:, None])
    if np.any(bad):
        start = elements.start or 0
        e = start + int(np.flatnonzero(bad.any(axis=1))[0])
        raise InputError(
            f"mesh: P2 element {e} (vertices {qt.tets[e, :4].tolist()}) has a non-positive Jacobian "
            f"at a quadrature point ({int(bad.any(axis=1).sum())} such elements): inverted, or curved "
            "so much that it folds"
        )
    inv = np.linalg.inv(J)
    dN = reference_gradients(rule.points)  # (q, 10, 3)
    grads = np.einsum("qak,cqkj->cqaj", dN, inv)
    return grads, det * rule.weights[None, :] / 6.0


def _per_element(value: float | np.ndarray, n: int, name: str, check: Callable[[np.ndarray], np.ndarray], what: str):
    arr = np.broadcast_to(np.asarray(value, dtype=float), (n,))
    if np.any(~check(arr)):
        raise ValueError(f"{name} must be {what} everywhere")
    return arr


def assemble_stiffness_p2(
    qt: QuadraticTets,
    young_modulus: float | np.ndarray,
    poisson_ratio: float | np.ndarray,
    *,
    pattern: BlockPattern | None = None,
    progress: Progress | None = None,
) -> sp.csr_matrix:
    """Assemble the unconstrained P2 elasticity stiffness ``K`` (method.md §2b).

    Parameters
    ----------
    qt : QuadraticTets
    young_modulus : float or (E,) float, Pa
    poisson_ratio : float or (E,) float
    pattern : BlockPattern, optional
        :func:`softtrack_cli.fem.elasticity.block_pattern` of ``qt.tets``.
    progress : callable, optional

    Returns
    -------
    K : (3 n_nodes, 3 n_nodes) csr_matrix, N/m
        DOF ``3 * node + axis``; symmetric positive semi-definite, kernel the rigid motions.
    """
    n_el = len(qt.tets)
    E = _per_element(young_modulus, n_el, "young_modulus", lambda a: a > 0, "> 0 Pa")
    nu = _per_element(poisson_ratio, n_el, "poisson_ratio", lambda a: (a > -1) & (a < 0.5), "in (-1, 0.5)")
    lam_all = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    mu_all = E / (2.0 * (1.0 + nu))
    pattern = pattern if pattern is not None else block_pattern(qt.tets, qt.n_nodes)

    def blocks(chunk: slice) -> np.ndarray:
        g, w = element_geometry(qt, DEGREE_2, chunk)  # (c, q, 10, 3), (c, q)
        c, q = w.shape
        gw = (g * w[:, :, None, None]).reshape(c, q, 30)
        outer = np.matmul(gw.transpose(0, 2, 1), g.reshape(c, q, 30)).reshape(c, 10, 3, 10, 3)
        outer = outer.transpose(0, 1, 3, 2, 4)  # [e, a, b, i, j] = ∫ ∂_i N_a ∂_j N_b
        dot = np.einsum("eabii->eab", outer)[:, :, :, None, None]
        lam = lam_all[chunk][:, None, None, None, None]
        mu = mu_all[chunk][:, None, None, None, None]
        out = lam * outer + mu * np.swapaxes(outer, 3, 4) + mu * dot * np.eye(3)
        return out.reshape(c, 100, 3, 3)

    return assemble_blocks(
        pattern, blocks, n_el, progress=progress, label="assembling P2 stiffness", chunk_size=P2_ASSEMBLY_CHUNK
    )


def element_masses_p2(qt: QuadraticTets, density: float | np.ndarray, elements: slice) -> np.ndarray:
    """Consistent scalar element mass matrices ``ρ ∫ N_a N_b dV``, (c, 10, 10), kg."""
    _, w = element_geometry(qt, DEGREE_5, elements)
    rho = np.broadcast_to(np.asarray(density, dtype=float), (len(qt.tets),))[elements]
    N = shape_values(DEGREE_5.points)  # (q, 10)
    return np.einsum("eq,qa,qb->eab", w * rho[:, None], N, N)


def element_volumes_p2(qt: QuadraticTets) -> np.ndarray:
    """Volumes of the (possibly curved) elements, (E,) m³, by the degree-5 rule."""
    out = np.empty(len(qt.tets))
    for start in range(0, len(qt.tets), P2_ASSEMBLY_CHUNK):
        chunk = slice(start, min(start + P2_ASSEMBLY_CHUNK, len(qt.tets)))
        out[chunk] = element_geometry(qt, DEGREE_5, chunk)[1].sum(axis=1)
    return out


def assemble_mass_p2(
    qt: QuadraticTets,
    density: float | np.ndarray,
    *,
    lumped: bool = False,
    pattern: BlockPattern | None = None,
    progress: Progress | None = None,
) -> sp.csr_matrix:
    """Assemble the unconstrained P2 mass matrix: consistent, or HRZ-lumped (module docstring).

    Parameters
    ----------
    qt : QuadraticTets
    density : float or (E,) float, kg/m³
    lumped : bool
        HRZ lumping (diagonal, positive) instead of the consistent mass.
    pattern : BlockPattern, optional
    progress : callable, optional

    Returns
    -------
    M : (3 n_nodes, 3 n_nodes) csr_matrix, kg
        ``1ᵀ M_x 1 = ρ V`` per direction, either way.
    """
    n_el = len(qt.tets)
    _per_element(density, n_el, "density", lambda a: a > 0, "> 0 kg/m^3")
    eye = np.eye(3)
    if lumped:
        node_mass = np.zeros(qt.n_nodes)
        for start in range(0, n_el, P2_ASSEMBLY_CHUNK):
            chunk = slice(start, min(start + P2_ASSEMBLY_CHUNK, n_el))
            m = element_masses_p2(qt, density, chunk)
            diag = np.einsum("eaa->ea", m)
            scaled = diag * (m.sum(axis=(1, 2)) / diag.sum(axis=1))[:, None]
            node_mass += np.bincount(qt.tets[chunk].ravel(), weights=scaled.ravel(), minlength=qt.n_nodes)
            if progress is not None:
                progress("assembling P2 lumped mass", chunk.stop / n_el)
        return sp.diags(np.repeat(node_mass, 3)).tocsr()
    pattern = pattern if pattern is not None else block_pattern(qt.tets, qt.n_nodes)

    def blocks(chunk: slice) -> np.ndarray:
        m = element_masses_p2(qt, density, chunk).reshape(-1, 100)
        return m[:, :, None, None] * eye

    return assemble_blocks(
        pattern, blocks, n_el, progress=progress, label="assembling P2 mass", chunk_size=P2_ASSEMBLY_CHUNK
    )
