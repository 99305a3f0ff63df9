"""The robot's nonlinear mechanics: corotational P1 elasticity, cables with their geometry,
gravity, and the outputs of the deformed body (method.md §10).

Kinematics. ``u`` (n,) are the free-DOF displacements from the rest shape (fixed nodes stay
at rest); node positions are ``x = X + u``. A P1 tetrahedron with rest barycentric gradients
``g_a`` (``Σ_a g_a = 0``, ``Σ_a X_a ⊗ g_a = I``) has the constant deformation gradient ::

    F = I + Σ_a u_a ⊗ g_a.                                                             (61)

Element rotation. ``R`` is the orthogonal factor of the polar decomposition ``F = R S``
(``S`` symmetric positive definite), computed for all elements at once by Newton's iteration
``X ← ½ (ζ X + ζ⁻¹ X⁻ᵀ)``, ``ζ = |det X|^(−1/3)``, from ``X = F`` (:func:`polar_rotations`;
the inverse transpose is the cofactor matrix over the determinant, written out per entry on
arrays of all elements). It converges quadratically in the distance of the singular values
from 1, i.e. in the strain, whatever the rotation: three iterations at 1 % strain. SOFA's
``TetrahedronFEMForceField`` (``method="polar"``) takes the polar factor of the element's
*edge matrix* instead (rows ``x_b − x_a``), composed with that of its rest edge matrix; both
give the same rotation for a rigid motion and differ, once the element deforms, by a
rotation of the order of the strain, zero for a regular tetrahedron. The rotation of ``F``
makes the force below the exact gradient of an energy; SOFA's is not.

Inverted elements. Where ``det F ≤ SVD_DET_MIN`` (inverted, or nearly flat: SOFA's ``svd``
method uses the same threshold), ``R`` comes from the singular value decomposition
``F = U Σ Vᵀ`` with the sign of the singular vector of the smallest singular value flipped
when ``det(U Vᵀ) < 0``, so that ``R = U diag(1, 1, ±1) Vᵀ`` stays a rotation and
``S = Rᵀ F`` is symmetric with one negative eigenvalue (SOFA's ``svd`` method). Such an
element still pushes back towards its rest shape; the count is reported
(:attr:`ElementState.n_inverted`) so that a caller can say how often it happened.

Internal force and energy. With the strain ``ε = S − I = sym(Rᵀ F) − I`` and the
linear-elastic stress ``σ = λ tr(ε) I + 2μ ε`` ::

    f_a = V R σ g_a  =  (R K_e (Rᵀ x − X))_a,       W = Σ_e V (½ λ tr(ε)² + μ ε:ε).      (62)

(``K_e`` the element's linear stiffness of method.md §2; ``Rᵀx − X`` has the gradient
``RᵀF − I``, whose symmetric part is ``ε``.) ``f = ∂W/∂u`` exactly: the variation of ``R``
contributes ``V σ : (Ω S)`` with ``Ω = Rᵀ dR`` skew, and ``σ S`` is symmetric because ``σ``
is a polynomial in ``S`` (isotropic material), so the contraction with a skew matrix vanishes.
At rest ``R = I`` and (62) is the linear force ``K u``.

Tangents. The rotated stiffness (what SOFA assembles) ``K_R = Σ_e R K_e Rᵀ``: its element
blocks are those of ``K_e`` with the gradients ``R g_a``. The consistent tangent
``K_T = ∂f/∂u`` adds the derivative of ``R``: ``dR = R [ω]×`` with
``(tr S · I − S) ω = Σ_b g_b × (Rᵀ dx_b)``, the axial vector of ``Rᵀ dF − dFᵀ R = Ω S + S Ω``,
and ::

    df_a = V R ([ω]× σ + C : sym(Rᵀ dF − [ω]× S)) g_a.                                  (63)

``K_T`` is symmetric (the Hessian of W); ``K_T = K_R`` at rest.

Damping. Rayleigh damping ``D(u) = a_M M + a_K K_R(u)``: the stiffness part uses the rotated
stiffness of the current shape, as SOFA's Rayleigh stiffness uses the force field's current
tangent. The rest ``K`` would damp the rigid rotation of a deflected part
(``K (ω × x) ≠ 0`` once ``x`` is rotated; at 30° that is half the elastic force of the same
velocity), ``K_R(u)`` does not to within the strain; at rest both are the linear model's
``D = a_M M + a_K K``. ``K_R(u) v = Σ_e V R σ(sym(Rᵀ ∇v)) g_a`` with ``∇v = Σ_a v_a ⊗ g_a``
(:meth:`CorotationalElasticity.forces`).

Cables (SoftRobots ``CableConstraint``). Cable ``i`` is the polyline through its fixed
pulling point and its attached points ``p_j(u) = p_j + Σ_a β_ja u_a`` (barycentric in their
tetrahedra, as for ``H`` in :mod:`.cables`); its length ``ℓ_i(u) = Σ_s ‖d_s(u)‖`` over its
segments ``d_s = p_{j+1} − p_j`` and its shortening from rest ``δ_i = ℓ_i(X) − ℓ_i(u)``. The
tension ``λ_i`` pulls: its force on the nodes is ``−λ_i ∂ℓ_i/∂u = λ_i H_i(u)ᵀ`` with
``H(u) = −∂ℓ/∂u`` along the current segment directions (work ``λ`` × shortening; ``H(X)`` is
method.md §2's ``H``), and its stiffness ``λ_i ∂²ℓ_i/∂u² = λ_i Σ_s Dᵀ (I − t tᵀ)/‖d_s‖ D``
(``t`` the segment's unit direction, ``D`` the segment's map from ``u``) is positive
semidefinite: a taut cable stiffens the body sideways.

Gravity. A uniform body force ``ρ g`` gives the P1 nodal loads ``ρ V g / 4`` per element
node (:func:`gravity_load`), for the consistent and the lumped mass alike.

Statics. The body is at rest where ``r(u) = f(u) − H(u)ᵀ λ − f_g = 0``;
:func:`solve_equilibrium` finds it by Newton's method with ``K_T + Σ λ_i ∂²ℓ_i/∂u²``
(quadratic convergence) and load continuation when a full step fails.

Everything here is vectorised over elements (and over ``k`` columns of displacements at
once): no Python loop runs over elements or nodes. Every cell's ``∇u`` is one sparse
product with the gradient operator ``B`` (9 P, n), built once; the nodal forces are one
product with ``Bᵀ``; an element's tangent is one batched product that sums over its cells.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.sparse as sp

from ..errors import InputError, NumericalError
from ..mesh.types import BodyMesh
from .cables import attach_cable
from .elasticity import shape_gradients
from .types import MechanicalModel, as_columns

#: Newton's polar iteration stops when no entry of ``X`` changed by more than this in the
#: last iteration: the iteration is quadratic, so the result is then orthogonal to rounding
#: (the next change would be ~1e-26).
POLAR_TOL: float = 1e-13

#: At most this many polar iterations. With determinant scaling, Newton's iteration reaches
#: 1e-13 from a condition number of 10^6 in about nine; more means a degenerate element.
POLAR_MAX_ITER: int = 30

#: Elements with ``det F`` at or below this take the SVD route (inverted or nearly flat:
#: SOFA's ``svd`` method switches at the same value). Above it Newton's iteration from ``F``
#: is well conditioned.
SVD_DET_MIN: float = 1e-6

#: Static Newton (equilibrium): converged when ``‖r‖ ≤ STATIC_RTOL · max(‖f_load‖, ‖f(u)‖)``:
#: the residual is then at the rounding of the force sums (~1e-13 of their size, measured).
STATIC_RTOL: float = 1e-10

#: Static Newton: at most this many iterations per load increment (quadratic convergence
#: reaches ``STATIC_RTOL`` in 3–6 from the previous increment).
STATIC_MAX_ITER: int = 25

#: Static Newton: load increments halve at most this many times before the equilibrium is
#: declared not found (a load factor step of 2^-12).
STATIC_MAX_HALVINGS: int = 12

#: Static Newton: the line search gives up below this fraction of the Newton step.
STATIC_MIN_STEP: float = 1.0 / 1024

#: Static Newton: Armijo's sufficient-decrease constant for the potential (the usual 1e-4).
STATIC_ARMIJO: float = 1e-4


# ----------------------------------------------------------------------------------------
# Batched 3×3 polar decomposition
# ----------------------------------------------------------------------------------------
def _cofactor(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cofactor matrix ``det(X) X⁻ᵀ`` and determinant of (3, 3, P) matrices."""
    a, b, c = X[0]
    d, e, f = X[1]
    g, h, i = X[2]
    C = np.empty_like(X)
    np.multiply(e, i, out=C[0, 0]); C[0, 0] -= f * h
    np.multiply(f, g, out=C[0, 1]); C[0, 1] -= d * i
    np.multiply(d, h, out=C[0, 2]); C[0, 2] -= e * g
    np.multiply(c, h, out=C[1, 0]); C[1, 0] -= b * i
    np.multiply(a, i, out=C[1, 1]); C[1, 1] -= c * g
    np.multiply(b, g, out=C[1, 2]); C[1, 2] -= a * h
    np.multiply(b, f, out=C[2, 0]); C[2, 0] -= c * e
    np.multiply(c, d, out=C[2, 1]); C[2, 1] -= a * f
    np.multiply(a, e, out=C[2, 2]); C[2, 2] -= b * d
    det = a * C[0, 0] + b * C[0, 1] + c * C[0, 2]
    return C, det


def determinants(F: np.ndarray) -> np.ndarray:
    """``det F`` of (3, 3, P) matrices, (P,)."""
    return _cofactor(F)[1]


def polar_rotations(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations ``R`` of ``F = R S`` for a stack of 3×3 matrices (module notes).

    Parameters
    ----------
    F : (3, 3, ...) float
        Deformation gradients, component-major (``F[i, j]`` is the array of entry ``(i, j)``
        over all elements and columns).

    Returns
    -------
    R : (3, 3, ...) float
        Proper rotations (``det R = +1``). For ``det F > SVD_DET_MIN`` the orthogonal polar
        factor; otherwise from the SVD with the smallest singular value's sign flipped
        (SOFA's ``svd`` method).
    det : (...) float
        ``det F``.

    Raises
    ------
    NumericalError
        Newton's iteration did not settle in ``POLAR_MAX_ITER`` iterations (non-finite ``F``).
    """
    F = np.asarray(F, dtype=float)
    shape = F.shape
    F = F.reshape(3, 3, -1)
    _, det = _cofactor(F)
    if not np.all(np.isfinite(det)):
        bad = int(np.flatnonzero(~np.isfinite(det))[0])
        raise NumericalError(f"polar decomposition: element {bad} has a non-finite deformation gradient")
    good = det > SVD_DET_MIN
    R = np.empty_like(F)
    if np.all(good):
        X = F.copy()
        idx = None
    else:
        idx = np.flatnonzero(good)
        X = F[:, :, idx]
    det_x = det if idx is None else det[idx]
    if X.shape[2]:
        for it in range(POLAR_MAX_ITER):
            if it:
                C, det_x = _cofactor(X)
            else:
                C, _ = _cofactor(X)
            zeta = np.cbrt(det_x) ** -1.0  # determinant scaling (det X > 0 throughout)
            C *= 0.5 / (zeta * det_x)
            X_new = X * (0.5 * zeta)
            X_new += C
            change = float(np.max(np.abs(X_new - X)))
            X = X_new
            if change <= POLAR_TOL:
                break
        else:
            raise NumericalError(
                f"polar decomposition: Newton's iteration did not settle in {POLAR_MAX_ITER} "
                f"iterations (last change {change:.2e})")
    if idx is None:
        R = X
    else:
        R[:, :, idx] = X
        bad = np.flatnonzero(~good)
        U, _, Vt = np.linalg.svd(np.moveaxis(F[:, :, bad], 2, 0))
        flip = np.linalg.det(U) * np.linalg.det(Vt) < 0
        U[flip, :, 2] *= -1.0  # the smallest singular value is the last
        R[:, :, bad] = np.moveaxis(U @ Vt, 0, 2)
    return R.reshape(shape), det.reshape(shape[2:])


# ----------------------------------------------------------------------------------------
# Corotational elasticity
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ElementState:
    """Element kinematics at one displacement field, ``k`` columns.

    Attributes
    ----------
    F : (3, 3, E, k) float
        Deformation gradients (61).
    R : (3, 3, E, k) float
        Rotations (module notes).
    det : (E, k) float
        ``det F``.
    """

    F: np.ndarray
    R: np.ndarray
    det: np.ndarray

    @property
    def n_inverted(self) -> int:
        """Elements (over all columns) with ``det F ≤ 0``."""
        return int(np.count_nonzero(self.det <= 0.0))

    def strain(self) -> np.ndarray:
        """``ε = sym(RᵀF) − I``, (3, 3, E, k)."""
        return _sym_minus_identity(_mm(self.R, self.F, transpose_a=True))


def _elementwise(x: np.ndarray, E: int) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return np.broadcast_to(x, (E,)).copy() if x.ndim == 0 else x


def _mm(A: np.ndarray, B: np.ndarray, transpose_a: bool = False) -> np.ndarray:
    """``A B`` (or ``Aᵀ B``) of component-major (3, 3, ...) arrays, entry by entry."""
    shape = (3, 3) + np.broadcast_shapes(A.shape[2:], B.shape[2:])
    out = np.empty(shape)
    for i in range(3):
        for j in range(3):
            if transpose_a:
                a0, a1, a2 = A[0, i], A[1, i], A[2, i]
            else:
                a0, a1, a2 = A[i, 0], A[i, 1], A[i, 2]
            o = out[i, j]
            np.multiply(a0, B[0, j], out=o)
            o += a1 * B[1, j]
            o += a2 * B[2, j]
    return out


def _sym_minus_identity(S: np.ndarray) -> np.ndarray:
    """``sym(S) − I`` of (3, 3, ...) arrays."""
    eps = np.empty_like(S)
    for i in range(3):
        eps[i, i] = S[i, i] - 1.0
        for j in range(i + 1, 3):
            eps[i, j] = 0.5 * (S[i, j] + S[j, i])
            eps[j, i] = eps[i, j]
    return eps


def _sym(S: np.ndarray) -> np.ndarray:
    """``sym(S)`` of (3, 3, ...) arrays."""
    out = np.empty_like(S)
    for i in range(3):
        out[i, i] = S[i, i]
        for j in range(i + 1, 3):
            out[i, j] = 0.5 * (S[i, j] + S[j, i])
            out[j, i] = out[i, j]
    return out


@dataclass(frozen=True, eq=False)
class CorotationalElasticity:
    """Corotational linear elasticity of a body on its free DOFs (module notes, (61)–(63)),
    P1 or P2.

    The kernels work on *integration cells*: a P1 element is one cell (its constant ``F``,
    weight ``V``, gradients ``g_a`` of its 4 nodes); a P2 element is the 4 cells of the
    degree-2 rule its linear stiffness is integrated with (:data:`.quadrature.DEGREE_2`),
    each with its own ``F_q``, weight ``w_q det J_q / 6`` and gradients ``∇N_a(ξ_q)`` of its
    10 nodes (method.md §10b). Every formula of (61)–(63) holds per cell with ``g_a`` replaced
    by the cell's gradients; the element's force, energy and tangents are the sums over its
    cells.

    Build it with :meth:`from_mesh` (P1) or :meth:`from_quadratic` (P2). Cell arrays are
    component-major (the (P,) array of each component), so that every kernel is a few dozen
    whole-array operations.

    Attributes
    ----------
    tets : (E, n_a) int64
        Elements (``n_a`` = 4 for P1, 10 for P2).
    free_dofs : (n,) int64
        Global DOFs ``3 node + axis`` that move.
    n_nodes : int
    gradients : (P, n_a, 3) float, 1/m
        Rest shape-function gradients of every cell (``P = E`` for P1, ``4 E`` for P2, cells
        of one element consecutive).
    volumes : (P,) float, m³
        The volume each cell stands for (its quadrature weight).
    lam, mu : (P,) float, Pa
        Lamé parameters of each cell's element.
    gradient_operator : (9 P, n) csr_matrix, 1/m
        ``B``: ``(B @ u).reshape(3, 3, P)[i, j]`` is ``∂u_i/∂X_j`` of every cell,
        ``Σ_a u_(a, i) g_a,j`` (fixed DOFs contribute nothing); ``Bᵀ`` applied to the
        volume-weighted first Piola stresses ``V P`` sums the cell nodal forces ``V P g_a``
        into the free DOFs (the internal force (62) is ``Bᵀ (V R σ)``).
    cells_per_element : int
        1 (P1) or 4 (P2).
    """

    tets: np.ndarray
    free_dofs: np.ndarray
    n_nodes: int
    gradients: np.ndarray
    volumes: np.ndarray
    lam: np.ndarray
    mu: np.ndarray
    gradient_operator: sp.csr_matrix
    cells_per_element: int = 1

    @classmethod
    def from_mesh(cls, nodes: np.ndarray, tets: np.ndarray, free_dofs: np.ndarray,
                  young_modulus: float | np.ndarray, poisson_ratio: float | np.ndarray
                  ) -> "CorotationalElasticity":
        """Element data and the gradient operator of a P1 mesh.

        Parameters
        ----------
        nodes : (N, 3) float, m
        tets : (E, 4) int
            Positively oriented P1 tetrahedra (four nodes each).
        free_dofs : (n,) int
        young_modulus : float or (E,) float, Pa
        poisson_ratio : float or (E,) float

        Raises
        ------
        InputError
            Elements that are not 4-node tetrahedra, inverted or degenerate elements.
        ValueError
            Out-of-range material parameters.
        """
        nodes = np.asarray(nodes, dtype=float)
        tets = np.asarray(tets, dtype=np.int64)
        if tets.ndim != 2 or tets.shape[1] != 4:
            raise InputError(f"corotational elasticity: P1 tetrahedra (E, 4) here (P2: from_quadratic), got "
                             f"elements of shape {tets.shape}")
        grads, volumes = shape_gradients(nodes, tets)
        return cls._build(len(nodes), tets, grads, volumes, 1, free_dofs, young_modulus, poisson_ratio)

    @classmethod
    def from_quadratic(cls, qt, free_dofs: np.ndarray, young_modulus: float | np.ndarray,
                       poisson_ratio: float | np.ndarray) -> "CorotationalElasticity":
        """Cell data and the gradient operator of a P2 mesh (method.md §10b).

        Parameters
        ----------
        qt : QuadraticTets
            The 10-node mesh (:func:`~softtrack_cli.fem.p2.body_quadratic_tets`); ``free_dofs``
            index its nodes.
        free_dofs : (n,) int
        young_modulus : float or (E,) float, Pa
        poisson_ratio : float or (E,) float

        Raises
        ------
        InputError
            An element with a non-positive Jacobian at a quadrature point.
        ValueError
            Out-of-range material parameters.
        """
        from .p2 import element_geometry
        from .quadrature import DEGREE_2

        tets = np.asarray(qt.tets, dtype=np.int64)
        E = len(tets)
        grads, wdet = element_geometry(qt, DEGREE_2, slice(0, E))  # (E, q, 10, 3), (E, q)
        q = wdet.shape[1]
        return cls._build(qt.n_nodes, tets, grads.reshape(E * q, 10, 3), wdet.reshape(E * q), q, free_dofs,
                          young_modulus, poisson_ratio)

    @classmethod
    def _build(cls, n_nodes: int, tets: np.ndarray, grads: np.ndarray, volumes: np.ndarray, per: int,
               free_dofs: np.ndarray, young_modulus, poisson_ratio) -> "CorotationalElasticity":
        E, n_a = tets.shape
        P = E * per
        young = _elementwise(young_modulus, E)
        nu = _elementwise(poisson_ratio, E)
        if young.shape != (E,) or nu.shape != (E,):
            raise InputError(f"corotational elasticity: material arrays must have shape ({E},)")
        if np.any(~(young > 0)) or np.any(~((nu > -1.0) & (nu < 0.5))):
            raise ValueError("young_modulus must be > 0 Pa and poisson_ratio in (-1, 0.5) everywhere")
        lam = np.repeat(young * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)), per)
        mu = np.repeat(young / (2.0 * (1.0 + nu)), per)
        cells = np.repeat(tets, per, axis=0)  # (P, n_a)
        free_dofs = np.asarray(free_dofs, dtype=np.int64)
        position = np.full(3 * n_nodes, -1, dtype=np.int64)
        position[free_dofs] = np.arange(free_dofs.size)
        # B[(3 i + j) P + p, DOF of (cell p's node a, axis i)] = g_a,j of cell p
        col = position[3 * cells.T[:, None, :] + np.arange(3)[None, :, None]]  # (a, i, p)
        row = ((3 * np.arange(3)[:, None, None] + np.arange(3)[None, :, None]) * P
               + np.arange(P)[None, None, :])  # (i, j, p)
        rows_b = np.broadcast_to(row[None], (n_a, 3, 3, P))
        cols_b = np.broadcast_to(col[:, :, None, :], (n_a, 3, 3, P))
        vals_b = np.broadcast_to(grads.transpose(1, 2, 0)[:, None, :, :], (n_a, 3, 3, P))  # g[a, j, p]
        ok = cols_b >= 0
        grad_op = sp.csr_matrix((vals_b[ok], (rows_b[ok], cols_b[ok])), shape=(9 * P, free_dofs.size))
        grad_op.sort_indices()
        out = cls(tets, free_dofs, n_nodes, grads, volumes, lam, mu, grad_op, per)
        object.__setattr__(out, "_grad_op_t", sp.csr_matrix(grad_op.T))
        object.__setattr__(out, "_volumes9", np.tile(volumes, 9)[:, None])
        # volume-weighted node-cell incidence on the free nodes (nodal rotations)
        free_nodes = free_dofs[::3] // 3
        node_pos = np.full(n_nodes, -1, dtype=np.int64)
        node_pos[free_nodes] = np.arange(free_nodes.size)
        rows_n = node_pos[cells.ravel()]
        ok = rows_n >= 0
        incidence = sp.csr_matrix((np.repeat(volumes, n_a)[ok], (rows_n[ok], np.repeat(np.arange(P), n_a)[ok])),
                                  shape=(free_nodes.size, P))
        weight = np.asarray(incidence.sum(axis=1)).ravel()
        incidence = sp.csr_matrix(sp.diags(1.0 / weight) @ incidence)  # rows sum to 1
        object.__setattr__(out, "_incidence", incidence)
        return out

    # -- sizes ----------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Free DOFs."""
        return self.free_dofs.size

    @property
    def n_elements(self) -> int:
        """``E``."""
        return len(self.tets)

    @property
    def n_cells(self) -> int:
        """``P``: integration cells (``E`` for P1, ``4 E`` for P2)."""
        return len(self.volumes)

    @property
    def nodes_per_element(self) -> int:
        """``n_a``: 4 (P1) or 10 (P2)."""
        return self.tets.shape[1]

    def element_of_cell(self, cell: int) -> int:
        """The element a cell belongs to."""
        return int(cell) // self.cells_per_element

    # -- kinematics -----------------------------------------------------------------------
    def _gradient_of(self, w: np.ndarray) -> np.ndarray:
        """``Σ_a w_a ⊗ g_a`` of every cell, (3, 3, P, k), from free-DOF vectors (n, k): one
        sparse product with the gradient operator."""
        k = w.shape[1]
        return np.asarray(self.gradient_operator @ w).reshape(3, 3, self.n_cells, k)

    def _nodal(self, P: np.ndarray) -> np.ndarray:
        """Nodal forces ``V P g_a`` of every cell, summed into the free DOFs, (n, k): the
        transpose of the gradient operator applied to the volume-weighted ``P``."""
        flat = P.reshape(9 * self.n_cells, -1) * self._volumes9
        return np.asarray(self._grad_op_t @ flat)

    def element_state(self, u: np.ndarray) -> ElementState:
        """Deformation gradients and rotations of every element.

        Parameters
        ----------
        u : (n,) or (n, k) float, m
            Free-DOF displacements from rest.

        Returns
        -------
        ElementState
        """
        U = as_columns(u, self.n, "u")
        F = self._gradient_of(U)
        for i in range(3):
            F[i, i] += 1.0
        R, det = polar_rotations(F)
        return ElementState(F=F, R=R, det=det)

    # -- forces ---------------------------------------------------------------------------
    def _stress(self, eps: np.ndarray) -> np.ndarray:
        """``σ = λ tr(ε) I + 2μ ε``, in place on ``eps`` (3, 3, E, k)."""
        lam = self.lam[:, None]
        mu2 = 2.0 * self.mu[:, None]
        tr = eps[0, 0] + eps[1, 1] + eps[2, 2]
        tr *= lam
        eps *= mu2
        for i in range(3):
            eps[i, i] += tr
        return eps

    def forces(self, u: np.ndarray, v: np.ndarray | None = None, rayleigh_stiffness: float = 0.0,
               state: ElementState | None = None, damping_rotations: np.ndarray | None = None
               ) -> tuple[np.ndarray, ElementState]:
        """Internal force (62), plus the stiffness part of the Rayleigh damping force.

        Parameters
        ----------
        u : (n,) or (n, k) float, m
            Displacements from rest.
        v : (n,) or (n, k) float or None, m/s
            Velocities; with ``rayleigh_stiffness`` the force includes ``a_K K_R v``.
        rayleigh_stiffness : float, s
            ``a_K``.
        state : ElementState or None
            The element state of ``u`` if already computed.
        damping_rotations : (3, 3, E, k) float or None
            The rotations ``K_R`` of the damping is built with; None: those of ``u``.

        Returns
        -------
        f : (n, k) float, N
            ``Σ_e V (R σ(ε) + a_K R_d σ(sym(R_dᵀ∇v))) g_a`` assembled on the free DOFs
            (``R_d`` the damping rotations).
        state : ElementState
        """
        U = as_columns(u, self.n, "u")
        damped = v is not None and rayleigh_stiffness != 0.0
        if state is None:
            if damped:  # one product for both fields
                Vv = as_columns(v, self.n, "v")
                G = self._gradient_of(np.hstack([U, Vv]))
                k = U.shape[1]
                F, Gv = G[:, :, :, :k], G[:, :, :, k:]
                for i in range(3):
                    F[i, i] += 1.0
                R, det = polar_rotations(F)
                state = ElementState(F=F, R=R, det=det)
            else:
                state = self.element_state(U)
                Gv = None
        else:
            Gv = self._gradient_of(as_columns(v, self.n, "v")) if damped else None
        R = state.R
        eps = _sym_minus_identity(_mm(R, state.F, transpose_a=True))
        if damped and damping_rotations is None:  # one pass: R σ(ε + a_K sym(Rᵀ∇v))
            Sv = _sym(_mm(R, Gv, transpose_a=True))
            Sv *= rayleigh_stiffness
            eps += Sv
            return self._nodal(_mm(R, self._stress(eps))), state
        P = _mm(R, self._stress(eps))
        if damped:
            Rd = damping_rotations
            Sv = _sym(_mm(Rd, Gv, transpose_a=True))
            Sv *= rayleigh_stiffness
            P += _mm(Rd, self._stress(Sv))
        return self._nodal(P), state

    def energy(self, u: np.ndarray, state: ElementState | None = None) -> np.ndarray:
        """Strain energy ``W`` (62) per column, (k,), J."""
        U = as_columns(u, self.n, "u")
        if state is None:
            state = self.element_state(U)
        eps = _sym_minus_identity(_mm(state.R, state.F, transpose_a=True))
        tr = eps[0, 0] + eps[1, 1] + eps[2, 2]
        density = 0.5 * self.lam[:, None] * tr**2 + self.mu[:, None] * np.einsum("ijek,ijek->ek", eps, eps)
        return (self.volumes[:, None] * density).sum(axis=0)

    def rotated_damping_force(self, v: np.ndarray, state: ElementState) -> np.ndarray:
        """``K_R(u) v`` (N per s of ``a_K``), (n, k), at the element state of ``u``."""
        R = state.R
        Sv = _sym(_mm(R, self._gradient_of(as_columns(v, self.n, "v")), transpose_a=True))
        return self._nodal(_mm(R, self._stress(Sv)))

    def nodal_rotations(self, R: np.ndarray) -> np.ndarray:
        """A rotation per free node: the polar factor of the volume-weighted mean of the
        rotations of its cells, (3, 3, N_free, k), from cell rotations (3, 3, P, k).

        Free nodes are in the order of :attr:`free_dofs` (DOFs ``3 i, 3 i + 1, 3 i + 2``
        of free node ``i``).
        """
        A = self._incidence
        E, k = R.shape[2], R.shape[3]
        X = np.ascontiguousarray(np.moveaxis(R.reshape(9, E, k), 1, 0)).reshape(E, 9 * k)
        Rn = np.moveaxis(np.asarray(A @ X).reshape(-1, 9, k), 0, 1).reshape(3, 3, -1, k)
        return polar_rotations(np.ascontiguousarray(Rn))[0]

    # -- tangents -------------------------------------------------------------------------
    def _pattern(self) -> "_ElementPattern":
        pat = getattr(self, "_pattern_cache", None)
        if pat is None:
            pat = _ElementPattern.build(self.tets, self.free_dofs, self.n_nodes)
            object.__setattr__(self, "_pattern_cache", pat)
        return pat

    def assemble(self, element_matrices: np.ndarray) -> sp.csr_matrix:
        """Sum (E, 3 n_a, 3 n_a) element matrices (local DOF ``3 a + i``) into an (n, n) csr matrix.

        The pattern (free DOFs only) is built once per body; each call is one ``bincount``.
        """
        return self._pattern().assemble(element_matrices)

    def _rotated_gradients(self, state: ElementState, column: int) -> tuple[np.ndarray, np.ndarray]:
        R = np.ascontiguousarray(np.moveaxis(state.R[:, :, :, column], 2, 0))  # (P, 3, 3)
        return R, np.matmul(self.gradients, np.transpose(R, (0, 2, 1)))  # rows (R g_a)ᵀ

    def rotated_stiffness_blocks(self, state: ElementState, column: int = 0) -> np.ndarray:
        """Element matrices of ``K_R = Σ R K_e Rᵀ``, (E, 3 n_a, 3 n_a), N/m (module notes;
        for P2 the sum over the element's cells of their rotated stiffness)."""
        _, gr = self._rotated_gradients(state, column)
        return self._isotropic_blocks(gr)

    def _by_element(self, x: np.ndarray) -> np.ndarray:
        """(P, ...) cell arrays as (E, q, ...): the cells of each element together."""
        return x.reshape((self.n_elements, self.cells_per_element) + x.shape[1:])

    def _isotropic_blocks(self, gr: np.ndarray) -> np.ndarray:
        """``Σ_cells V (λ g'_a g'_bᵀ + μ g'_b g'_aᵀ + μ (g_a·g_b) I)`` of every element,
        (E, 3 n_a, 3 n_a), local DOF ``3 a + i``, from the rotated gradients ``g' = R g``
        (P, n_a, 3).

        Each term is one batched product that contracts the element's cells: with ``G'`` the
        (q, 3 n_a) rows of its cells' ``g'``, the first is ``G'ᵀ diag(λV) G'``; the second the
        same product with ``μV``, its two axis indices swapped; the third ``Gᵀ diag(μV) G`` of
        the (3 q, n_a) rest gradients on each axis diagonal.
        """
        E, n_a = self.n_elements, self.nodes_per_element
        d = 3 * n_a
        Gr = self._by_element(gr.reshape(-1, d))  # (E, q, d)
        GrT = np.swapaxes(Gr, 1, 2)
        lamV = self._by_element(self.lam * self.volumes)[:, :, None]
        muV = self._by_element(self.mu * self.volumes)[:, :, None]
        blk = np.matmul(GrT, Gr * lamV)
        swapped = np.matmul(GrT, Gr * muV).reshape(E, n_a, 3, n_a, 3)
        blk += swapped.transpose(0, 1, 4, 3, 2).reshape(E, d, d)  # [a, i, b, j] ← [a, j, b, i]
        dot = self._rest_dot()
        view = blk.reshape(E, n_a, 3, n_a, 3)
        for i in range(3):
            view[:, :, i, :, i] += dot
        return blk

    def _rest_dot(self) -> np.ndarray:
        """``Σ_cells μV g_a·g_b`` of every element, (E, n_a, n_a), N/m: the rest gradients'
        part of :meth:`_isotropic_blocks`, the same at every state (computed once)."""
        dot = getattr(self, "_rest_dot_cache", None)
        if dot is None:
            E, q, n_a = self.n_elements, self.cells_per_element, self.nodes_per_element
            muV = self._by_element(self.mu * self.volumes)[:, :, None, None]
            g = self._by_element(self.gradients)  # (E, q, n_a, 3)
            G = g.transpose(0, 2, 1, 3).reshape(E, n_a, 3 * q)  # [a, (q, k)]
            Gw = (g * muV).transpose(0, 1, 3, 2).reshape(E, 3 * q, n_a)  # [(q, k), b]
            dot = np.matmul(G, Gw)
            object.__setattr__(self, "_rest_dot_cache", dot)
        return dot

    def rotated_stiffness(self, u: np.ndarray, state: ElementState | None = None, column: int = 0
                          ) -> sp.csr_matrix:
        """``K_R(u) = Σ_e R K_e Rᵀ`` on the free DOFs, (n, n) csr, N/m: SPD, SOFA's tangent."""
        if state is None:
            state = self.element_state(u)
        return self.assemble(self.rotated_stiffness_blocks(state, column))

    def tangent_blocks(self, state: ElementState, column: int = 0, with_rotated: bool = False):
        """Element matrices of the consistent tangent ``∂f/∂u`` (63), (E, 3 n_a, 3 n_a), N/m
        (summed over each element's cells).

        With ``with_rotated``, also those of ``K_R`` (the first term below): ``(K_T, K_R)``.

        ``K_T,ab = R K_e,ab Rᵀ + V R Y_a A⁻¹ [g_b]× Rᵀ`` with ``A = tr(S) I − S`` and
        ``Y_a = −[(σ − μS) g_a]× − μ S [g_a]×``: (63) with ``ω = A⁻¹ Σ_b [g_b]× Rᵀ dx_b``
        and ``C:sym([ω]× S) = μ ([ω]× S − S [ω]×)`` (``tr([ω]× S) = 0``).
        """
        R, gr = self._rotated_gradients(state, column)
        d = 3 * self.nodes_per_element
        g, V, lam, mu = self.gradients, self.volumes, self.lam, self.mu
        F = np.moveaxis(state.F[:, :, :, column], 2, 0)
        S = np.matmul(np.transpose(R, (0, 2, 1)), F)
        S = 0.5 * (S + np.transpose(S, (0, 2, 1)))
        eye = np.eye(3)
        tr_eps = np.trace(S, axis1=1, axis2=2) - 3.0
        sigma = (lam * tr_eps)[:, None, None] * eye + (2.0 * mu)[:, None, None] * (S - eye)
        A = np.trace(S, axis1=1, axis2=2)[:, None, None] * eye - S
        Ainv = np.linalg.inv(A)
        gx = _skew(g)  # (P, n_a, 3, 3) = [g_a]×
        Y = -_skew(np.einsum("eij,eaj->eai", sigma - mu[:, None, None] * S, g)) \
            - mu[:, None, None, None] * np.matmul(S[:, None], gx)  # (P, n_a, 3, 3)
        B = np.matmul(Ainv[:, None], np.matmul(gx, np.transpose(R, (0, 2, 1))[:, None]))  # A⁻¹[g_b]×Rᵀ
        RY = np.matmul(R[:, None], Y) * V[:, None, None, None]  # V R Y_a
        # Σ_cells (V R Y_a)(A⁻¹[g_b]×Rᵀ) of each element: one product over (cell, k)
        E, q = self.n_elements, self.cells_per_element
        left = self._by_element(RY).transpose(0, 2, 3, 1, 4).reshape(E, d, 3 * q)  # [(a, i), (q, k)]
        right = self._by_element(B).transpose(0, 1, 3, 2, 4).reshape(E, 3 * q, d)  # [(q, k), (b, j)]
        rotated = self._isotropic_blocks(gr)
        blocks = rotated + np.matmul(left, right)
        return (blocks, rotated) if with_rotated else blocks

    def tangent(self, u: np.ndarray, state: ElementState | None = None, column: int = 0) -> sp.csr_matrix:
        """The consistent tangent ``K_T(u) = ∂f/∂u`` (63), (n, n) csr, N/m (symmetric)."""
        if state is None:
            state = self.element_state(u)
        return self.assemble(self.tangent_blocks(state, column))

    def worst_element(self, state: ElementState, column: int = 0) -> tuple[int, float, float]:
        """The element farthest from its rest shape: (element index, det F, max |ε|) of its
        worst cell (the smallest ``det F`` if one is inverted, else the largest strain)."""
        eps = state.strain()[:, :, :, column]
        size = np.max(np.abs(eps.reshape(9, -1)), axis=0)
        det = state.det[:, column]
        p = int(np.argmin(det)) if np.any(det <= 0) else int(np.argmax(size))
        return self.element_of_cell(p), float(det[p]), float(size[p])


def _skew(w: np.ndarray) -> np.ndarray:
    """``[w]×`` of (..., 3) vectors, (..., 3, 3)."""
    S = np.zeros(w.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -w[..., 2], w[..., 1]
    S[..., 1, 0], S[..., 1, 2] = w[..., 2], -w[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -w[..., 1], w[..., 0]
    return S


@dataclass(frozen=True, eq=False)
class _ElementPattern:
    """Where each entry of the (E, d, d) element matrices (``d = 3 n_a``) lands in the free-DOF csr data."""

    shape: tuple[int, int]
    indptr: np.ndarray
    indices: np.ndarray
    positions: np.ndarray  # (E·d²,) index into data, −1 for entries on fixed DOFs

    @classmethod
    def build(cls, tets: np.ndarray, free_dofs: np.ndarray, n_nodes: int) -> "_ElementPattern":
        n = free_dofs.size
        position = np.full(3 * n_nodes, -1, dtype=np.int64)
        position[free_dofs] = np.arange(n)
        d = 3 * tets.shape[1]
        loc = position[(3 * tets[:, :, None] + np.arange(3)).reshape(len(tets), d)]  # (E, d)
        rows = np.repeat(loc, d, axis=1).ravel()
        cols = np.tile(loc, (1, d)).ravel()
        valid = (rows >= 0) & (cols >= 0)
        keys = rows[valid] * n + cols[valid]
        unique, inverse = np.unique(keys, return_inverse=True)
        r, c = unique // n, unique % n
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(r, minlength=n), out=indptr[1:])
        positions = np.full(rows.size, -1, dtype=np.int64)
        positions[valid] = inverse
        return cls((n, n), indptr, c.astype(np.int32), positions)

    def assemble(self, blocks: np.ndarray) -> sp.csr_matrix:
        vals = np.asarray(blocks, dtype=float).reshape(-1)
        keep = self.positions >= 0
        data = np.bincount(self.positions[keep], weights=vals[keep], minlength=self.indices.size)
        out = sp.csr_matrix((data, self.indices.copy(), self.indptr.copy()), shape=self.shape)
        out.has_sorted_indices = True
        return out


# ----------------------------------------------------------------------------------------
# Cables with their geometry
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class CableGeometry:
    """All cables of a body as segments that follow the deformation (module notes).

    Attributes
    ----------
    names : tuple of str
        One per cable, in the order of ``H``'s rows.
    rest_segments : (s, 3) float, m
        ``d_s`` at rest, from the cable points as given (the linear ``H`` uses the same).
    segment_map : (3 s, n) csr_matrix
        ``d_s(u) = rest_segments[s] + segment_map[3s:3s+3] @ u``.
    cable_of_segment : (s,) int64
    rest_lengths : (m,) float, m
    """

    names: tuple[str, ...]
    rest_segments: np.ndarray
    segment_map: sp.csr_matrix
    cable_of_segment: np.ndarray
    rest_lengths: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "_map_t", sp.csr_matrix(self.segment_map.T))

    @classmethod
    def from_mesh(cls, mesh: BodyMesh, free_dofs: np.ndarray, interpolation=None) -> "CableGeometry":
        """Locate every cable's attached points in the mesh (as :func:`.cables.cable_matrix`).

        ``interpolation``: None (P1, barycentric in the 4-node tetrahedra) or the 10-node mesh
        (:class:`~softtrack_cli.fem.p2.QuadraticTets`: through the P2 shape functions, as the
        linear P2 model attaches them, :func:`.cables.point_weights`); ``free_dofs`` index
        its nodes.
        """
        from .cables import point_weights

        if not mesh.cables:
            raise InputError("mesh: no cables; at least one cable is needed to actuate the body")
        tets = np.asarray(mesh.tets, dtype=np.int64)
        n_nodes = len(mesh.nodes) if interpolation is None else interpolation.n_nodes
        free_dofs = np.asarray(free_dofs, dtype=np.int64)
        position = np.full(3 * n_nodes, -1, dtype=np.int64)
        position[free_dofs] = np.arange(free_dofs.size)
        rest, rows, cols, vals, owner = [], [], [], [], []
        s = 0
        for i, cable in enumerate(mesh.cables):
            att = attach_cable(mesh.nodes, tets, cable)
            pts = att.points
            k = len(pts) - 1
            for j in range(k):  # segment j: p_j → p_{j+1}; p_0 fixed, p_{j≥1} attached
                rest.append(pts[j + 1] - pts[j])
                owner.append(i)
                for sign, jj in ((1.0, j + 1), (-1.0, j)):
                    if jj == 0:
                        continue
                    nodes_j, beta = point_weights(tets, att.tet_index[jj - 1:jj],
                                                  att.barycentric[jj - 1:jj], interpolation)
                    nodes_j, beta = nodes_j[0], beta[0]
                    for axis in range(3):
                        c = position[3 * nodes_j + axis]
                        ok = c >= 0
                        rows.append(np.full(int(ok.sum()), 3 * s + axis))
                        cols.append(c[ok])
                        vals.append(sign * beta[ok])
                s += 1
        D = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(3 * s, free_dofs.size))
        D.sum_duplicates()
        rest = np.asarray(rest, dtype=float)
        owner = np.asarray(owner, dtype=np.int64)
        lengths = np.bincount(owner, weights=np.linalg.norm(rest, axis=1), minlength=len(mesh.cables))
        return cls(tuple(c.name for c in mesh.cables), rest, D, owner, lengths)

    @property
    def m(self) -> int:
        """Cables."""
        return len(self.names)

    def _segments(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Segment vectors (s, 3, k) and lengths (s, k)."""
        U = as_columns(u, self.segment_map.shape[1], "u")
        d = self.rest_segments[:, :, None] + np.asarray(self.segment_map @ U).reshape(-1, 3, U.shape[1])
        return d, np.linalg.norm(d, axis=1)

    def lengths(self, u: np.ndarray) -> np.ndarray:
        """``ℓ(u)``, (m, k), m."""
        _, L = self._segments(u)
        out = np.zeros((self.m, L.shape[1]))
        np.add.at(out, self.cable_of_segment, L)
        return out

    def shortening(self, u: np.ndarray) -> np.ndarray:
        """``δ(u) = ℓ(X) − ℓ(u)``, (m, k), m."""
        return self.rest_lengths[:, None] - self.lengths(u)

    def _check_segments(self, L: np.ndarray) -> None:
        if np.any(L <= 0):
            s = int(np.argwhere(L <= 0)[0, 0])
            raise NumericalError(f"cable '{self.names[self.cable_of_segment[s]]}': segment {s} has "
                                 "collapsed to zero length (its direction is undefined)")

    def jacobian(self, u: np.ndarray) -> sp.csr_matrix:
        """``H(u) = −∂ℓ/∂u``, (m, n) csr: the shortening's derivative at one ``u`` (n,)."""
        d, L = self._segments(np.asarray(u).reshape(-1))
        self._check_segments(L)
        t = (d[:, :, 0] / L[:, :1])  # (s, 3)
        s = len(L)
        sel = sp.csr_matrix((-t.ravel(), (np.repeat(self.cable_of_segment, 3), np.arange(3 * s))),
                            shape=(self.m, 3 * s))
        return sp.csr_matrix(sel @ self.segment_map)

    def forces(self, u: np.ndarray, tension: np.ndarray) -> np.ndarray:
        """Nodal forces ``H(u)ᵀ λ`` of the tensions, (n, k), N.

        Parameters
        ----------
        u : (n,) or (n, k) float, m
        tension : (m,) or (m, k) float, N
            ``λ`` (total tension, not ``λ − λ0``).
        """
        d, L = self._segments(u)
        self._check_segments(L)
        lam = as_columns(tension, self.m, "tension")
        if lam.shape[1] != L.shape[1]:
            lam = np.broadcast_to(lam, (self.m, L.shape[1]))
        # segment s of cable i: −λ_i t_s on d_s's map
        coef = -(lam[self.cable_of_segment] / L)[:, None, :] * d  # (s, 3, k)
        return np.asarray(self._map_t @ coef.reshape(-1, L.shape[1]))

    def stiffness(self, u: np.ndarray, tension: np.ndarray) -> sp.csr_matrix:
        """``Σ_i λ_i ∂²ℓ_i/∂u²``, (n, n) csr, N/m, at one ``u`` (n,) and ``λ`` (m,): PSD."""
        d, L = self._segments(np.asarray(u).reshape(-1))
        self._check_segments(L)
        d, L = d[:, :, 0], L[:, 0]
        t = d / L[:, None]
        lam = np.asarray(tension, dtype=float).reshape(-1)[self.cable_of_segment]
        blocks = (lam / L)[:, None, None] * (np.eye(3) - t[:, :, None] * t[:, None, :])
        B = sp.block_diag(list(blocks), format="csr")
        Dm = self.segment_map
        return sp.csr_matrix(Dm.T @ B @ Dm)


# ----------------------------------------------------------------------------------------
# Gravity
# ----------------------------------------------------------------------------------------
def gravity_load(nodes: np.ndarray, tets: np.ndarray, density: float | np.ndarray,
                 gravity: Sequence[float] | np.ndarray, free_dofs: np.ndarray) -> np.ndarray:
    """Nodal forces of the body's weight on the free DOFs, (n,), N.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int
    density : float or (E,) float, kg/m³
    gravity : (3,) float, m/s²
        The gravitational acceleration vector (e.g. ``(0, 0, −9.81)``).
    free_dofs : (n,) int

    Returns
    -------
    (n,) float
        ``Σ_e ρ V_e g / 4`` on each node of element e (the P1 load of a uniform body force).
    """
    g = np.asarray(gravity, dtype=float).reshape(3)
    tets = np.asarray(tets, dtype=np.int64)
    _, V = shape_gradients(np.asarray(nodes, dtype=float), tets)
    rho = np.broadcast_to(np.asarray(density, dtype=float), V.shape)
    node_mass = np.bincount(tets.ravel(), weights=np.repeat(rho * V / 4.0, 4), minlength=len(nodes))
    full = (node_mass[:, None] * g[None, :]).ravel()
    return full[np.asarray(free_dofs, dtype=np.int64)]


def gravity_load_p2(qt, density: float | np.ndarray, gravity: Sequence[float] | np.ndarray,
                    free_dofs: np.ndarray) -> np.ndarray:
    """Nodal forces of the body's weight on a P2 mesh's free DOFs, (n,), N.

    ``f_a = g ∫ ρ N_a dV`` by the degree-5 rule of the consistent mass (exact on straight
    elements: ``−ρVg/20`` per vertex, ``ρVg/5`` per mid-edge node; the sum is the weight).

    Parameters
    ----------
    qt : QuadraticTets
    density : float or (E,) float, kg/m³
    gravity : (3,) float, m/s²
    free_dofs : (n,) int
        Indices into the 10-node mesh's DOFs.
    """
    from .p2 import element_geometry, shape_values
    from .quadrature import DEGREE_5

    g = np.asarray(gravity, dtype=float).reshape(3)
    E = len(qt.tets)
    _, w = element_geometry(qt, DEGREE_5, slice(0, E))  # (E, q)
    rho = np.broadcast_to(np.asarray(density, dtype=float), (E,))
    integral = np.einsum("eq,qa->ea", w * rho[:, None], shape_values(DEGREE_5.points))  # ∫ρ N_a, (E, 10)
    node_mass = np.bincount(qt.tets.ravel(), weights=integral.ravel(), minlength=qt.n_nodes)
    full = (node_mass[:, None] * g[None, :]).ravel()
    return full[np.asarray(free_dofs, dtype=np.int64)]


# ----------------------------------------------------------------------------------------
# The body: elasticity, cables, gravity
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class CorotationalBody:
    """The nonlinear mechanics of a robot on its free DOFs (module notes).

    Attributes
    ----------
    elasticity : CorotationalElasticity
    cables : CableGeometry
    weight : (n,) float, N
        Gravity load ``f_g`` (zeros without gravity).
    marker_rows : (3 n_markers, n) csr_matrix
        Marker displacements ``p(u) − p(X)``, linear in ``u`` (barycentric).
    marker_names : tuple of str
        Row names ``<marker>.x/.y/.z``.
    gravity : (3,) float, m/s²
    size : float, m
        The rest shape's bounding-box diagonal (a length scale for tolerances).
    """

    elasticity: CorotationalElasticity
    cables: CableGeometry
    weight: np.ndarray
    marker_rows: sp.csr_matrix
    marker_names: tuple[str, ...]
    gravity: np.ndarray
    size: float

    @classmethod
    def from_mesh(cls, mesh: BodyMesh, free_dofs: np.ndarray, *, young_modulus: float | np.ndarray,
                  poisson_ratio: float | np.ndarray, density: float | np.ndarray,
                  gravity: Sequence[float] | None = None, element: str = "P1") -> "CorotationalBody":
        """The body of a mesh with its material (the same data stage ``assemble`` uses).

        Parameters
        ----------
        mesh : BodyMesh
        free_dofs : (n,) int
            As in the :class:`~softtrack_cli.fem.types.MechanicalModel` (for P2 they index
            the 10-node mesh's nodes, vertices first).
        young_modulus : float or (E,) float, Pa
        poisson_ratio : float or (E,) float
        density : float or (E,) float, kg/m³
            For the weight only (the mass matrix is the model's ``M``).
        gravity : (3,) float or None, m/s²
            None or zeros: no weight.
        element : {"P1", "P2"}
            The tetrahedra of the linear model (``assemble.element``): P2 builds the 10-node
            mesh of :func:`~softtrack_cli.fem.p2.body_quadratic_tets` (the mesh's mid-edge
            nodes), its cells at the stiffness's quadrature points, and attaches cables and
            markers through the P2 shape functions.

        Raises
        ------
        InputError
            An unknown element, or the free DOFs of another mesh.
        """
        from .outputs import marker_rows

        free_dofs = np.asarray(free_dofs, dtype=np.int64)
        if element == "P1":
            qt = None
            elasticity = CorotationalElasticity.from_mesh(mesh.nodes, mesh.tets, free_dofs, young_modulus,
                                                          poisson_ratio)
        elif element == "P2":
            from .p2 import body_quadratic_tets

            qt = body_quadratic_tets(mesh)
            elasticity = CorotationalElasticity.from_quadratic(qt, free_dofs, young_modulus, poisson_ratio)
        else:
            raise InputError(f"corotational body: element must be 'P1' or 'P2', got {element!r}")
        n_nodes = len(mesh.nodes) if qt is None else qt.n_nodes
        if free_dofs.size and (free_dofs.max() >= 3 * n_nodes or free_dofs.min() < 0):
            raise InputError(f"corotational body: free DOFs up to {int(free_dofs.max())} for a {element} mesh of "
                             f"{n_nodes} nodes ({3 * n_nodes} DOFs): the model belongs to another mesh or element")
        cables = CableGeometry.from_mesh(mesh, free_dofs, qt)
        g = np.zeros(3) if gravity is None else np.asarray(gravity, dtype=float).reshape(3)
        if not np.all(np.isfinite(g)):
            raise InputError(f"gravity must be finite, got {g.tolist()}")
        if not np.any(g):
            weight = np.zeros(len(free_dofs))
        elif qt is None:
            weight = gravity_load(mesh.nodes, mesh.tets, density, g, free_dofs)
        else:
            weight = gravity_load_p2(qt, density, g, free_dofs)
        markers = marker_rows(mesh, free_dofs, qt)
        size = float(np.linalg.norm(np.ptp(np.asarray(mesh.nodes, dtype=float), axis=0)))
        return cls(elasticity, cables, weight, sp.csr_matrix(markers.matrix), markers.names, g, size)

    @property
    def n(self) -> int:
        """Free DOFs."""
        return self.elasticity.n

    @property
    def m(self) -> int:
        """Cables."""
        return self.cables.m

    @property
    def base_output_names(self) -> tuple[str, ...]:
        """Marker rows then cable shortenings (the base rows of :mod:`.outputs`)."""
        return self.marker_names + self.cables.names

    def static_residual(self, u: np.ndarray, tension: np.ndarray, weight_factor: float = 1.0,
                        load: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, ElementState]:
        """``r(u) = f(u) − H(u)ᵀλ − s (f_g + f_L)`` and the load ``H(u)ᵀλ + s (f_g + f_L)``.

        (n, k) each, N. ``s`` is ``weight_factor`` (load continuation; 1 for the full
        load), ``f_L`` an optional dead load (n,). ``r = 0`` at an equilibrium.
        """
        f, state = self.elasticity.forces(u)
        dead = self.weight if load is None else self.weight + np.asarray(load, dtype=float).reshape(-1)
        total = self.cables.forces(u, tension) + weight_factor * dead[:, None]
        return f - total, total, state

    def static_tangent(self, u: np.ndarray, tension: np.ndarray, state: ElementState | None = None
                       ) -> sp.csr_matrix:
        """``∂r/∂u = K_T(u) + Σ λ_i ∂²ℓ_i/∂u²``, (n, n) csr, N/m (symmetric)."""
        u = np.asarray(u, dtype=float).reshape(-1)
        K = self.elasticity.tangent(u, state)
        return sp.csr_matrix(K + self.cables.stiffness(u, tension))

    def base_outputs(self, u: np.ndarray) -> np.ndarray:
        """Marker displacements from rest and cable shortenings ``δ(u)``, (p_base, k), m."""
        U = as_columns(u, self.n, "u")
        return np.vstack([np.asarray(self.marker_rows @ U), self.cables.shortening(U)])

    def base_output_jacobian(self, u: np.ndarray) -> sp.csr_matrix:
        """``∂(base outputs)/∂u`` at ``u`` (n,): marker rows, then ``H(u)``, (p_base, n)."""
        return sp.vstack([self.marker_rows, self.cables.jacobian(u)], format="csr")


@dataclass(frozen=True)
class Equilibrium:
    """A static equilibrium ``r(u0) = 0`` of a :class:`CorotationalBody`.

    Attributes
    ----------
    u : (n,) float, m
        Displacements from rest.
    tension : (m,) float, N
        ``λ0``.
    iterations : int
        Newton iterations in all load increments.
    residual : float
        ``‖r(u0)‖ / max(‖f_load‖, ‖f(u0)‖)`` at the end (≤ ``STATIC_RTOL``).
    """

    u: np.ndarray
    tension: np.ndarray
    iterations: int
    residual: float


def solve_equilibrium(body: CorotationalBody, tension: np.ndarray, *, start: np.ndarray | None = None,
                      load: np.ndarray | None = None, backend: str = "auto") -> Equilibrium:
    """The static equilibrium under the tensions ``λ0`` and gravity, by Newton's method.

    Newton with the full tangent :meth:`CorotationalBody.static_tangent` (quadratic
    convergence), a backtracking line search on the potential energy, and load continuation:
    the load
    ``s (H(u)ᵀλ0 + f_g + f_L)`` is raised from ``s = 0`` (rest, or ``start`` if given) to 1,
    in one increment if Newton converges, else in halved increments.

    Parameters
    ----------
    body : CorotationalBody
    tension : (m,) float, N
    start : (n,) float or None, m
        An initial guess (for example the linear solution, or a stored equilibrium).
    load : (n,) float or None, N
        A dead load ``f_L`` on the free DOFs besides the weight (a static push).
    backend : str
        Sparse factorisation backend.

    Returns
    -------
    Equilibrium

    Raises
    ------
    NumericalError
        No equilibrium found (the load increments fell below 2^-``STATIC_MAX_HALVINGS``:
        the body buckles or the load is beyond its reach), or a tangent that is not
        positive definite at the equilibrium (an unstable one), with the load factor
        reached and the worst element.
    """
    lam = np.asarray(tension, dtype=float).reshape(-1)
    if lam.size != body.m:
        raise InputError(f"equilibrium: {lam.size} tensions for {body.m} cables")
    n = body.n
    u = np.zeros(n) if start is None else np.asarray(start, dtype=float).reshape(n).copy()
    if load is not None:
        load = np.asarray(load, dtype=float).reshape(-1)
        if load.size != n:
            raise InputError(f"equilibrium: the load has {load.size} entries, the body {n} DOFs")
    if not np.any(lam) and not np.any(body.weight) and (load is None or not np.any(load)):
        return Equilibrium(u=np.zeros(n), tension=lam, iterations=0, residual=0.0)
    total_it = 0
    if start is not None:  # from a guess: the full load at once
        ok, u_try, it, rel = _newton_static(body, lam, u, 1.0, backend, load)
        total_it += it
        if ok:
            return Equilibrium(u=u_try, tension=lam, iterations=total_it, residual=rel)
        u = np.zeros(n)
    s_done, step, halvings, rel = 0.0, 1.0, 0, np.inf
    while s_done < 1.0:
        s = min(1.0, s_done + step)
        ok, u_try, it, rel_try = _newton_static(body, lam, u, s, backend, load)
        total_it += it
        if ok:
            u, s_done, rel = u_try, s, rel_try
            step = min(1.0 - s_done, 2.0 * step) if s_done < 1.0 else step
            continue
        step *= 0.5
        halvings += 1
        if halvings > STATIC_MAX_HALVINGS:
            state = body.elasticity.element_state(u)
            e, det, strain = body.elasticity.worst_element(state)
            raise NumericalError(
                f"equilibrium under the pretension and gravity not found: Newton stalled at load factor "
                f"{s_done:.4g} (increment {step:.2e}); worst element {e} (det F = {det:.3g}, largest "
                f"strain {strain:.3g}): the body may buckle under this load")
    return Equilibrium(u=u, tension=lam, iterations=total_it, residual=rel)


def _newton_static(body: CorotationalBody, lam: np.ndarray, u0: np.ndarray, s: float, backend: str,
                   load: np.ndarray | None = None) -> tuple[bool, np.ndarray, int, float]:
    """Newton at load factor ``s`` from ``u0``: (converged, u, iterations, relative residual).

    Each step solves with the full tangent and backtracks (halving) until the potential
    ``Π(u) = W(u) + Σ sλ_i ℓ_i(u) − s (f_g + f_L)ᵀu``, whose gradient is the residual,
    decreases by Armijo's rule; the Newton step is a descent direction for ``Π`` wherever the
    tangent is positive definite (the residual norm is not a merit: Newton's first step from
    rest may raise it tenfold and still converge).
    """
    from ..linsolve import factorize

    dead = body.weight if load is None else body.weight + np.asarray(load, dtype=float).reshape(-1)

    def evaluate(u):
        r, total, state = body.static_residual(u, s * lam, s, load)
        r = r[:, 0]
        scale = max(np.linalg.norm(total), np.linalg.norm(r + total[:, 0]), np.finfo(float).tiny)
        potential = (body.elasticity.energy(u, state)[0] + float((s * lam) @ body.cables.lengths(u)[:, 0])
                     - s * float(dead @ u))
        return r, state, np.linalg.norm(r) / scale, potential

    u = u0.copy()
    r, state, rel, pot = evaluate(u)
    for it in range(STATIC_MAX_ITER + 1):
        if rel <= STATIC_RTOL:
            return True, u, it, rel
        if it == STATIC_MAX_ITER:
            break
        K = body.static_tangent(u, s * lam, state)
        try:
            du = -np.asarray(factorize(sp.csc_matrix(K), spd=True, backend=backend).solve(r)).reshape(-1)
        except NumericalError:
            return False, u, it + 1, rel
        slope = float(r @ du)
        if not slope < 0.0:  # not a descent direction: the tangent is not positive definite
            return False, u, it + 1, rel
        alpha = 1.0
        while True:
            try:
                r_try, state_try, rel_try, pot_try = evaluate(u + alpha * du)
                if pot_try <= pot + STATIC_ARMIJO * alpha * slope or rel_try <= STATIC_RTOL:
                    break
            except NumericalError:
                pass
            alpha *= 0.5
            if alpha < STATIC_MIN_STEP:
                return False, u, it + 1, rel
        u, r, state, rel, pot = u + alpha * du, r_try, state_try, rel_try, pot_try
    return False, u, STATIC_MAX_ITER, rel


# ----------------------------------------------------------------------------------------
# The linear model at an equilibrium, and the outputs of the deformed body
# ----------------------------------------------------------------------------------------
#: Output rows of a model count as combinations of the base rows (markers, cables) when the
#: least-squares residual is below this fraction of the rows' size (assembly rounding).
OUTPUT_COMBINATION_RTOL: float = 1e-9


def output_combinations(C: sp.spmatrix, base_jacobian: sp.spmatrix, what: str) -> np.ndarray:
    """The coefficients ``T`` with ``C = T J``: each output row as a combination of base rows.

    The rows of ``C_m``, ``C_t`` (:mod:`.outputs`) are marker coordinates, cable shortenings
    and their linear combinations; ``J`` is the Jacobian of those base rows at the state the
    model was linearised at (:meth:`CorotationalBody.base_output_jacobian`).

    Parameters
    ----------
    C : (p, n) sparse
    base_jacobian : (p_base, n) sparse
    what : str
        ``"C_m"`` or ``"C_t"``, for the message.

    Returns
    -------
    T : (p, p_base) float

    Raises
    ------
    InputError
        A row is not such a combination (the model and the mesh do not belong together).
    """
    J = sp.csr_matrix(base_jacobian)
    Cs = sp.csr_matrix(C)
    G = (J @ J.T).toarray()
    R = (Cs @ J.T).toarray()
    T = np.linalg.lstsq(G, R.T, rcond=None)[0].T
    resid = Cs - sp.csr_matrix(T) @ J
    scale = max(abs(Cs).max() if Cs.nnz else 0.0, np.finfo(float).tiny)
    err = abs(resid).max() if resid.nnz else 0.0
    if err > OUTPUT_COMBINATION_RTOL * scale:
        raise InputError(f"nonlinear outputs: the rows of {what} are not combinations of the mesh's marker "
                         f"and cable rows (residual {err:.3e} of {scale:.3e}); model and mesh do not match")
    return T


def linearised_model(body: CorotationalBody, mech: MechanicalModel, equilibrium: Equilibrium, *,
                     damping: str = "rotated") -> MechanicalModel:
    """The model of method.md §2 linearised at an equilibrium ``u0`` (method.md (50), §10).

    ``K = K_T(u0) + Σ λ0_i ∂²ℓ_i/∂u²(u0)`` (the tangent of the static residual),
    ``D = a_M M + a_K K_R(u0)`` (the linearisation of the damping of (64) at rest velocity;
    with ``damping="tangent"``, ``a_M M + a_K K``: Rayleigh damping on the tangent itself, as
    SOFA's ``rayleighStiffness`` on the current stiffness matrix, so that the exact modal plant
    of the model exists — the two differ by ``a_K`` times the geometric stiffness),
    ``H = H(u0)`` and the output rows re-derived at ``u0`` (the marker rows do not change, the
    cable rows become ``H(u0)``). ``M``, names, tensions and Rayleigh coefficients are kept.

    Parameters
    ----------
    body : CorotationalBody
    mech : MechanicalModel
        The model of the same body (its ``M``, ``a_M``, ``a_K``, names, tensions; ``C_m``,
        ``C_t`` linearised at ``mech.equilibrium`` or at rest).
    equilibrium : Equilibrium
        From :func:`solve_equilibrium` with ``mech.pretension`` (or other tensions).
    damping : {"rotated", "tangent"}
        The stiffness of the Rayleigh damping's stiffness part (above).

    Returns
    -------
    MechanicalModel
        With ``equilibrium = u0``. At rest (``u0 = 0``, no tension) it equals ``mech`` up to
        rounding.
    """
    u0 = np.asarray(equilibrium.u, dtype=float).reshape(-1)
    if tuple(body.cables.names) != tuple(mech.cable_names):
        raise InputError(f"linearised model: the body's cables {list(body.cables.names)} are not the "
                         f"model's {list(mech.cable_names)}")
    if u0.size != body.n or mech.n != body.n:
        raise InputError(f"linearised model: the body has {body.n} DOFs, the model {mech.n}, u0 {u0.size}")
    lam0 = np.asarray(equilibrium.tension, dtype=float)
    u_lin = np.zeros(body.n) if mech.equilibrium is None else np.asarray(mech.equilibrium, dtype=float)
    J_old = body.base_output_jacobian(u_lin)
    T_m = output_combinations(mech.C_m, J_old, "C_m")
    T_t = output_combinations(mech.C_t, J_old, "C_t")
    state = body.elasticity.element_state(u0)
    K = body.static_tangent(u0, lam0, state)
    K = sp.csr_matrix(0.5 * (K + K.T))
    if damping not in ("rotated", "tangent"):
        raise ValueError(f"damping must be 'rotated' or 'tangent', got {damping!r}")
    K_D = body.elasticity.rotated_stiffness(u0, state) if damping == "rotated" else K
    D = sp.csr_matrix(mech.rayleigh_mass * mech.M + mech.rayleigh_stiffness * K_D)
    H = body.cables.jacobian(u0)
    J = body.base_output_jacobian(u0)
    C_m = sp.csr_matrix(sp.csr_matrix(T_m) @ J)
    C_t = sp.csr_matrix(sp.csr_matrix(T_t) @ J)
    for A in (K, D, H, C_m, C_t):
        A.eliminate_zeros()
        A.sort_indices()
    return MechanicalModel(
        M=mech.M, K=K, D=D, H=H, C_m=C_m, C_t=C_t, measured_names=mech.measured_names,
        tracked_names=mech.tracked_names, cable_names=mech.cable_names, free_dofs=mech.free_dofs,
        n_nodes=mech.n_nodes, pretension=mech.pretension, tension_min=mech.tension_min,
        tension_max=mech.tension_max, rayleigh_mass=mech.rayleigh_mass,
        rayleigh_stiffness=mech.rayleigh_stiffness, equilibrium=u0.copy())
