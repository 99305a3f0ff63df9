"""P1 linear elasticity on tetrahedra: the stiffness ``K`` of method.md §2.

``K = ∂F/∂q`` of the linearised model (42), (50) for a linear-elastic, isotropic material
with Young's modulus ``E_Y`` and Poisson ratio ``ν`` (Lamé ``λ, μ``). On a P1 tetrahedron of
volume ``V`` with barycentric gradients ``g_a`` (a = 0..3) the strain is constant and the
3×3 block coupling node ``a`` to node ``b`` is

    K_ab[i, j] = V (λ g_a,i g_b,j + μ g_a,j g_b,i + μ δ_ij g_a·g_b).

Assembly is vectorised: the node-pair sparsity pattern is built once (shared with the mass
matrix), and the 9 components of the element blocks are accumulated into it with
``numpy.bincount``, a chunk of elements at a time so that memory stays bounded (a 100k-node,
550k-tet mesh never holds its 80 M element entries at once). The result is converted once
from 3×3-block (BSR) to CSR. DOF ``3 * node + axis`` is the global numbering; fixed DOFs
are eliminated afterwards with :func:`restrict`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp

from ..errors import InputError

#: Elements per assembly chunk: 65536 tets make 16 block entries × 9 components of float64
#: (75 MB of work arrays), which keeps peak memory low at 600k tets without slowing numpy.
ASSEMBLY_CHUNK = 65536

#: Smallest admissible relative element volume ``V / h³`` (h the longest edge); below it
#: the element is degenerate and its gradients meaningless.
MIN_RELATIVE_VOLUME = 1e-12

Progress = Callable[[str, float], None]


def lame_parameters(young_modulus: float, poisson_ratio: float) -> tuple[float, float]:
    """Lamé parameters of an isotropic material.

    Parameters
    ----------
    young_modulus : float, Pa
        ``E_Y > 0``.
    poisson_ratio : float
        ``-1 < ν < 1/2``.

    Returns
    -------
    lam, mu : float, Pa
        ``λ = E ν / ((1 + ν)(1 − 2ν))``, ``μ = E / (2 (1 + ν))``.

    Raises
    ------
    ValueError
        Outside the admissible ranges.
    """
    if not young_modulus > 0:
        raise ValueError(f"young_modulus must be > 0 Pa, got {young_modulus}")
    if not -1.0 < poisson_ratio < 0.5:
        raise ValueError(f"poisson_ratio must be in (-1, 0.5), got {poisson_ratio}")
    lam = young_modulus * poisson_ratio / ((1.0 + poisson_ratio) * (1.0 - 2.0 * poisson_ratio))
    mu = young_modulus / (2.0 * (1.0 + poisson_ratio))
    return lam, mu


def shape_gradients(nodes: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Volumes and barycentric gradients of P1 tetrahedra.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int

    Returns
    -------
    grads : (E, 4, 3) float, 1/m
        ``grads[e, a]`` is the (constant) gradient of the hat function of local node ``a``;
        ``Σ_a grads[e, a] = 0`` and ``Σ_a x_a ⊗ grads[e, a] = I``.
    volumes : (E,) float, m³
        Positive.

    Raises
    ------
    InputError
        If a tetrahedron is inverted or degenerate (names the first one).
    """
    x = nodes[tets]
    edges = x[:, 1:, :] - x[:, :1, :]  # rows: x_k - x_0, k = 1..3
    det = np.linalg.det(edges)
    volumes = det / 6.0
    longest = np.sqrt(np.max(np.sum(edges**2, axis=2), axis=1))
    bad = volumes <= MIN_RELATIVE_VOLUME * longest**3
    if np.any(bad):
        e = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"mesh: tetrahedron {e} (nodes {tets[e].tolist()}) has volume {volumes[e]:.3e} m^3; "
            f"{int(bad.sum())} tetrahedra are inverted or degenerate (every signed volume must be > 0)"
        )
    inv = np.linalg.inv(edges)  # (E, 3, 3); grad of ξ_k is column k of inv
    grads = np.empty((len(tets), 4, 3))
    grads[:, 1:, :] = np.transpose(inv, (0, 2, 1))
    grads[:, 0, :] = -grads[:, 1:, :].sum(axis=1)
    return grads, volumes


@dataclass(frozen=True)
class BlockPattern:
    """The node-pair sparsity pattern of a mesh, shared by ``K`` and ``M``.

    Attributes
    ----------
    n_nodes : int
    indptr : (N+1,) int64
        Block-row pointers (CSR at the node level).
    indices : (nnzb,) int32
        Block-column indices, sorted within each row.
    positions : (E, k²) int64
        ``positions[e, k a + b]`` is the index of the block (tets[e, a], tets[e, b]), for
        elements of ``k`` nodes (4 for P1, 10 for P2).
    """

    n_nodes: int
    indptr: np.ndarray
    indices: np.ndarray
    positions: np.ndarray

    @property
    def nnz_blocks(self) -> int:
        """Number of stored 3×3 blocks."""
        return len(self.indices)


def block_pattern(tets: np.ndarray, n_nodes: int) -> BlockPattern:
    """Build the node-pair pattern of a tetrahedral mesh.

    Parameters
    ----------
    tets : (E, k) int
        ``k`` nodes per element (4 for P1, 10 for P2).
    n_nodes : int

    Returns
    -------
    BlockPattern
    """
    tets = np.asarray(tets, dtype=np.int64)
    k = tets.shape[1]
    rows = np.repeat(tets, k, axis=1).ravel()  # a-major: (a, b) -> k a + b
    cols = np.tile(tets, (1, k)).ravel()
    keys = rows * n_nodes + cols
    unique, inverse = np.unique(keys, return_inverse=True)
    block_rows = unique // n_nodes
    indices = (unique % n_nodes).astype(np.int32)
    indptr = np.zeros(n_nodes + 1, dtype=np.int64)
    np.cumsum(np.bincount(block_rows, minlength=n_nodes), out=indptr[1:])
    return BlockPattern(n_nodes, indptr, indices, inverse.reshape(len(tets), k * k))


def assemble_blocks(
    pattern: BlockPattern,
    block_values: Callable[[slice], np.ndarray],
    n_elements: int,
    *,
    progress: Progress | None = None,
    label: str = "assembling",
    chunk_size: int = ASSEMBLY_CHUNK,
) -> sp.csr_matrix:
    """Accumulate element 3×3 blocks into the global matrix.

    Parameters
    ----------
    pattern : BlockPattern
    block_values : callable
        ``block_values(chunk)`` returns ``(c, k², 3, 3)`` float: the blocks of the elements
        ``chunk`` (a slice), local pair ``(a, b)`` at index ``k a + b``.
    n_elements : int
    progress : callable, optional
        ``progress(message, fraction)``.
    label : str
        Message passed to ``progress``.
    chunk_size : int
        Elements per chunk (fewer for elements with more nodes, to bound memory).

    Returns
    -------
    (3N, 3N) csr_matrix
        Global DOF ``3 * node + axis``.
    """
    nnzb = pattern.nnz_blocks
    data = np.zeros((9, nnzb))
    for start in range(0, n_elements, chunk_size):
        chunk = slice(start, min(start + chunk_size, n_elements))
        values = block_values(chunk).reshape(-1, 9)
        pos = pattern.positions[chunk].ravel()
        for comp in range(9):
            data[comp] += np.bincount(pos, weights=values[:, comp], minlength=nnzb)
        if progress is not None:
            progress(label, chunk.stop / n_elements)
    n = 3 * pattern.n_nodes
    bsr = sp.bsr_matrix(
        (data.T.reshape(nnzb, 3, 3), pattern.indices, pattern.indptr), shape=(n, n)
    )
    out = bsr.tocsr()
    out.sort_indices()
    return out


def assemble_stiffness(
    nodes: np.ndarray,
    tets: np.ndarray,
    young_modulus: float | np.ndarray,
    poisson_ratio: float | np.ndarray,
    *,
    pattern: BlockPattern | None = None,
    gradients: tuple[np.ndarray, np.ndarray] | None = None,
    progress: Progress | None = None,
) -> sp.csr_matrix:
    """Assemble the unconstrained P1 elasticity stiffness ``K`` (method.md §2).

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int
        Positively oriented.
    young_modulus : float or (E,) float, Pa
    poisson_ratio : float or (E,) float
    pattern : BlockPattern, optional
        Reuse a pattern built by :func:`block_pattern`.
    gradients : (grads, volumes), optional
        Reuse :func:`shape_gradients`.
    progress : callable, optional

    Returns
    -------
    K : (3N, 3N) csr_matrix, N/m
        Symmetric positive semi-definite; its kernel is the six rigid motions.
    """
    E = np.broadcast_to(np.asarray(young_modulus, dtype=float), (len(tets),))
    nu = np.broadcast_to(np.asarray(poisson_ratio, dtype=float), (len(tets),))
    if np.any(~(E > 0)):
        raise ValueError("young_modulus must be > 0 Pa everywhere")
    if np.any(~((nu > -1.0) & (nu < 0.5))):
        raise ValueError("poisson_ratio must be in (-1, 0.5) everywhere")
    lam_all = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    mu_all = E / (2.0 * (1.0 + nu))
    grads, volumes = gradients if gradients is not None else shape_gradients(nodes, tets)
    if pattern is None:
        pattern = block_pattern(tets, len(nodes))

    def blocks(chunk: slice) -> np.ndarray:
        g = grads[chunk]
        v = volumes[chunk]
        lam = (lam_all[chunk] * v)[:, None, None, None, None]
        mu = (mu_all[chunk] * v)[:, None, None, None, None]
        outer = g[:, :, None, :, None] * g[:, None, :, None, :]  # [e, a, b, i, j] = g_ai g_bj
        dot = np.einsum("eak,ebk->eab", g, g)[:, :, :, None, None]
        out = lam * outer + mu * np.swapaxes(outer, 3, 4)  # μ g_aj g_bi
        out += mu * dot * np.eye(3)
        return out.reshape(len(v), 16, 3, 3)

    return assemble_blocks(pattern, blocks, len(tets), progress=progress, label="assembling stiffness")


def free_dofs_from_fixed_nodes(n_nodes: int, fixed_nodes: np.ndarray) -> np.ndarray:
    """Indices of the free DOFs ``3 * node + axis`` once fixed nodes are clamped.

    Parameters
    ----------
    n_nodes : int
    fixed_nodes : (k,) int
        Dirichlet nodes (all three axes fixed).

    Returns
    -------
    (3 (N − k),) int64
        Sorted.
    """
    free = np.ones(n_nodes, dtype=bool)
    fixed_nodes = np.asarray(fixed_nodes, dtype=np.int64)
    if fixed_nodes.size and (fixed_nodes.min() < 0 or fixed_nodes.max() >= n_nodes):
        raise InputError(f"mesh: fixed node index out of range [0, {n_nodes})")
    free[fixed_nodes] = False
    return (3 * np.flatnonzero(free)[:, None] + np.arange(3)[None, :]).ravel().astype(np.int64)


def restrict(matrix: sp.spmatrix, free_dofs: np.ndarray) -> sp.csr_matrix:
    """Eliminate fixed DOFs: keep the rows and columns ``free_dofs``.

    Parameters
    ----------
    matrix : (3N, 3N) sparse
    free_dofs : (n,) int

    Returns
    -------
    (n, n) csr_matrix
    """
    A = sp.csr_matrix(matrix)
    out = A[free_dofs][:, free_dofs].tocsr()
    out.sort_indices()
    return out
