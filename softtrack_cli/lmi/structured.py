"""LMIs in matrix variables, solved by CVXOPT's cone solver with a Kronecker Schur complement.

Why this module exists. An interior-point method for an SDP spends its time on the Schur
complement ``H = Gᵀ W⁻¹ W⁻ᵀ G`` (one per iteration, ``W`` the Nesterov–Todd scaling). Given
``G`` as a sparse matrix, a general solver forms ``W⁻ᵀG`` column by column and then
``(W⁻ᵀG)ᵀ(W⁻ᵀG)``: ``O(N² Σ_k n_k²)`` flops for ``N`` scalar variables and PSD blocks of
``n_k`` rows. For the controller LMI (33'') at r = 26 (``N`` = 1828, blocks of 116, 60, 56 and
56 rows) that is 4·10¹⁰ flops per iteration, and CVXOPT through cvxpy took 250–300 s.

The LMIs of method.md §5–§7 are affine in *matrix* variables: every block is

    F(x) = C + Σ_terms (L V Rᵀ + R Vᵀ Lᵀ) + Σ_scalars s F_s  ⪰ 0,

with ``V`` a matrix variable (symmetric ``X_t`` or full ``Y``) and ``L``, ``R`` constant. With
``S = W⁻¹W⁻ᵀ``'s congruence factor (``S = rti rtiᵀ`` for CVXOPT's ``W(Z) = rᵀ Z r``) the
Schur complement of two terms is a sum of Kronecker products (column-major ``vec``,
``K`` the commutation matrix, ``vec Wᵀ = K vec W``) ::

    ⟨A_t(V), S A_u(W) S⟩ = 2 vec(V)ᵀ [ (R_tᵀ S R_u) ⊗ (L_tᵀ S L_u)
                                      + ((R_tᵀ S L_u) ⊗ (L_tᵀ S R_u)) K ] vec(W)

so ``H`` costs ``O(q⁴)`` per pair of terms (``q`` the variable's size, 56 at r = 26), formed by
one matrix product over all pairs, instead of ``O(N² n²)``. A scalar ``s`` with matrix
``F_s`` contributes ``tr(F_s S F_s' S)`` and, against a matrix variable, the adjoint
``A*(S F_s S) = 2 Σ_u L_uᵀ (S F_s S) R_u``.

The rest is CVXOPT's ``conelp`` (primal–dual path following with NT scaling): this module
gives it ``G`` and ``h`` as sparse/dense matrices (for its residuals) and a ``kktsolver`` that
factors ``H`` by Cholesky. The KKT system it solves is the one of ``cvxopt.misc.kkt_chol``
without equality constraints ::

    H u_x = b_x + Gᵀ W⁻¹ W⁻ᵀ b_z,      W u_z = W⁻ᵀ (G u_x − b_z).

Nothing here decides whether a solution is right: the designs re-check every LMI from the
stored float64 matrices (``verify.py``), as for every other solver.

Variables are parametrised column-major: a symmetric ``q×q`` variable by its lower triangle
(``V = Σ_{i≥j} x_ij (E_ij + E_ji)``, ``x_ii E_ii`` on the diagonal), a full ``p×q`` variable by
``vec V``. A CVXOPT ``'s'`` vector holds each block as its full column-major ``n×n`` matrix.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from ..errors import InputError, NumericalError

#: Relative diagonal shift tried when the (unit-diagonal scaled) Schur complement is not
#: numerically positive definite near the optimum (the LMI (33'') is nearly degenerate there,
#: controller.py); 1e-13 of a unit diagonal changes the Newton step at rounding level.
SCHUR_SHIFT: float = 1e-13

#: Shifts are multiplied by this factor until the Cholesky factorisation succeeds.
SCHUR_SHIFT_GROWTH: float = 100.0

#: At most this many shifted factorisations are tried before the step is refused.
SCHUR_SHIFT_TRIES: int = 6

#: BLAS threads while the structured solver runs: its work is many small products (slabs of
#: q³ entries, the 2×2 epigraph blocks), where a second BLAS thread costs more than it gives
#: and, on a machine whose other core is busy, made the trunk's r = 6 solve 8× slower (7.7 s
#: instead of 0.94 s); the one large operation, the Cholesky factor of H, loses little.
BLAS_THREADS: int = 1

#: CVXOPT options used unless the caller overrides them: CVXOPT's own defaults, whose
#: relative gap of 1e-6 is three digits tighter than the generic CVXOPT path
#: (sdp.DEFAULT_SOLVER_OPTIONS) and which this factorisation reaches. Feasibility 1e-8 is too
#: tight: on a 12-state test chain the dual residual settled at 1e-8 and the iterates then
#: diverged for lack of a stopping point.
DEFAULT_OPTIONS: dict[str, Any] = {"feastol": 1e-7, "reltol": 1e-6, "abstol": 1e-7, "maxiters": 100}


@dataclass(frozen=True, eq=False)
class MatrixVariable:
    """A decision variable of a :class:`StructuredLMI`.

    Attributes
    ----------
    name : str
    shape : (int, int)
        ``(q, q)`` for a symmetric variable, ``(p, q)`` for a full one, ``(1, 1)`` for a scalar.
    symmetric : bool
    offset : int
        Position of its first parameter in the problem's vector ``x``.
    """

    name: str
    shape: tuple[int, int]
    symmetric: bool
    offset: int

    @property
    def size(self) -> int:
        """Number of scalar parameters."""
        p, q = self.shape
        return q * (q + 1) // 2 if self.symmetric else p * q

    @property
    def is_scalar(self) -> bool:
        return self.shape == (1, 1)

    @property
    def params(self) -> slice:
        return slice(self.offset, self.offset + self.size)

    def expansion(self) -> sp.csr_matrix:
        """``P`` with ``vec(V) = P x_V``, (p q, size) sparse (column-major ``vec``)."""
        p, q = self.shape
        if not self.symmetric:
            return sp.identity(p * q, format="csr")
        i, j = _lower_indices(q)
        k = np.arange(i.size)
        rows = np.concatenate([i + q * j, (j + q * i)[i != j]])
        cols = np.concatenate([k, k[i != j]])
        return sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(q * q, i.size))

    def matrix(self, x: np.ndarray) -> np.ndarray:
        """The value of the variable from the parameters ``x`` of the whole problem."""
        p, q = self.shape
        vals = np.asarray(x, float)[self.params]
        if not self.symmetric:
            return vals.reshape((p, q), order="F")
        i, j = _lower_indices(q)
        V = np.zeros((q, q))
        V[i, j] = vals
        V[j, i] = vals
        return V


def _lower_indices(q: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of the lower triangle, column-major (i ≥ j, j outer)."""
    j, i = np.triu_indices(q)  # (j ≤ i) pairs, row-major over j: column-major lower triangle
    return i, j


@dataclass(eq=False)
class LMIBlock:
    """One constraint ``F(x) ⪰ 0`` of size ``n`` (module docstring).

    Build it with :meth:`StructuredLMI.block`, then :meth:`add`, :meth:`add_scalar` and
    :meth:`add_constant`.
    """

    name: str
    size: int
    constant: np.ndarray
    terms: list = field(default_factory=list)         # (MatrixVariable, L (n, p), R (n, q))
    scalar_terms: list = field(default_factory=list)  # (MatrixVariable, F (n, n))

    def add(self, var: MatrixVariable, L: np.ndarray, R: np.ndarray) -> "LMIBlock":
        """Add ``L V Rᵀ + R Vᵀ Lᵀ`` (``L`` (n, p), ``R`` (n, q) for ``V`` (p, q))."""
        L, R = np.asarray(L, float), np.asarray(R, float)
        p, q = var.shape
        if var.is_scalar:
            raise InputError(f"LMI block {self.name!r}: use add_scalar for the scalar {var.name!r}")
        if L.shape != (self.size, p) or R.shape != (self.size, q):
            raise InputError(f"LMI block {self.name!r}: term in {var.name!r} needs L ({self.size}, {p}) "
                             f"and R ({self.size}, {q}), got {L.shape} and {R.shape}")
        self.terms.append((var, L, R))
        return self

    def add_scalar(self, var: MatrixVariable, F: np.ndarray) -> "LMIBlock":
        """Add ``s F`` for a scalar variable ``s`` (``F`` symmetric, (n, n))."""
        F = np.asarray(F, float)
        if not var.is_scalar:
            raise InputError(f"LMI block {self.name!r}: {var.name!r} is not a scalar")
        if F.shape != (self.size, self.size) or not np.array_equal(F, F.T):
            raise InputError(f"LMI block {self.name!r}: the matrix of {var.name!r} must be exactly "
                             f"symmetric, ({self.size}, {self.size})")
        self.scalar_terms.append((var, F))
        return self

    def add_constant(self, C: np.ndarray) -> "LMIBlock":
        """Add a constant symmetric matrix."""
        C = np.asarray(C, float)
        if C.shape != (self.size, self.size) or not np.array_equal(C, C.T):
            raise InputError(f"LMI block {self.name!r}: the constant must be exactly symmetric")
        self.constant = self.constant + C
        return self

    def value(self, values: dict[str, np.ndarray]) -> np.ndarray:
        """``F`` at the given variable values (by name), exactly symmetric."""
        F = self.constant.copy()
        for var, L, R in self.terms:
            T = L @ np.asarray(values[var.name], float) @ R.T
            F += T + T.T
        for var, M in self.scalar_terms:
            F += float(np.asarray(values[var.name]).reshape(())) * M
        return 0.5 * (F + F.T)

    def operator_matrix(self, n_params: int) -> sp.csr_matrix:
        """``A`` with ``vec F(x) − vec C = A x``, (n², n_params) sparse."""
        n = self.size
        parts = []
        for var, L, R in self.terms:
            p, q = var.shape
            Ls, Rs = sp.csr_matrix(L), sp.csr_matrix(R)
            # vec(L V Rᵀ) = (R ⊗ L) vec V;  vec(R Vᵀ Lᵀ) = (L ⊗ R) vec Vᵀ = (L ⊗ R) K vec V
            A = sp.kron(Rs, Ls, format="csr") + sp.kron(Ls, Rs, format="csr") @ _commutation(p, q)
            A = A @ var.expansion()
            parts.append((var, sp.csr_matrix(A)))
        for var, M in self.scalar_terms:
            parts.append((var, sp.csr_matrix(M.reshape(-1, 1, order="F"))))
        out = sp.csr_matrix((n * n, n_params))
        for var, A in parts:
            embed = sp.csr_matrix((np.ones(var.size), (np.arange(var.size), np.arange(var.offset, var.offset + var.size))),
                                  shape=(var.size, n_params))
            out = out + A @ embed
        return sp.csr_matrix(out)


def _commutation(p: int, q: int) -> sp.csr_matrix:
    """``K`` with ``vec(Vᵀ) = K vec(V)`` for ``V`` (p, q), column-major."""
    idx = np.arange(p * q).reshape((p, q), order="F")   # idx[i, j] = position of V_ij in vec V
    rows = np.arange(p * q)                              # position in vec(Vᵀ), (q, p) column-major
    cols = idx.T.reshape(-1, order="F")
    return sp.csr_matrix((np.ones(p * q), (rows, cols)), shape=(p * q, p * q))


class StructuredLMI:
    """A linear objective over matrix variables with LMI constraints (module docstring)."""

    def __init__(self) -> None:
        self.variables: list[MatrixVariable] = []
        self.blocks: list[LMIBlock] = []
        self._objective: dict[str, float] = {}
        self._n = 0

    @property
    def n_params(self) -> int:
        """Scalar decision variables."""
        return self._n

    def variable(self, name: str, shape: tuple[int, int], symmetric: bool = False) -> MatrixVariable:
        """Declare a matrix variable (symmetric variables must be square)."""
        p, q = (int(shape[0]), int(shape[1]))
        if symmetric and p != q:
            raise InputError(f"symmetric variable {name!r} must be square, got {shape}")
        if any(v.name == name for v in self.variables):
            raise InputError(f"variable {name!r} declared twice")
        var = MatrixVariable(name, (p, q), bool(symmetric), self._n)
        self.variables.append(var)
        self._n += var.size
        return var

    def scalar(self, name: str) -> MatrixVariable:
        """Declare a scalar variable."""
        return self.variable(name, (1, 1), symmetric=True)

    def block(self, name: str, size: int) -> LMIBlock:
        """Declare a constraint ``F ⪰ 0`` of ``size`` rows, with ``F = 0`` until terms are added."""
        blk = LMIBlock(name, int(size), np.zeros((int(size), int(size))))
        self.blocks.append(blk)
        return blk

    def minimise(self, weights: dict[MatrixVariable, float]) -> None:
        """The objective ``Σ w_s s`` over scalar variables."""
        for var, w in weights.items():
            if not var.is_scalar:
                raise InputError(f"objective: {var.name!r} is not a scalar")
            self._objective[var.name] = self._objective.get(var.name, 0.0) + float(w)

    def objective_vector(self) -> np.ndarray:
        c = np.zeros(self._n)
        for var in self.variables:
            if var.name in self._objective:
                c[var.offset] = self._objective[var.name]
        return c

    def values(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Every variable's value (by name) from the parameter vector."""
        return {v.name: v.matrix(x) for v in self.variables}

    # -- the Schur complement ---------------------------------------------------------------
    def schur_complement(self, congruences: list[np.ndarray]) -> np.ndarray:
        """``H = Σ_k A_kᵀ (S_k ⊗ S_k) A_k`` with the trace inner product (module docstring).

        Parameters
        ----------
        congruences : list of (n_k, n_k) float
            ``S_k`` per block (symmetric positive definite).

        Returns
        -------
        (n_params, n_params) float, symmetric
        """
        H = np.zeros((self._n, self._n))
        # the Kronecker factors of every pair of terms, collected over all blocks per pair of
        # variables, so that each pair costs one stacked product and one projection
        factors: dict[tuple[int, int], tuple[MatrixVariable, MatrixVariable, list, list, list, list]] = {}
        for blk, S in zip(self.blocks, congruences):
            S = np.asarray(S, float)
            groups = _merged_terms(blk)
            SL = [[S @ L for L, _ in terms] for _, terms in groups]
            SR = [[S @ R for _, R in terms] for _, terms in groups]
            for a in range(len(groups)):
                for b in range(a, len(groups)):
                    ia, ib = (a, b) if groups[a][0].offset <= groups[b][0].offset else (b, a)
                    (va, ta), (vb, tb) = groups[ia], groups[ib]
                    entry = factors.setdefault((va.offset, vb.offset), (va, vb, [], [], [], []))
                    for Lt, Rt in ta:
                        for SLu, SRu in zip(SL[ib], SR[ib]):
                            entry[2].append(Rt.T @ SRu)   # R_tᵀ S R_u: q_a × q_b
                            entry[3].append(Lt.T @ SLu)   # L_tᵀ S L_u: p_a × p_b
                            entry[4].append(Rt.T @ SLu)   # R_tᵀ S L_u: q_a × p_b
                            entry[5].append(Lt.T @ SRu)   # L_tᵀ S R_u: p_a × q_b
            _add_scalar_schur(H, blk, S, groups)
        for va, vb, A1, B1, A2, B2 in factors.values():
            block = _pair_schur(va, vb, A1, B1, A2, B2)
            H[va.params, vb.params] += block
            if vb.offset != va.offset:
                H[vb.params, va.params] += block.T
        return 0.5 * (H + H.T)


def _merged_terms(blk: LMIBlock) -> list[tuple[MatrixVariable, list]]:
    """The block's terms grouped by variable, with terms of equal ``R`` merged.

    ``L V Rᵀ + L' V Rᵀ = (L + L') V Rᵀ``: the Schur complement costs one Kronecker product per
    *pair* of terms, so merging (33'')'s three ``X_t`` terms on the first block column into
    one divides that work by up to nine.
    """
    groups: dict[int, tuple[MatrixVariable, list]] = {}
    for var, L, R in blk.terms:
        terms = groups.setdefault(var.offset, (var, []))[1]
        for k, (Lk, Rk) in enumerate(terms):
            if Rk is R or np.array_equal(Rk, R):
                terms[k] = (Lk + L, Rk)
                break
        else:
            terms.append((L, R))
    return list(groups.values())


def _param_entries(var: MatrixVariable) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Where each parameter of ``var`` sits in ``V``: ``[(rows, cols, weights), ...]``.

    ``V = Σ_k x_k Σ_variants w E_{rows[k], cols[k]}``: a full variable has one variant (its
    ``vec`` position), a symmetric one two (``(i, j)`` and, off the diagonal, ``(j, i)``).
    """
    p, q = var.shape
    if not var.symmetric:
        j, i = np.divmod(np.arange(p * q), p)          # column-major: k = i + p j
        return [(i, j, np.ones(p * q))]
    i, j = _lower_indices(q)
    return [(i, j, np.ones(i.size)), (j, i, (i != j).astype(float))]


def _pair_schur(va: MatrixVariable, vb: MatrixVariable, A1: list, B1: list, A2: list,
                B2: list) -> np.ndarray:
    """The ``(V, W)`` block of ``H`` from the Kronecker factors of every pair of terms.

    The coefficient of ``V_{i1 j1} W_{i2 j2}`` is
    ``2 (Σ A1[j1, j2] B1[i1, i2] + Σ A2[j1, i2] B2[i1, j2])`` (module docstring; the second sum
    is the term on ``vec Wᵀ``, read in ``W``'s own indices). It is formed one column ``j1`` of
    ``V`` at a time, a ``p_a × q_b p_b`` slab that stays in cache, projected on ``W``'s
    parameters and added to the rows of ``V``'s parameters it belongs to.
    """
    pa, qa = va.shape
    pb, qb = vb.shape
    A1, B1, A2, B2 = (np.asarray(x) for x in (A1, B1, A2, B2))   # (T, qa, qb) (T, pa, pb) ...
    out = np.zeros((va.size, vb.size))
    row_param = _param_index(va)                                 # (pa, qa): parameter of V_ij
    for j1 in range(qa):
        slab = np.tensordot(B1, A1[:, j1, :], axes=(0, 0)).transpose(0, 2, 1)   # [i1, j2, i2]
        slab = slab + np.tensordot(B2, A2[:, j1, :], axes=(0, 0))               # [i1, j2, i2]
        cols = _project_rows(slab.reshape(pa, qb * pb).T, vb).T                 # (pa, size_b)
        out[row_param[:, j1]] += cols          # distinct parameters within one column j1
    return 2.0 * out


def _project_rows(F: np.ndarray, var: MatrixVariable) -> np.ndarray:
    """``Pᵀ F`` for the parameter expansion ``P`` of ``var`` (rows of ``F`` indexed by ``vec V``)."""
    if not var.symmetric:
        return F
    q = var.shape[0]
    i, j = _lower_indices(q)
    out = F[i + q * j]
    off = i != j
    out[off] += F[(j + q * i)[off]]
    return out


def _param_index(var: MatrixVariable) -> np.ndarray:
    """``idx[i, j]``: the parameter of ``var`` that entry ``V_ij`` belongs to, (p, q) int."""
    p, q = var.shape
    if not var.symmetric:
        return np.arange(p * q).reshape((p, q), order="F")
    i, j = _lower_indices(q)
    idx = np.empty((q, q), dtype=int)
    idx[i, j] = np.arange(i.size)
    idx[j, i] = np.arange(i.size)
    return idx


def _add_scalar_schur(H: np.ndarray, blk: LMIBlock, S: np.ndarray, groups: list) -> None:
    """The rows and columns of ``H`` of the block's scalar variables (module docstring)."""
    scal = blk.scalar_terms
    if not scal:
        return
    SFS = [(v, S @ F @ S) for v, F in scal]
    for vi, Fi in scal:
        for vj, SFjS in SFS:
            H[vi.offset, vj.offset] += float(np.sum(Fi * SFjS))
    for vs, SFsS in SFS:
        for var, terms in groups:
            adj = sum(L.T @ SFsS @ R for L, R in terms)           # A*(Z)/2 in matrix form
            row = 2.0 * _project_rows(adj.reshape(-1, 1, order="F"), var).ravel()
            H[vs.offset, var.params] += row
            H[var.params, vs.offset] += row


# -- the solver ---------------------------------------------------------------------------
@dataclass(frozen=True)
class StructuredSolution:
    """What :func:`solve` returns.

    Attributes
    ----------
    status : str
        CVXOPT's status: ``"optimal"``, ``"primal infeasible"``, ``"dual infeasible"`` or
        ``"unknown"``.
    values : dict of str to ndarray
        Every variable (a scalar as a (1, 1) array).
    objective : float
    iterations : int
    solve_time_s : float, s
        Wall time of ``conelp``.
    setup_time_s : float, s
        Building ``G`` and ``h``.
    gap, relative_gap, primal_infeasibility, dual_infeasibility : float
        CVXOPT's figures at the end.
    shifted_factorisations : int
        Schur complements that needed a diagonal shift (:data:`SCHUR_SHIFT`).
    """

    status: str
    values: dict
    objective: float
    iterations: int
    solve_time_s: float
    setup_time_s: float
    gap: float
    relative_gap: float
    primal_infeasibility: float
    dual_infeasibility: float
    shifted_factorisations: int = 0


def _sym_from_lower(v: np.ndarray, n: int) -> np.ndarray:
    """A CVXOPT ``'s'`` segment (column-major n², lower triangle meaningful) made symmetric."""
    Z = v.reshape((n, n), order="F")
    low = np.tril(Z)
    return (low + np.tril(Z, -1).T).reshape(-1, order="F")


def _factor_schur(H: np.ndarray) -> tuple[Callable[[np.ndarray], np.ndarray], bool]:
    """Cholesky of ``H`` after unit-diagonal scaling, with a small shift if needed."""
    d = np.sqrt(np.maximum(np.diag(H), np.finfo(float).tiny))
    Hs = H / d[:, None] / d[None, :]
    shift = 0.0
    for attempt in range(SCHUR_SHIFT_TRIES + 1):
        try:
            c = sla.cho_factor(Hs + shift * np.eye(H.shape[0]) if shift else Hs, lower=True,
                               check_finite=False)
            return (lambda b: sla.cho_solve(c, b / d, check_finite=False) / d), bool(shift)
        except np.linalg.LinAlgError:
            shift = SCHUR_SHIFT if shift == 0.0 else shift * SCHUR_SHIFT_GROWTH
    raise ArithmeticError("the Schur complement is not positive definite")


def solve(problem: StructuredLMI, options: dict[str, Any] | None = None) -> StructuredSolution:
    """Solve ``min cᵀx  s.t.  F_k(x) ⪰ 0`` with CVXOPT's ``conelp`` and the Kronecker KKT solver.

    Parameters
    ----------
    problem : StructuredLMI
    options : dict, optional
        CVXOPT options (``feastol``, ``reltol``, ``abstol``, ``maxiters``, ...), over
        :data:`DEFAULT_OPTIONS`.

    Returns
    -------
    StructuredSolution
        With whatever status CVXOPT ended with; the caller decides what is acceptable.

    Raises
    ------
    NumericalError
        CVXOPT stopped with an arithmetic error it could not recover from.
    """
    from cvxopt import matrix, misc, solvers, spmatrix

    t0 = time.perf_counter()
    n = problem.n_params
    sizes = [b.size for b in problem.blocks]
    A_rows = [b.operator_matrix(n) for b in problem.blocks]
    G_np = -sp.vstack(A_rows, format="coo")
    h_np = np.concatenate([b.constant.reshape(-1, order="F") for b in problem.blocks])
    G = spmatrix(G_np.data.tolist(), G_np.row.tolist(), G_np.col.tolist(), size=G_np.shape)
    G_csr, G_T = G_np.tocsr(), sp.csr_matrix(G_np.T)   # for the products in every KKT solve
    h = matrix(h_np)
    c = matrix(problem.objective_vector())
    dims = {"l": 0, "q": [], "s": sizes}
    A = spmatrix([], [], [], (0, n))
    b = matrix(0.0, (0, 1))
    offsets = np.cumsum([0] + [k * k for k in sizes])
    shifted = [0]

    def kktsolver(W: dict) -> Callable:
        congruences = [np.array(rti) @ np.array(rti).T for rti in W["rti"]]
        H = problem.schur_complement(congruences)
        solve_H, was_shifted = _factor_schur(H)
        shifted[0] += int(was_shifted)

        def symmetric(v) -> np.ndarray:
            # CVXOPT keeps only the lower triangle of an 's' block meaningful (misc.scale
            # leaves the upper one stale): rebuild each block from it
            out = np.array(v).ravel()
            for k, size in enumerate(sizes):
                seg = slice(offsets[k], offsets[k + 1])
                out[seg] = _sym_from_lower(out[seg], size)
            return out

        def kkt(x, y, z):
            bz = matrix(symmetric(z))
            misc.scale(bz, W, trans="T", inverse="I")          # W⁻ᵀ b_z
            bz = matrix(symmetric(bz))
            wb = matrix(bz)
            misc.scale(wb, W, inverse="I")                     # W⁻¹ W⁻ᵀ b_z
            rhs = np.array(x).ravel() + G_T @ symmetric(wb)
            ux = solve_H(rhs)
            gx = matrix(np.asarray(G_csr @ ux).ravel())
            misc.scale(gx, W, trans="T", inverse="I")          # W⁻ᵀ G u_x
            x[:] = matrix(ux)
            z[:] = matrix(symmetric(gx)) - bz                  # W u_z = W⁻ᵀ (G u_x − b_z)

        return kkt

    opts = dict(DEFAULT_OPTIONS)
    opts.update(options or {})
    opts.setdefault("show_progress", False)
    setup = time.perf_counter() - t0
    from threadpoolctl import threadpool_limits

    t1 = time.perf_counter()
    try:
        with threadpool_limits(limits=BLAS_THREADS, user_api="blas"):
            sol = solvers.conelp(c, G, h, dims, A, b, kktsolver=kktsolver, options=opts)
    except ArithmeticError as exc:
        raise NumericalError(f"structured LMI solver: {exc}") from None
    wall = time.perf_counter() - t1
    x = np.array(sol["x"]).ravel() if sol["x"] is not None else np.full(n, np.nan)
    return StructuredSolution(
        status=str(sol["status"]), values=problem.values(x),
        objective=float(sol["primal objective"]) if sol["primal objective"] is not None else float("nan"),
        iterations=int(sol["iterations"]), solve_time_s=wall, setup_time_s=setup,
        gap=float(sol["gap"]) if sol["gap"] is not None else float("nan"),
        relative_gap=float(sol["relative gap"]) if sol["relative gap"] is not None else float("nan"),
        primal_infeasibility=float(sol["primal infeasibility"]) if sol["primal infeasibility"] is not None else float("nan"),
        dual_infeasibility=float(sol["dual infeasibility"]) if sol["dual infeasibility"] is not None else float("nan"),
        shifted_factorisations=shifted[0])
