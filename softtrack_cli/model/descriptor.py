"""The sparse descriptor form of the backward-Euler model (method.md §2, (48), (51), (55)).

With the state ``x = (v, q)`` of (48) and ``S = M + hD + h²K`` of (51), one backward-Euler
step is the descriptor system ::

    E x⁺ = F x + G u,     y = C x,
    E = [[S, 0], [−h I, I]],   F = [[M', −h K], [0, I]],   G = [[h Hᵀ], [0]],

with ``M' = M`` for the exact scheme (the default) and ``M' = M + hD`` for the paper's (55)
(``scheme="paper-eq55"``, whose ``A11 = S⁻¹(M + hD) = I − h²S⁻¹K``). The state matrix
``A = E⁻¹F`` is dense and never formed: :class:`DiscreteSystem` factorises ``S`` once and
applies ``A``, ``Aᵀ``, ``B = E⁻¹G``, ``Bᵀ`` through one sparse solve each.

Shifted solves (for interpolation, transfer functions, IRKA). For ``σ ≠ 1``, ::

    σE − F = [[σS − M', hK], [−σh I, (σ − 1) I]].

Eliminating the second block row, ``q = (r_q + σh v) / (σ − 1)``, leaves the n×n system ::

    Z(σ) v = r_v − (h / (σ − 1)) K r_q,      Z(σ) = σS − M' + (σh² / (σ − 1)) K,

and for the transpose ``(σE − F)ᵀ = [[σS − M', −σh I], [hK, (σ − 1) I]]`` (``S, M', K``
symmetric) the same ``Z(σ)`` appears: ``Z(σ) a = r_v + (σh / (σ − 1)) r_q``,
``b = (r_q − hK a) / (σ − 1)``. ``Z(σ)`` is complex *symmetric* (``Zᵀ = Z``), so one factor
per shift serves both. At ``σ = 1`` (the DC point) the pencil is
``[[S − M', hK], [−h I, 0]]``: ``v = −r_q / h`` and ``hK q = r_v − (S − M') v``, one solve
with ``K`` (SPD once the fixed DOFs are eliminated); it is handled exactly, not refused.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import InputError, NumericalError
from ..fem.types import MechanicalModel
from ..linsolve import Factor, factorize
from .plant import mechanical_energy

#: |σ − 1| below this is treated as the DC point σ = 1 (the Schur complement of the pencil
#: has a 1/(σ − 1) factor; below this distance the exact σ = 1 elimination is used instead).
DC_SHIFT_TOL: float = 1e-13

#: Number of shifted factors kept (each is a full n×n sparse factor; IRKA uses ≤ r shifts
#: per iteration and revisits none of them after the next, so a small cache suffices).
SHIFT_CACHE_SIZE: int = 16

#: Relative tolerance under which two output rows are considered the same row when the
#: measured and tracked outputs are stacked (``which="all"``).
OUTPUT_DEDUPE_RTOL: float = 1e-12

#: Column ordering of the SuperLU factorisation of complex (or real indefinite) shifted
#: matrices (see ``_factorize_shifted`` for the measurements behind it).
SHIFTED_LU_ORDERING: str = "COLAMD"

SCHEMES = ("exact", "paper-eq55")
OUTPUT_SELECTIONS = ("measured", "tracked", "all")


def _csr(a, shape: tuple[int, int] | None = None, name: str = "matrix") -> sp.csr_matrix:
    out = sp.csr_matrix(a, dtype=float)
    if shape is not None and out.shape != shape:
        raise InputError(f"descriptor model: {name} has shape {out.shape}, expected {shape}")
    return out


def _stack_unique_rows(blocks: list[sp.csr_matrix]) -> sp.csr_matrix:
    """Stack sparse row blocks, dropping rows equal (to ``OUTPUT_DEDUPE_RTOL``) to an earlier one."""
    rows: list[sp.csr_matrix] = []
    for block in blocks:
        for i in range(block.shape[0]):
            row = block.getrow(i)
            nrm = spla.norm(row) if row.nnz else 0.0
            duplicate = False
            for kept in rows:
                diff = spla.norm(kept - row) if (kept.nnz or row.nnz) else 0.0
                if diff <= OUTPUT_DEDUPE_RTOL * max(nrm, 1e-300):
                    duplicate = True
                    break
            if not duplicate:
                rows.append(row)
    return sp.vstack(rows, format="csr") if rows else sp.csr_matrix((0, blocks[0].shape[1]))


@dataclass(frozen=True)
class DescriptorModel:
    """The backward-Euler model ``E x⁺ = F x + G u`` in sparse blocks (method.md §2).

    Attributes
    ----------
    M : (n, n) sparse csr, kg
        Mass, SPD.
    K : (n, n) sparse csr, N/m
        Stiffness, SPD on the free DOFs.
    D : (n, n) sparse csr, N s/m
        Damping (Rayleigh ``a_M M + a_K K``).
    H : (m, n) sparse csr, dimensionless
        Cable matrix; the nodal forces are ``Hᵀ u`` (N).
    C_m : (p_m, n) sparse csr
        Measured outputs, acting on ``q``.
    C_t : (p_t, n) sparse csr
        Tracked outputs, acting on ``q``.
    h : float, s
        Time step.
    scheme : {"exact", "paper-eq55"}
        ``"exact"``: ``S v⁺ = M v − hKq + hHᵀu``; ``"paper-eq55"``: ``M + hD`` in place of
        ``M`` (the paper's (55), no damping force at the previous step).
    """

    M: sp.csr_matrix
    K: sp.csr_matrix
    D: sp.csr_matrix
    H: sp.csr_matrix
    C_m: sp.csr_matrix
    C_t: sp.csr_matrix
    h: float
    scheme: str = "exact"

    def __post_init__(self) -> None:
        n = sp.csr_matrix(self.M).shape[0]
        object.__setattr__(self, "M", _csr(self.M, (n, n), "M"))
        object.__setattr__(self, "K", _csr(self.K, (n, n), "K"))
        object.__setattr__(self, "D", _csr(self.D, (n, n), "D"))
        H = _csr(self.H, None, "H")
        if H.shape[1] != n:
            raise InputError(f"descriptor model: H has {H.shape[1]} columns, M has {n} rows")
        object.__setattr__(self, "H", H)
        for name in ("C_m", "C_t"):
            C = _csr(getattr(self, name), None, name)
            if C.shape[1] != n:
                raise InputError(f"descriptor model: {name} has {C.shape[1]} columns, expected n = {n}")
            object.__setattr__(self, name, C)
        if not (np.isfinite(self.h) and self.h > 0):
            raise InputError(f"descriptor model: time step h must be positive, got {self.h!r}")
        object.__setattr__(self, "h", float(self.h))
        if self.scheme not in SCHEMES:
            raise InputError(f"descriptor model: scheme must be one of {SCHEMES}, got {self.scheme!r}")

    @classmethod
    def from_mechanical(cls, mech: MechanicalModel, h: float, scheme: str = "exact") -> "DescriptorModel":
        """Build the descriptor model of a linearised mechanical model at step ``h`` (s)."""
        return cls(M=mech.M, K=mech.K, D=mech.D, H=mech.H, C_m=mech.C_m, C_t=mech.C_t, h=h, scheme=scheme)

    # -- sizes --------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of DOFs (``q`` has ``n`` entries)."""
        return self.M.shape[0]

    @property
    def nx(self) -> int:
        """Number of states, ``2n``."""
        return 2 * self.M.shape[0]

    @property
    def m(self) -> int:
        """Number of inputs (cables)."""
        return self.H.shape[0]

    @property
    def p_m(self) -> int:
        """Number of measured outputs."""
        return self.C_m.shape[0]

    @property
    def p_t(self) -> int:
        """Number of tracked outputs."""
        return self.C_t.shape[0]

    # -- blocks -------------------------------------------------------------------------
    def M_prev(self) -> sp.csr_matrix:
        """``M'``: the matrix multiplying ``v`` on the right of the step (``M`` or ``M + hD``)."""
        if self.scheme == "paper-eq55":
            return (self.M + self.h * self.D).tocsr()
        return self.M

    def S(self) -> sp.csc_matrix:
        """``S = M + hD + h²K`` (51), (n, n) sparse SPD."""
        h = self.h
        return sp.csc_matrix(self.M + h * self.D + (h * h) * self.K)

    def E(self) -> sp.csr_matrix:
        """``E = [[S, 0], [−hI, I]]``, (2n, 2n) sparse."""
        n, h = self.n, self.h
        eye = sp.identity(n, format="csr")
        return sp.bmat([[self.S(), None], [-h * eye, eye]], format="csr")

    def F(self) -> sp.csr_matrix:
        """``F = [[M', −hK], [0, I]]``, (2n, 2n) sparse."""
        n, h = self.n, self.h
        eye = sp.identity(n, format="csr")
        return sp.bmat([[self.M_prev(), -h * self.K], [None, eye]], format="csr")

    def G(self) -> sp.csr_matrix:
        """``G = [[hHᵀ], [0]]``, (2n, m) sparse."""
        return sp.vstack([self.h * self.H.T, sp.csr_matrix((self.n, self.m))], format="csr")

    def dense_state_space(self) -> tuple[np.ndarray, np.ndarray]:
        """Dense ``A = E⁻¹F`` (2n, 2n) and ``B = E⁻¹G`` (2n, m), for small models only.

        One dense LU of ``E``; a large model is applied through solves with ``S`` instead
        (:class:`DiscreteSystem`).
        """
        import scipy.linalg as sla

        lu = sla.lu_factor(self.E().toarray())
        A = sla.lu_solve(lu, self.F().toarray())
        B = sla.lu_solve(lu, self.G().toarray())
        return A, B

    def output_matrix(self, which: str = "measured") -> sp.csr_matrix:
        """Output matrix ``[0, C_q]`` on ``x = (v, q)``.

        Parameters
        ----------
        which : {"measured", "tracked", "all"}
            ``"all"`` stacks the measured rows, then the tracked rows not already among them
            (exact duplicates removed), which is what the reducers fit.

        Returns
        -------
        (p, 2n) sparse csr
        """
        Cq = self.output_rows(which)
        return sp.hstack([sp.csr_matrix((Cq.shape[0], self.n)), Cq], format="csr")

    def output_rows(self, which: str = "measured") -> sp.csr_matrix:
        """The ``q``-part ``C_q`` of :meth:`output_matrix`, (p, n) sparse."""
        if which == "measured":
            return self.C_m
        if which == "tracked":
            return self.C_t
        if which == "all":
            cached = self.__dict__.get("_rows_all")
            if cached is None:
                cached = _stack_unique_rows([self.C_m, self.C_t])
                object.__setattr__(self, "_rows_all", cached)
            return cached
        raise InputError(f"output selection must be one of {OUTPUT_SELECTIONS}, got {which!r}")


def _factorize_shifted(Z: sp.csc_matrix) -> Factor:
    """SuperLU of a shifted matrix ``Z(σ)`` (complex, or real indefinite) with COLAMD ordering.

    Measured on the trunk (n = 4551, complex ``Z(σ)``, CPU time): COLAMD 0.10-0.13 s,
    ``MMD_AT_PLUS_A`` 0.8-6 s (erratic, with or without symmetric mode), ``MMD_ATA`` 2-6 s;
    for real matrices all orderings took 0.04-0.09 s. So complex shifts use COLAMD,
    unlike the real SPD ``S`` (CHOLMOD, or ``linsolve``'s MMD fallback).
    """
    return factorize(Z, backend="splu", permc_spec=SHIFTED_LU_ORDERING)


def _as_2d(X: np.ndarray, rows: int, name: str) -> tuple[np.ndarray, bool]:
    X = np.asarray(X)
    if X.shape[0] != rows:
        raise InputError(f"{name} has {X.shape[0]} rows, expected {rows}")
    if X.ndim == 1:
        return X[:, None], True
    if X.ndim != 2:
        raise InputError(f"{name} must be 1-D or 2-D, got shape {X.shape}")
    return X, False


class DiscreteSystem:
    """The factorised descriptor model: ``S`` factorised once, ``A`` applied through solves.

    Parameters
    ----------
    model : DescriptorModel
    backend : {"auto", "cholmod", "cvxopt", "splu"}
        Sparse factorisation backend (``softtrack_cli.linsolve``). Complex shifted
        systems always use SuperLU.

    Notes
    -----
    ``A = E⁻¹F = [[S⁻¹M', −hS⁻¹K], [hS⁻¹M', I − h²S⁻¹K]]`` and ``B = E⁻¹G = [[hS⁻¹Hᵀ],
    [h²S⁻¹Hᵀ]]`` (method.md §2); each of ``apply_A``, ``apply_AT``, ``apply_B``,
    ``apply_BT``, ``step`` costs one solve with ``S`` for all its columns. It is a
    :class:`~softtrack_cli.model.simulator.Simulator` whose internal state is the sampled
    state ``x`` itself.
    """

    #: How reports name this plant (:class:`~softtrack_cli.model.simulator.Simulator`).
    kind = "design-model"

    def __init__(self, model: DescriptorModel, backend: str = "auto") -> None:
        self.model = model
        self.backend = backend
        self._Mp = model.M_prev()
        self._K = model.K
        self._Ht = sp.csr_matrix(model.H.T)
        self._S = model.S()
        self._S_factor: Factor = factorize(self._S, spd=True, backend=backend)
        self._K_factor: Factor | None = None
        self._shift_cache: OrderedDict[complex, Factor] = OrderedDict()
        self.n_shift_factorizations = 0

    # -- sizes --------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of DOFs."""
        return self.model.n

    @property
    def nx(self) -> int:
        """Number of states ``2n``."""
        return self.model.nx

    @property
    def m(self) -> int:
        """Number of inputs."""
        return self.model.m

    @property
    def n_internal(self) -> int:
        """Length of the internal state: the sampled state itself, ``2n``."""
        return self.model.nx

    @property
    def h(self) -> float:
        """Control period, s."""
        return self.model.h

    def solve_S(self, rhs: np.ndarray) -> np.ndarray:
        """``S⁻¹ rhs`` with the cached factor; (n,) or (n, k)."""
        return self._S_factor.solve(rhs)

    # -- A, B and their transposes ------------------------------------------------------
    def apply_A(self, X: np.ndarray) -> np.ndarray:
        """``A X = E⁻¹ F X``.

        Parameters
        ----------
        X : (2n,) or (2n, k) array, real or complex

        Returns
        -------
        array of the shape of ``X``
        """
        X2, vec = _as_2d(X, self.nx, "X")
        n, h = self.n, self.model.h
        v, q = X2[:n], X2[n:]
        v_new = self.solve_S(self._Mp @ v - h * (self._K @ q))
        out = np.vstack([v_new, q + h * v_new])
        return out[:, 0] if vec else out

    def apply_AT(self, Y: np.ndarray) -> np.ndarray:
        """``Aᵀ Y = Fᵀ E⁻ᵀ Y`` (``S`` symmetric): ``z = S⁻¹(y_v + h y_q)``, ``[M'z; y_q − hKz]``."""
        Y2, vec = _as_2d(Y, self.nx, "Y")
        n, h = self.n, self.model.h
        z = self.solve_S(Y2[:n] + h * Y2[n:])
        out = np.vstack([self._Mp @ z, Y2[n:] - h * (self._K @ z)])
        return out[:, 0] if vec else out

    def apply_B(self, U: np.ndarray) -> np.ndarray:
        """``B U = E⁻¹ G U``: ``v = hS⁻¹HᵀU``, ``q = h v``; (m,) or (m, k) → (2n,) or (2n, k)."""
        U2, vec = _as_2d(U, self.m, "U")
        h = self.model.h
        v = self.solve_S(h * (self._Ht @ U2))
        out = np.vstack([v, h * v])
        return out[:, 0] if vec else out

    def apply_BT(self, Y: np.ndarray) -> np.ndarray:
        """``Bᵀ Y = Gᵀ E⁻ᵀ Y = h H S⁻¹(y_v + h y_q)``; (2n,) or (2n, k) → (m,) or (m, k)."""
        Y2, vec = _as_2d(Y, self.nx, "Y")
        n, h = self.n, self.model.h
        z = self.solve_S(Y2[:n] + h * Y2[n:])
        out = h * (self.model.H @ z)
        return out[:, 0] if vec else out

    def step(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """One backward-Euler step ``A X + B U`` with one solve for all columns.

        Parameters
        ----------
        X : (2n,) or (2n, k) array
        U : (m,) or (m, k) array, N

        Returns
        -------
        array of the shape of ``X``
        """
        X2, vec = _as_2d(X, self.nx, "X")
        U2, _ = _as_2d(U, self.m, "U")
        if U2.shape[1] != X2.shape[1]:
            raise InputError(f"step: X has {X2.shape[1]} columns, U has {U2.shape[1]}")
        n, h = self.n, self.model.h
        v, q = X2[:n], X2[n:]
        v_new = self.solve_S(self._Mp @ v - h * (self._K @ q) + h * (self._Ht @ U2))
        out = np.vstack([v_new, q + h * v_new])
        return out[:, 0] if vec else out

    def simulate(
        self,
        x0: np.ndarray,
        inputs: np.ndarray,
        progress: Callable[[str, float], None] | None = None,
    ) -> np.ndarray:
        """Simulate ``k`` trajectories at once.

        Parameters
        ----------
        x0 : (2n, k) array
            Initial states (a (2n,) vector is taken as k = 1).
        inputs : (T, m, k) array, N
            Inputs ``u_0 … u_{T−1}`` (a (T, m) array is taken as k = 1).
        progress : callable(str, float) or None

        Returns
        -------
        states : (T+1, 2n, k) array
            ``states[0] = x0``, ``states[t+1] = A states[t] + B inputs[t]``.
        """
        X, _ = _as_2d(x0, self.nx, "x0")
        U = self._check_inputs(inputs, X.shape[1])
        T = U.shape[0]
        out = np.empty((T + 1, self.nx, X.shape[1]), dtype=np.result_type(X, U, float))
        out[0] = X
        for t in range(T):
            out[t + 1] = self.step(out[t], U[t])
            if progress is not None and (t % 50 == 0 or t == T - 1):
                progress("simulate", (t + 1) / T)
        return out

    def _check_inputs(self, inputs: np.ndarray, k: int) -> np.ndarray:
        U = np.asarray(inputs)
        if U.ndim == 2:
            U = U[:, :, None]
        if U.ndim != 3 or U.shape[1] != self.m or U.shape[2] != k:
            raise InputError(f"simulate: inputs must have shape (T, {self.m}, {k}), got {np.shape(inputs)}")
        return U

    # -- the Simulator protocol (states are the sampled x themselves) ----------------------
    def zero_state(self, k: int = 1) -> np.ndarray:
        """Rest for ``k`` trajectories, (2n, k)."""
        return np.zeros((self.nx, int(k)))

    def initial_state(self, x0: np.ndarray) -> np.ndarray:
        """The state of sampled states ``x0`` (2n,) or (2n, k): a (2n, k) copy."""
        return _as_2d(x0, self.nx, "x0")[0].copy()

    def sample(self, state: np.ndarray) -> np.ndarray:
        """The sampled states: the state itself, (2n, k)."""
        return state

    def energy(self, state: np.ndarray) -> np.ndarray:
        """``½vᵀMv + ½qᵀKq`` of every column of ``state`` (2n, k), (k,), J."""
        n = self.n
        return mechanical_energy(self.model.M, self.model.K, state[:n], state[n:])

    def iterate(self, x0: np.ndarray, inputs: np.ndarray) -> Iterator[np.ndarray]:
        """Yield the states ``x_0, x_1, …, x_T`` one step at a time (memory ``O(n k)``).

        Parameters
        ----------
        x0 : (2n,) or (2n, k) array
        inputs : (T, m, k) array, N (a (T, m) array is taken as k = 1)

        Yields
        ------
        x : (2n, k) array
            The same states as :meth:`simulate`.
        """
        X, _ = _as_2d(x0, self.nx, "x0")
        U = self._check_inputs(inputs, X.shape[1])
        yield X
        for t in range(U.shape[0]):
            X = self.step(X, U[t])
            yield X

    def period_map(self, z: np.ndarray, u: np.ndarray | None = None) -> np.ndarray:
        """``A z + B u`` (:meth:`step`); ``u = None`` is the zero input."""
        z = np.asarray(z)
        if u is None:
            u = np.zeros((self.m,) + z.shape[1:])
        return self.step(z, u)

    def output_rows(self) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """The descriptor model's ``(C_m, C_t)`` on ``q``."""
        return self.model.C_m, self.model.C_t

    def impulse_prefix(self, markov: np.ndarray, energy: np.ndarray, state: np.ndarray) -> None:
        """None: stage ``simulate`` continues the accurate plant's impulse response only."""
        return None

    # -- shifted solves -----------------------------------------------------------------
    def _shift_factor(self, sigma: complex) -> Factor:
        key = complex(sigma)
        fac = self._shift_cache.get(key)
        if fac is not None:
            self._shift_cache.move_to_end(key)
            return fac
        h = self.model.h
        if key.imag == 0.0:
            s = key.real
            Z = sp.csc_matrix(s * self._S - self._Mp + (s * h * h / (s - 1.0)) * self._K)
            # For real σ > 1, Z = (σ−1)M' + σ(S − M') + σh²/(σ−1) K is SPD.
            if key.real > 1.0:
                fac = factorize(Z, spd=True, backend=self.backend)
            else:
                fac = _factorize_shifted(Z)
        else:
            Z = key * self._S - self._Mp + (key * h * h / (key - 1.0)) * self._K
            fac = _factorize_shifted(sp.csc_matrix(Z, dtype=complex))
        self.n_shift_factorizations += 1
        self._shift_cache[key] = fac
        if len(self._shift_cache) > SHIFT_CACHE_SIZE:
            self._shift_cache.popitem(last=False)
        return fac

    def _K_solve(self, rhs: np.ndarray) -> np.ndarray:
        if self._K_factor is None:
            try:
                self._K_factor = factorize(sp.csc_matrix(self._K), spd=True, backend=self.backend)
            except NumericalError as exc:
                raise NumericalError(
                    f"the DC point σ = 1 needs a nonsingular stiffness K (are fixed DOFs eliminated?): {exc}"
                ) from exc
        return self._K_factor.solve(rhs)

    def shifted_solve(self, sigma: complex, rhs: np.ndarray, transpose: bool = False) -> np.ndarray:
        """``(σE − F)⁻¹ rhs`` or ``(σE − F)⁻ᵀ rhs`` through one n×n sparse solve.

        Parameters
        ----------
        sigma : complex
            Shift. ``σ = 1`` (the DC point) is handled exactly with a solve with ``K``.
        rhs : (2n,) or (2n, k) array
        transpose : bool
            Solve with the (plain, not conjugate) transpose.

        Returns
        -------
        array of the shape of ``rhs``, complex unless ``σ`` and ``rhs`` are real

        Notes
        -----
        ``Z(σ) = σS − M' + (σh²/(σ − 1)) K`` (method.md §2), factorised once per shift and
        cached (``SHIFT_CACHE_SIZE`` shifts).
        """
        R, vec = _as_2d(rhs, self.nx, "rhs")
        n, h = self.n, self.model.h
        sigma = complex(sigma)
        rv, rq = R[:n], R[n:]
        if abs(sigma - 1.0) <= DC_SHIFT_TOL:
            S_minus_Mp = self._S - self._Mp
            if not transpose:
                a = -rq / h
                b = self._K_solve(rv - S_minus_Mp @ a) / h
            else:
                # [[S − M', −hI], [hK, 0]] [a; b] = [rv; rq]
                a = self._K_solve(rq) / h
                b = (S_minus_Mp @ a - rv) / h
            out = np.vstack([a, b])
        else:
            fac = self._shift_factor(sigma)
            if sigma.imag == 0.0:
                sigma_r = sigma.real
                if not transpose:
                    a = fac.solve(rv - (h / (sigma_r - 1.0)) * (self._K @ rq))
                    b = (rq + sigma_r * h * a) / (sigma_r - 1.0)
                else:
                    a = fac.solve(rv + (sigma_r * h / (sigma_r - 1.0)) * rq)
                    b = (rq - h * (self._K @ a)) / (sigma_r - 1.0)
            else:
                if not transpose:
                    a = fac.solve(np.asarray(rv - (h / (sigma - 1.0)) * (self._K @ rq), dtype=complex))
                    b = (rq + sigma * h * a) / (sigma - 1.0)
                else:
                    a = fac.solve(np.asarray(rv + (sigma * h / (sigma - 1.0)) * rq, dtype=complex))
                    b = (rq - h * (self._K @ a)) / (sigma - 1.0)
            out = np.vstack([a, b])
        return out[:, 0] if vec else out

    def clear_shift_cache(self) -> None:
        """Drop every cached shifted factor (frees memory)."""
        self._shift_cache.clear()

    # -- transfer function --------------------------------------------------------------
    def transfer(self, z: complex, which: str = "measured") -> np.ndarray:
        """``G(z) = C (zE − F)⁻¹ G``, the transfer matrix at ``z``.

        Parameters
        ----------
        z : complex
            Point of the complex plane (``z = e^{iωh}`` on the unit circle; ``z = 1`` is the
            DC gain ``C (I − A)⁻¹ B``).
        which : {"measured", "tracked", "all"}
            Output rows (see :meth:`DescriptorModel.output_matrix`).

        Returns
        -------
        (p, m) complex array
        """
        Cq = self.model.output_rows(which)
        X = self.shifted_solve(z, self.model.G().toarray())
        return np.asarray(Cq @ X[self.n:])

    def transfer_derivative(self, z: complex, which: str = "measured") -> np.ndarray:
        """``G'(z) = −C (zE − F)⁻¹ E (zE − F)⁻¹ G``, (p, m) complex (for interpolation checks)."""
        Cq = self.model.output_rows(which)
        X = self.shifted_solve(z, self.model.G().toarray())
        Y = self.shifted_solve(z, self.model.E() @ X)
        return -np.asarray(Cq @ Y[self.n:])
