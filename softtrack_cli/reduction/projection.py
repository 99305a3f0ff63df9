"""Petrov–Galerkin projection of the descriptor model and the reduced design model (method.md §3, §8).

Given right and left bases ``V, W`` (2n × r) of the descriptor model ``E x⁺ = F x + G u``:

- **backward-Euler design** (the paper's): ``A_r = (WᵀEV)⁻¹WᵀFV``, ``B_r = (WᵀEV)⁻¹WᵀG``,
  ``C_r = CV``, with the effective left basis ``W_r = EᵀW(WᵀEV)⁻ᵀ`` (method.md §3), so that
  ``W_rᵀV = I`` and ``x_r = W_rᵀx`` is the reduced state of (3).
- **reduce-then-discretise design** (the default, method.md §8): the backward-Euler pencil is
  ``E = T(E_c − hA_c)``, ``F_e = T E_c``, ``G = h T B_c`` with ``E_c = diag(M, I)``,
  ``A_c = [[−D, −K], [I, 0]]``, ``B_c = [Hᵀ; 0]``, ``T = [[I, −hK], [0, I]]`` (``F_e`` is the
  exact scheme's ``F``). Projecting the continuous model ``E_c ẋ = A_c x + B_c u`` with the
  bases ``V`` and ``TᵀW`` gives ::

      (WᵀF_eV) ẋ_r = (Wᵀ(F_e − E)V / h) x_r + (WᵀG / h) u,

  i.e. ``A_c,r = (I − A_r⁻¹)/h`` and ``B_c,r = A_r⁻¹B_r/h`` in terms of the exact-scheme
  backward-Euler projection; it is then discretised exactly by zero-order hold at ``h``.
  The reduced state of that continuous model is ``x_r = (WᵀF_eV)⁻¹WᵀF_e x`` (the
  ``E_c``-weighted Petrov–Galerkin state), so the stored effective left basis of a ``"zoh"``
  design is ``W_r = F_eᵀW(WᵀF_eV)⁻ᵀ`` (again ``W_rᵀV = I``): with it, ``x_r = W_rᵀx`` of a
  trajectory of the accurate (continuous) plant sampled at ``h`` follows the reduced
  dynamics, which is what stage ``bound`` measures. The formula uses ``F_e`` whatever the
  scheme of the descriptor model, because it projects the continuous model.

Coordinates: ``"balanced"`` transforms the final discrete reduced model into balanced
coordinates (square-root method on the reduced Stein equations), applying
``A ← TAT⁻¹``, ``B ← TB``, ``C ← CT⁻¹``, ``V ← VT⁻¹``, ``W ← WTᵀ`` (and the continuous
model alike), so ``W_rᵀV = I`` and ``x_r = W_rᵀx`` still hold.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from ..errors import DesignImpossibleError, InputError, NumericalError
from ..model.descriptor import DescriptorModel, DiscreteSystem
from .types import ReducedModel

#: A reduced model whose spectral radius is at least 1 − this is refused as unstable
#: (margin for the rounding of the eigenvalues of a ~100×100 dense matrix).
STABILITY_MARGIN: float = 1e-10

#: Hankel singular values below this fraction of the largest make the balancing transform
#: numerically singular (the reduced model is not minimal): balancing is refused.
BALANCE_MIN_HSV_RATIO: float = 1e-11

#: Reciprocal condition number of WᵀEV below which the projection is refused (the bases
#: do not define a Petrov–Galerkin projection: W is nearly orthogonal to EV).
MIN_PROJECTION_RCOND: float = 1e-13

#: Hankel singular values closer than this (relative) form one cluster, whose balanced basis
#: is fixed only up to a rotation (a symmetric body has exactly equal pairs): rounding would
#: pick the rotation, and the gains with it. Within a cluster the basis is made canonical
#: (:func:`canonical_balanced_basis`), at a cost of off-diagonal Gramian entries below this
#: fraction of σ. Clusters wider than this are determined to rounding/gap < 1e-16/1e-6.
HSV_CLUSTER_RTOL: float = 1e-6

DESIGNS = ("zoh", "backward-euler")
COORDINATES = ("balanced", "as-is")


# -- sparse block products --------------------------------------------------------------
def apply_E(model: DescriptorModel, X: np.ndarray, S=None) -> np.ndarray:
    """``E X = [S X_v; −hX_v + X_q]`` for X of shape (2n, k)."""
    n, h = model.n, model.h
    S = model.S() if S is None else S
    return np.vstack([S @ X[:n], -h * X[:n] + X[n:]])


def apply_ET(model: DescriptorModel, X: np.ndarray, S=None) -> np.ndarray:
    """``Eᵀ X = [S X_v − hX_q; X_q]`` for X of shape (2n, k)."""
    n, h = model.n, model.h
    S = model.S() if S is None else S
    return np.vstack([S @ X[:n] - h * X[n:], X[n:]])


def apply_F(model: DescriptorModel, X: np.ndarray, exact: bool = False) -> np.ndarray:
    """``F X = [M'X_v − hKX_q; X_q]``; ``exact=True`` uses ``M' = M`` (``F_e = T E_c``)."""
    n, h = model.n, model.h
    Mp = model.M if exact else model.M_prev()
    return np.vstack([Mp @ X[:n] - h * (model.K @ X[n:]), X[n:]])


def apply_FT(model: DescriptorModel, X: np.ndarray, exact: bool = False) -> np.ndarray:
    """``Fᵀ X = [M'X_v; −hKX_v + X_q]``; ``exact=True`` uses ``M' = M``."""
    n, h = model.n, model.h
    Mp = model.M if exact else model.M_prev()
    return np.vstack([Mp @ X[:n], -h * (model.K @ X[:n]) + X[n:]])


def apply_GT(model: DescriptorModel, X: np.ndarray) -> np.ndarray:
    """``Gᵀ X = h H X_v``, (m, k)."""
    return model.h * (model.H @ X[: model.n])


def reduced_outputs(model: DescriptorModel, V: np.ndarray, which: str = "all") -> np.ndarray:
    """``C V`` for the output selection ``which`` (see ``DescriptorModel.output_matrix``), (p, r)."""
    return np.asarray(model.output_rows(which) @ V[model.n:])


def _solve_small(Mat: np.ndarray, R: np.ndarray, what: str) -> np.ndarray:
    rcond = 1.0 / np.linalg.cond(Mat) if np.all(np.isfinite(Mat)) else 0.0
    if not rcond > MIN_PROJECTION_RCOND:
        raise NumericalError(
            f"reduce: {what} is singular (reciprocal condition {rcond:.1e}); the bases V, W do not "
            "define a projection"
        )
    return np.linalg.solve(Mat, R)


# -- the two reduced models -------------------------------------------------------------
def project_backward_euler(
    system: DiscreteSystem | DescriptorModel, V: np.ndarray, W: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Backward-Euler Petrov–Galerkin reduced model, (3) of method.md §3.

    Parameters
    ----------
    system : DiscreteSystem or DescriptorModel
    V, W : (2n, r) float
        Right and left bases (any scaling; they need not be biorthogonal).

    Returns
    -------
    A_r : (r, r)
        ``(WᵀEV)⁻¹WᵀFV``.
    B_r : (r, m)
        ``(WᵀEV)⁻¹WᵀG``.
    W_eff : (2n, r)
        ``EᵀW(WᵀEV)⁻ᵀ``, with ``W_effᵀV = I``.
    """
    model = system.model if isinstance(system, DiscreteSystem) else system
    S = model.S()
    EV = apply_E(model, V, S)
    Er = W.T @ EV
    Fr = W.T @ apply_F(model, V)
    Gr = apply_GT(model, W).T
    A_r = _solve_small(Er, Fr, "WᵀEV")
    B_r = np.linalg.solve(Er, Gr)
    W_eff = np.linalg.solve(Er, apply_ET(model, W, S).T).T
    return A_r, B_r, W_eff


def project_continuous(
    system: DiscreteSystem | DescriptorModel, V: np.ndarray, W: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous reduced model behind a backward-Euler projection (method.md §3, §8).

    Returns
    -------
    A_c : (r, r), 1/s
        ``(WᵀF_eV)⁻¹Wᵀ(F_e − E)V/h`` ( = ``(I − A_r⁻¹)/h`` for the exact scheme).
    B_c : (r, m)
        ``(WᵀF_eV)⁻¹WᵀG/h`` ( = ``A_r⁻¹B_r/h``).
    W_eff : (2n, r)
        ``F_eᵀW(WᵀF_eV)⁻ᵀ``, with ``W_effᵀV = I``: the reduced state of the continuous model.
    """
    model = system.model if isinstance(system, DiscreteSystem) else system
    h = model.h
    FeV = apply_F(model, V, exact=True)
    Fr = W.T @ FeV
    Er = W.T @ apply_E(model, V)
    Gr = apply_GT(model, W).T
    A_c = _solve_small(Fr, (Fr - Er) / h, "WᵀF_eV")
    B_c = np.linalg.solve(Fr, Gr / h)
    W_eff = np.linalg.solve(Fr, apply_FT(model, W, exact=True).T).T
    return A_c, B_c, W_eff


def zoh_discretize(A_c: np.ndarray, B_c: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: ``expm(h [[A_c, B_c], [0, 0]]) = [[A_d, B_d], [0, I]]``.

    Parameters
    ----------
    A_c : (r, r), 1/s
    B_c : (r, m)
    h : float, s

    Returns
    -------
    A_d : (r, r)
    B_d : (r, m)
    """
    r, m = B_c.shape
    aug = np.zeros((r + m, r + m))
    aug[:r, :r] = A_c
    aug[:r, r:] = B_c
    Phi = sla.expm(h * aug)
    return Phi[:r, :r], Phi[:r, r:]


def spectral_radius(A: np.ndarray) -> float:
    """``max |λ(A)|`` of a small dense matrix."""
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


def _psd_sqrt_factor(P: np.ndarray) -> np.ndarray:
    """``L`` with ``L Lᵀ = P`` for a symmetric positive semidefinite ``P`` (eigen-decomposition)."""
    P = 0.5 * (P + P.T)
    w, U = np.linalg.eigh(P)
    w = np.clip(w, 0.0, None)
    return U * np.sqrt(w)


def balancing_transform(
    A: np.ndarray, B: np.ndarray, C: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Balanced coordinates of a stable discrete model (square-root method).

    Solves ``APAᵀ − P + BBᵀ = 0`` and ``AᵀQA − Q + CᵀC = 0``, factors ``P = L_PL_Pᵀ``,
    ``Q = L_QL_Qᵀ``, takes the SVD ``L_QᵀL_P = UΣZᵀ`` and returns
    ``T = Σ^{-1/2}UᵀL_Qᵀ``, ``T⁻¹ = L_PZΣ^{-1/2}``; in the new coordinates both Gramians
    equal ``diag(Σ)``. The remaining freedom (a sign per Hankel singular value, a rotation
    within a cluster of equal ones) is fixed by :func:`canonical_balanced_basis`, so that the
    coordinates, and every gain designed in them, do not depend on rounding (BLAS threads,
    machine).

    Returns
    -------
    T, T_inv : (r, r)
    hsv : (r,)
        Hankel singular values, decreasing.

    Raises
    ------
    NumericalError
        When the model is not minimal (``σ_min/σ_max < BALANCE_MIN_HSV_RATIO``).
    """
    P = sla.solve_discrete_lyapunov(A, B @ B.T)
    Q = sla.solve_discrete_lyapunov(A.T, C.T @ C)
    LP, LQ = _psd_sqrt_factor(P), _psd_sqrt_factor(Q)
    U, hsv, Zt = np.linalg.svd(LQ.T @ LP)
    r = A.shape[0]
    if hsv[0] <= 0 or hsv[r - 1] < BALANCE_MIN_HSV_RATIO * hsv[0]:
        ratio = hsv[r - 1] / hsv[0] if hsv[0] > 0 else 0.0
        raise NumericalError(
            f"reduce: balanced coordinates need a minimal reduced model, but its smallest Hankel "
            f"singular value is {ratio:.1e} of the largest; lower the order or use coordinates 'as-is'"
        )
    s = 1.0 / np.sqrt(hsv[:r])
    T = (s[:, None] * U[:, :r].T) @ LQ.T
    T_inv = (LP @ Zt[:r].T) * s[None, :]
    # fix the rotations within clusters of equal σ and the signs (canonical_balanced_basis)
    Q = canonical_balanced_basis(T @ B, C @ T_inv, hsv[:r])
    return Q @ T, T_inv @ Q.T, hsv[:r]


def _generic_matrix(rows: int, cols: int) -> np.ndarray:
    """A fixed, closed-form matrix with no structure a model could share (no random stream)."""
    golden = (1.0 + np.sqrt(5.0)) / 2.0
    i = np.arange(1, rows + 1)[:, None]
    j = np.arange(1, cols + 1)[None, :]
    return np.sin(golden * i * j + np.sqrt(2.0) * i)


def hsv_clusters(hsv: np.ndarray, rtol: float = HSV_CLUSTER_RTOL) -> list[np.ndarray]:
    """Index groups of consecutive (decreasing) Hankel singular values within ``rtol`` of each other."""
    groups, start = [], 0
    for i in range(1, len(hsv) + 1):
        if i == len(hsv) or hsv[i - 1] - hsv[i] > rtol * hsv[i - 1]:
            groups.append(np.arange(start, i))
            start = i
    return groups


def canonical_balanced_basis(B: np.ndarray, C: np.ndarray, hsv: np.ndarray) -> np.ndarray:
    """Orthogonal ``Q`` that fixes the free rotations and signs of a balanced realisation.

    A balanced realisation ``(A, B, C)`` is unique only up to ``x → Q x`` with ``Q``
    block-diagonal orthogonal over the clusters of equal Hankel singular values (a sign for
    each simple one). For each cluster ``c``, with ``N_c = [B_c, C_cᵀ] Γ`` (``B_c`` the
    cluster's rows of ``B``, ``C_c`` its columns of ``C``, ``Γ`` a fixed generic matrix so that
    no symmetry of the model makes a column vanish), the QR factorisation ``N_c = Q_c R_c``
    with ``diag(R_c) > 0`` gives the block ``Q_cᵀ``: then ``Q_cᵀ N_c = R_c`` is upper triangular
    with a positive diagonal, the same for every realisation that differs by a rotation.

    Parameters
    ----------
    B : (r, m) float
    C : (p, r) float
        Input and output matrices in balanced coordinates.
    hsv : (r,) float
        Their Hankel singular values, decreasing.

    Returns
    -------
    Q : (r, r) float
        Orthogonal, block diagonal over :func:`hsv_clusters`; use ``x ← Q x``.
    """
    r = B.shape[0]
    N = np.hstack([B, C.T])
    N = N @ _generic_matrix(N.shape[1], N.shape[1])
    Q = np.eye(r)
    for idx in hsv_clusters(hsv):
        block = N[idx]                               # (k, m + p)
        if block.shape[0] > block.shape[1]:
            continue  # more equal values than inputs and outputs: no canonical choice here
        q, rr = np.linalg.qr(block)                  # block = q rr, q (k, k) orthogonal
        signs = np.sign(np.diag(rr))
        signs[signs == 0] = 1.0
        Q[np.ix_(idx, idx)] = (q * signs[None, :]).T  # Q_c block = diag(signs) rr: canonical
    return Q


def make_reduced_model(
    system: DiscreteSystem,
    V: np.ndarray,
    W: np.ndarray,
    method: str,
    design: str = "zoh",
    coordinates: str = "balanced",
    info: dict | None = None,
) -> ReducedModel:
    """The reduced design model from projection bases (method.md §3, §8).

    Parameters
    ----------
    system : DiscreteSystem
        The full-order backward-Euler model.
    V, W : (2n, r) float
        Right and left bases of the descriptor model (e.g. from IRKA, BT, POD, modal).
    method : str
        ``"irka"``, ``"bt"``, ``"pod"``, ``"modal"`` (recorded).
    design : {"zoh", "backward-euler"}
        ``"zoh"``: continuous reduced model (``A_cont, B_cont``) discretised exactly by
        zero-order hold, with ``W = F_eᵀW(WᵀF_eV)⁻ᵀ``; ``"backward-euler"``: the projected
        backward-Euler model, with ``W = EᵀW(WᵀEV)⁻ᵀ`` (the paper's).
    coordinates : {"balanced", "as-is"}
        Balanced coordinates of the discrete reduced model (w.r.t. all outputs, measured and
        tracked stacked), or the coordinates the bases define.
    info : dict or None
        Method information to record (shifts, convergence, ...).

    Returns
    -------
    ReducedModel
        ``info`` gains ``design``, ``coordinates``, ``scheme``, ``spectral_radius``,
        ``left_basis`` (the formula of ``W``) and, if balanced, ``hankel_singular_values``.

    Raises
    ------
    DesignImpossibleError
        When the reduced model is unstable (spectral radius ≥ 1).
    """
    if design not in DESIGNS:
        raise InputError(f"reduce: design must be one of {DESIGNS}, got {design!r}")
    if coordinates not in COORDINATES:
        raise InputError(f"reduce: coordinates must be one of {COORDINATES}, got {coordinates!r}")
    model = system.model
    V = np.asarray(V, dtype=float)
    W = np.asarray(W, dtype=float)
    if V.shape != W.shape or V.ndim != 2 or V.shape[0] != model.nx:
        raise InputError(f"reduce: V and W must both be ({model.nx}, r), got {V.shape} and {W.shape}")
    info = dict(info or {})
    A_cont = B_cont = None
    if design == "backward-euler":
        A, B, W_eff = project_backward_euler(model, V, W)
        info["left_basis"] = "E^T W (W^T E V)^-T"
    else:
        A_cont, B_cont, W_eff = project_continuous(model, V, W)
        A, B = zoh_discretize(A_cont, B_cont, model.h)
        info["left_basis"] = "F_e^T W (W^T F_e V)^-T, F_e = T E_c"
    rho = spectral_radius(A)
    if not rho < 1.0 - STABILITY_MARGIN:
        raise DesignImpossibleError(
            f"reduce ({method}, r = {A.shape[0]}, design {design}): the reduced model is unstable "
            f"(spectral radius {rho:.6f} >= 1); try another order or method"
        )
    V_out = V
    if coordinates == "balanced":
        C_all = reduced_outputs(model, V, "all")
        T, T_inv, hsv = balancing_transform(A, B, C_all)
        A, B = T @ A @ T_inv, T @ B
        V_out, W_eff = V @ T_inv, W_eff @ T.T
        if A_cont is not None:
            A_cont, B_cont = T @ A_cont @ T_inv, T @ B_cont
        info["hankel_singular_values"] = hsv.tolist()
    info.update(design=design, coordinates=coordinates, scheme=model.scheme, spectral_radius=rho)
    return ReducedModel(
        A=A,
        B=B,
        C_m=reduced_outputs(model, V_out, "measured"),
        C_t=reduced_outputs(model, V_out, "tracked"),
        V=V_out,
        W=W_eff,
        h=model.h,
        method=method,
        design=design,
        A_cont=A_cont,
        B_cont=B_cont,
        info=info,
    )
