"""The full-order closed loop as a sparse operator, and its spectral radius (method.md §8, §9).

The ISS certificate (35) is about the reduced model. The loop of the *full-order* plant with
observer (11), reference model (9), integrator (20) and control law (15) is a finite linear
system too, and its spectral radius is a direct check the paper does not make (issue 6).

The homogeneous loop (``s* = 0``, no modelling-error input, no saturation). Controller state
``c = (ξ, x_r*, x_i)`` with ``ξ = (x̂_r, D̂_u)`` ∈ R^{r+N}, ``n_c = 2r + N + p_t``. At each
sample ``k``, from the plant state ``x_k`` (sampled) and ``c_k`` ::

    u_k   = F c_k,     F = [−L, −I_m, 0, −L*, −L_i]                   (15), (20)
    y_m,k = C_m q_k,   y_t,k = C_t q_k                                 (full-order rows on q)
    ξ⁺    = A_o ξ + B_o u + K_o (y_m − C_o ξ)                          (11)
    x_r*⁺ = A_r* x_r*                                                  (9), s* = 0
    x_i⁺  = x_i + y_t − C_t* x_r*                                      (20)
    plant: x⁺ = A x + B u (backward Euler, one solve with S), or
           z⁺ = Φ z + Γ u (accurate plant: one control period with its substeps)

so ``c⁺ = A_k c + B_k [y_m; y_t]`` with ::

    A_k = [[A_o − K_o C_o + B_o F_ξ, B_o F_*, B_o F_i], [0, A_r*, 0], [0, −C_t*, I]],
    B_k = [[K_o, 0], [0, 0], [0, I]].

The prediction form (``u_k`` from ``c_k``, the measurement ``y_k`` used for ``c_{k+1}``) is
the one the certificate (22) analyses. The loop operator on ``(plant state, c)`` is applied
without ever forming a full-size matrix; its largest-magnitude eigenvalues come from ARPACK
(implicitly restarted Arnoldi, ``eigs(which="LM")``) with a fixed start vector, so a run is
deterministic. No shift-invert is needed: both plants map the stiff FEM modes near 0
(backward Euler is L-stable; generalised-α with ρ∞ < 1 damps them to ``≈ ρ∞^substeps``), so
the dominant eigenvalues are the slow, well-separated ones.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import ARPACK_TOL
from ..errors import InputError, NumericalError
from ..model.simulator import Simulator
from .loop import LoopDesign

#: Eigenvalues asked of ARPACK: the dominant one and a few more, so that a cluster near the
#: spectral radius is seen whole (a complex pair counts as two).
N_EIGENVALUES = 6
#: Arnoldi basis size: 4k + 1 converged in tens of restarts on the trunk (2n ≈ 9100).
NCV_FACTOR = 4
#: Matrix-vector products allowed per eigenvalue asked (ARPACK's ``maxiter`` counts restarts;
#: ``eigs`` is given ``maxiter = MAXITER`` restarts).
MAXITER = 3000
#: Seed of the fixed start vector (determinism: the same operator gives the same numbers).
START_SEED = 20240601
#: A computed eigenpair is reported as verified when its relative residual
#: ``‖Op v − λ v‖ / (|λ| ‖v‖)`` is below this.
RESIDUAL_TOL = 1e-6


@dataclass(frozen=True)
class ControllerBlocks:
    """The controller (observer, reference model, integrator, law) as a small linear system.

    Attributes
    ----------
    A_k : (n_c, n_c) float
    B_k : (n_c, p_m + p_t) float
        Input ``[y_m; y_t]``.
    F : (m, n_c) float
        ``u = F c``.
    n_c : int
    """

    A_k: np.ndarray
    B_k: np.ndarray
    F: np.ndarray
    n_c: int


def controller_blocks(design: LoopDesign) -> ControllerBlocks:
    """``A_k, B_k, F`` of the module docstring from the stored loop design.

    Parameters
    ----------
    design : LoopDesign

    Returns
    -------
    ControllerBlocks
    """
    r, m, p_t = design.r, design.m, design.p_t
    n_o = design.n_observer
    p_m = design.C_o.shape[0]
    F_xi = np.zeros((m, n_o))
    F_xi[:, :r] = -design.L
    F_xi[:, r:r + m] = -np.eye(m)
    # the model-following law's reference generator x_r* is driven by s* alone: outside the
    # homogeneous loop (s* = 0 keeps it at 0), so it is no state of the loop
    n_ref = 0 if design.follows_model else r
    F = np.hstack([F_xi, -design.L_star[:, :n_ref], -design.L_i])
    n_c = n_o + n_ref + p_t
    A_k = np.zeros((n_c, n_c))
    A_k[:n_o, :n_o] = design.A_o - design.K_o @ design.C_o + design.B_o @ F_xi
    A_k[:n_o, n_o:n_o + n_ref] = design.B_o @ (-design.L_star[:, :n_ref])
    A_k[:n_o, n_o + n_ref:] = design.B_o @ (-design.L_i)
    A_k[n_o:n_o + n_ref, n_o:n_o + n_ref] = design.A_s[:n_ref, :n_ref]
    A_k[n_o + n_ref:, n_o:n_o + n_ref] = -design.C_s[:, :n_ref]
    A_k[n_o + n_ref:, n_o + n_ref:] = np.eye(p_t)
    B_k = np.zeros((n_c, p_m + p_t))
    B_k[:n_o, :p_m] = design.K_o
    B_k[n_o + n_ref:, p_m:] = np.eye(p_t)
    return ControllerBlocks(A_k=A_k, B_k=B_k, F=F, n_c=n_c)


class FullOrderLoop:
    """The loop of a full-order plant and the controller, applied as an operator.

    Parameters
    ----------
    design : LoopDesign
    plant : Simulator
        The backward-Euler design model (internal state ``x = (v, q)``, 2n) or the accurate
        sampled-data plant (internal state ``z = (v, q, ã)``, 3n): one control period is
        its :meth:`~softtrack_cli.model.simulator.Simulator.period_map`.
    C_m : (p_m, n) sparse, optional
        Full-order measured rows on ``q`` (default: the plant's own
        :meth:`~softtrack_cli.model.simulator.Simulator.output_rows`; required when it has
        none, as the accurate plant).
    C_t : (p_t, n) sparse, optional
        Full-order tracked rows on ``q`` (same defaults).

    Attributes
    ----------
    n_plant : int
        Plant states (2n or 3n).
    n_c : int
        Controller states.
    shape : (int, int)
        ``(n_plant + n_c, n_plant + n_c)``.
    kind : str
        The plant's ``kind``: ``"design-model"`` or ``"accurate"``.
    n_matvec : int
        Operator applications so far (columns counted).
    """

    def __init__(self, design: LoopDesign, plant: Simulator,
                 C_m: sp.spmatrix | None = None, C_t: sp.spmatrix | None = None) -> None:
        if not isinstance(plant, Simulator):
            raise InputError(f"full-order loop: unknown plant type {type(plant).__name__} "
                             "(not a Simulator)")
        self.design = design
        self.plant = plant
        self.kind = plant.kind
        n = plant.n
        self.n_plant = plant.n_internal
        if C_m is None or C_t is None:
            rows = plant.output_rows()
            if rows is None:
                raise InputError(f"full-order loop on the {plant.kind} plant: pass the full-order "
                                 "output rows C_m and C_t (on q) of the mechanical model")
            C_m = rows[0] if C_m is None else C_m
            C_t = rows[1] if C_t is None else C_t
        self.n = n
        self.C_m = sp.csr_matrix(C_m, dtype=float)
        self.C_t = sp.csr_matrix(C_t, dtype=float)
        blocks = controller_blocks(design)
        p_m, p_t = design.C_o.shape[0], design.p_t
        if self.C_m.shape != (p_m, n) or self.C_t.shape != (p_t, n):
            raise InputError(
                f"full-order loop: C_m {self.C_m.shape} / C_t {self.C_t.shape} must be "
                f"({p_m}, {n}) / ({p_t}, {n}) to match the design's outputs and the plant")
        if plant.m != design.m:
            raise InputError(f"full-order loop: the plant has {plant.m} inputs, the design "
                             f"{design.m}")
        self.blocks = blocks
        self.n_c = blocks.n_c
        self.shape = (self.n_plant + self.n_c, self.n_plant + self.n_c)
        self._Cy = sp.vstack([self.C_m, self.C_t], format="csr")
        self.n_matvec = 0

    def apply(self, X: np.ndarray) -> np.ndarray:
        """One sample of the homogeneous loop on ``(plant state, c)``.

        Parameters
        ----------
        X : (n_plant + n_c,) or (n_plant + n_c, k) float

        Returns
        -------
        array of the shape of ``X``
        """
        X = np.asarray(X)
        vec = X.ndim == 1
        if vec:
            X = X[:, None]
        if np.iscomplexobj(X):
            return (self.apply(X.real) + 1j * self.apply(X.imag))[:, 0] if vec else \
                self.apply(X.real) + 1j * self.apply(X.imag)
        n, npl = self.n, self.n_plant
        xp, c = X[:npl], X[npl:]
        b = self.blocks
        U = b.F @ c
        y = self._Cy @ xp[n:2 * n]
        xp_new = self.plant.period_map(xp, U)
        c_new = b.A_k @ c + b.B_k @ y
        self.n_matvec += X.shape[1]
        out = np.vstack([xp_new, c_new])
        return out[:, 0] if vec else out

    def operator(self) -> spla.LinearOperator:
        """The loop as a :class:`scipy.sparse.linalg.LinearOperator` (never a matrix)."""
        return spla.LinearOperator(self.shape, matvec=lambda v: self.apply(np.asarray(v)),
                                   matmat=lambda V: self.apply(np.asarray(V)), dtype=float)

    def dense(self) -> np.ndarray:
        """The loop matrix, for small test models only (applies the operator to ``I``)."""
        if self.shape[0] > 4000:
            raise InputError(f"full-order loop: refusing a dense {self.shape[0]}² matrix")
        return self.apply(np.eye(self.shape[0]))


@dataclass(frozen=True)
class SpectralCheck:
    """Spectral radius of a full-order loop and where its dominant mode lives.

    Attributes
    ----------
    plant : {"design-model", "accurate", "modal"}
    spectral_radius : float
        ``max |λ|`` of the computed eigenvalues.
    eigenvalues : (k,) complex
        The largest-magnitude eigenvalues found, by decreasing modulus. A semisimple
        multiple eigenvalue (the decoupled reference model repeats its poles once per tracked
        output) may appear fewer times than its multiplicity: a Krylov method from one start
        vector sees one copy; the spectral radius is not affected.
    plant_share, controller_share : float
        Squared-norm fractions of the dominant eigenvector in the plant states and in the
        controller states (they add up to 1; states in their own units: m/s, m, m/s² for
        the plant, reduced coordinates for the controller).
    residual : float
        Relative residual ``‖Op v − λ v‖ / (|λ| ‖v‖)`` of the dominant pair, recomputed.
    verified : bool
        ``residual ≤ RESIDUAL_TOL``.
    n_states : int
    n_matvec : int
        Operator applications.
    wall_time_s : float, s
    """

    plant: str
    spectral_radius: float
    eigenvalues: np.ndarray
    plant_share: float
    controller_share: float
    residual: float
    verified: bool
    n_states: int
    n_matvec: int
    wall_time_s: float

    @property
    def stable(self) -> bool:
        """``spectral_radius < 1``."""
        return self.spectral_radius < 1.0


def start_vector(n: int, seed: int = START_SEED) -> np.ndarray:
    """The fixed ARPACK start vector of length ``n`` (deterministic, normalised)."""
    v = np.random.default_rng(seed).standard_normal(n)
    return v / np.linalg.norm(v)


def loop_spectral_radius(loop: FullOrderLoop, *, k: int = N_EIGENVALUES,
                         tol: float = ARPACK_TOL, ncv: int | None = None,
                         maxiter: int = MAXITER,
                         progress: Callable[[str, float], None] | None = None
                         ) -> SpectralCheck:
    """Spectral radius of the full-order loop by ARPACK (``which="LM"``).

    Parameters
    ----------
    loop : FullOrderLoop
    k : int
        Eigenvalues computed.
    tol : float
        ARPACK's relative tolerance.
    ncv : int, optional
        Arnoldi basis size (default ``NCV_FACTOR·k + 1``, at least 20).
    maxiter : int
        ARPACK restarts.
    progress : callable(message, fraction), optional

    Returns
    -------
    SpectralCheck

    Raises
    ------
    NumericalError
        ARPACK did not converge.
    """
    t0 = time.perf_counter()
    n_tot = loop.shape[0]
    if progress is not None:
        progress(f"full-order spectral radius ({loop.kind}, {n_tot} states)", 0.0)
    m0 = loop.n_matvec
    k = int(min(k, n_tot - 2))
    if ncv is None:
        ncv = max(NCV_FACTOR * k + 1, 20)
    ncv = int(min(ncv, n_tot))
    op = loop.operator()
    try:
        vals, vecs = spla.eigs(op, k=k, which="LM", v0=start_vector(n_tot), ncv=ncv,
                               tol=tol, maxiter=maxiter)
    except spla.ArpackNoConvergence as exc:
        raise NumericalError(
            f"full-order spectral radius ({loop.kind}): ARPACK did not converge "
            f"({len(exc.eigenvalues)} of {k} eigenvalues after {loop.n_matvec - m0} products); "
            "raise ncv or maxiter") from exc
    order = np.argsort(-np.abs(vals))
    vals, vecs = vals[order], vecs[:, order]
    lam, v = vals[0], vecs[:, 0]
    Av = loop.apply(v)
    res = float(np.linalg.norm(Av - lam * v) / max(abs(lam) * np.linalg.norm(v), 1e-300))
    npl = loop.n_plant
    w_p = float(np.linalg.norm(v[:npl]) ** 2)
    w_c = float(np.linalg.norm(v[npl:]) ** 2)
    tot = max(w_p + w_c, 1e-300)
    if progress is not None:
        progress(f"full-order spectral radius ({loop.kind})", 1.0)
    return SpectralCheck(plant=loop.kind, spectral_radius=float(abs(lam)), eigenvalues=vals,
                         plant_share=w_p / tot, controller_share=w_c / tot, residual=res,
                         verified=res <= RESIDUAL_TOL, n_states=n_tot,
                         n_matvec=loop.n_matvec - m0, wall_time_s=time.perf_counter() - t0)


def modal_loop_matrix(design: LoopDesign, plant) -> np.ndarray:
    """The closed loop of a :class:`~softtrack_cli.model.modal_plant.ModalPlant` and the
    controller as one dense matrix on ``(z, c)`` (module docstring's loop, with the modal
    plant ``z⁺ = A z + B_u u``, ``y = C z``)::

        [[A, B_u F], [B_k C, A_k]],   C = [C_m; C_t].
    """
    blocks = controller_blocks(design)
    if plant.m != design.m or plant.p_m != design.C_o.shape[0] or plant.p_t != design.p_t:
        raise InputError(f"the modal plant has {plant.m} cables, {plant.p_m} measured and {plant.p_t} "
                         f"tracked rows; the design {design.m}, {design.C_o.shape[0]}, {design.p_t}")
    Bu = plant.B[:, :plant.m]
    C = np.vstack([plant.C_m, plant.C_t])
    return np.block([[plant.A, Bu @ blocks.F], [blocks.B_k @ C, blocks.A_k]])


def modal_spectral_radius(design: LoopDesign, plant) -> "SpectralCheck":
    """Spectral radius of the loop on a modal plant: every eigenvalue of the dense matrix of
    :func:`modal_loop_matrix` (no iteration: exact to rounding)."""
    t0 = time.perf_counter()
    Mx = modal_loop_matrix(design, plant)
    lam, V = np.linalg.eig(Mx)
    i = int(np.argmax(np.abs(lam)))
    v = V[:, i]
    n_p = plant.A.shape[0]
    share = float(np.linalg.norm(v[:n_p]) ** 2 / max(np.linalg.norm(v) ** 2, np.finfo(float).tiny))
    resid = float(np.linalg.norm(Mx @ v - lam[i] * v) / max(abs(lam[i]) * np.linalg.norm(v), np.finfo(float).tiny))
    order = np.argsort(-np.abs(lam))[:N_EIGENVALUES]
    return SpectralCheck(plant="modal", spectral_radius=float(abs(lam[i])), eigenvalues=lam[order],
                         plant_share=share, controller_share=1.0 - share, n_states=int(Mx.shape[0]),
                         residual=resid, verified=resid < RESIDUAL_TOL, n_matvec=0,
                         wall_time_s=time.perf_counter() - t0)


def full_order_spectral_radius(design: LoopDesign, plant: Simulator,
                               C_m: sp.spmatrix | None = None, C_t: sp.spmatrix | None = None,
                               **kwargs) -> SpectralCheck:
    """Build :class:`FullOrderLoop` and return :func:`loop_spectral_radius` of it.

    Parameters
    ----------
    design : LoopDesign
    plant : Simulator
    C_m, C_t : (p, n) sparse, optional
        Full-order output rows on ``q`` (required for a plant without its own, as the
        accurate plant).
    **kwargs
        Passed to :func:`loop_spectral_radius`.

    Returns
    -------
    SpectralCheck
    """
    return loop_spectral_radius(FullOrderLoop(design, plant, C_m, C_t), **kwargs)
