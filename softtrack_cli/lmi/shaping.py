"""Exact reference shaping: the reference input ``s*`` whose reference output is the wanted one.

The trajectory is known in advance, so the reference model (9) need not lag it. For a
reference model ``x*⁺ = A x* + B s*``, ``y* = C x*`` (r states, ``m_s`` inputs, ``p_t``
outputs, ``m_s = p_t``) of uniform relative degree ``κ`` (the smallest ``κ`` with
``M = C A^{κ−1} B`` invertible), the output ``κ`` samples ahead is
``y*_{k+κ} = C A^κ x*_k + M s*_k``, so ::

    s*_k = M⁻¹ (w_{k+κ} − C A^κ x*_k),    x*_{k+1} = A x*_k + B s*_k                (S1)

makes ``y*_k = w_k`` for every ``k ≥ κ``, exactly (to rounding), with ``κ`` samples of
preview. From rest (``x*_0 = 0``) the first ``κ`` outputs are ``0``, so the wanted trajectory
must be at rest there (the scenarios start with a lead at rest). Beyond the horizon the last
wanted sample is held. (S1) is the inverse system ::

    x*⁺ = A_z x* + B M⁻¹ w_{·+κ},   s* = −M⁻¹ C A^κ x* + M⁻¹ w_{·+κ},   A_z = A − B M⁻¹ C A^κ,

whose poles are the transmission zeros of ``(A, B, C)`` (and zeros at the origin). It is
bounded exactly when they lie inside the unit circle:

- the decoupled chains of :mod:`~softtrack_cli.lmi.reference` defined directly in discrete
  time, ``(1 − p)^k / (z − p)^k`` per output, have no finite zeros: ``κ = k`` and ``A_z`` is
  nilpotent (a finite impulse response);
- the design model itself (the ``model-following`` reference model) has ``κ = 1`` for a
  mechanical model sampled by zero-order hold (``C_t B_r`` invertible); on the trunk its
  transmission zeros lie within ``|z| ≤ 0.83``.

Otherwise (zeros on or outside the unit circle, or no uniform relative degree) the shaping is a
least-squares solve over the horizon within the tension limits and is reported as not exact.

**The bound of s***. With the impulse response ``g_0 = M⁻¹``, ``g_j = −M⁻¹CA^κ A_z^{j−1} B M⁻¹``
of the inverse system and its tails ``R_i = Σ_{j>i} g_j``, summation by parts gives, for a
trajectory that starts at rest, ::

    s*_k = G⁻¹(1) w_{k+κ} − Σ_{i≥0} R_i Δw_{k+κ−1−i},   Δw_j = w_{j+1} − w_j,           (S2)

with ``G⁻¹(1) = Σ_j g_j`` the inverse of the DC gain, hence ::

    ‖s*_k‖ ≤ ‖G(1)⁻¹‖ max_j ‖w_j‖ + (Σ_i ‖R_i‖) max_j ‖Δw_j‖,                          (S3)

a bound of ``s̄`` from the trajectory's amplitude and its first differences alone
(:func:`inverse_bound`).

**Internal rows within the tension limits.** A square tracking problem with more cables than
marker coordinates tracks internal combinations of the cable displacements at reference 0 (the
trunk's saddle pattern). They are nearly invisible at the tip, so their references are free for
the shaping: when (S1) with them at 0 needs more than the cables can give (a cable can release
only its pretension), a quadratic program over the horizon finds the internal references of
least size with the tension limits met (a margin kept for the feedback), and (S1) is then
applied to the wanted rows and those references, which it reproduces exactly
(:func:`shape`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import DesignImpossibleError, InputError
from . import sdp

#: A Markov parameter ``C A^{j−1} B`` counts as invertible when ``σ_min/σ_max`` exceeds this
#: (the trunk's ``C_t B_r`` has 0.021; a structurally zero one has ~1e-17).
RELATIVE_DEGREE_RCOND = 1e-9
#: Largest magnitude of a transmission zero for which the exact inverse (S1) is accepted: the
#: inverse's impulse response then decays at least like 0.999^j (the trunk's: 0.83).
ZERO_RADIUS_MAX = 0.999
#: The tails of the inverse's impulse response are summed until their norm falls below this
#: fraction of the first one; the rest is bounded by a geometric series.
TAIL_RTOL = 1e-12
#: Most terms of the tail sum of (S3).
TAIL_MAX_TERMS = 200000
#: A wanted sample counts as at rest when its size is below this fraction of the trajectory's
#: largest (m): rounding of the trajectory builders, far below any tracking figure.
REST_RTOL = 1e-12
#: Tension margin of the internal-row program is at least this fraction of each cable's range:
#: the exact inverse then lands strictly inside the limits despite the solver's tolerance.
QP_BOUND_SHRINK = 1e-6
#: Relative weight of ``‖s*‖²`` in the least-squares shaping (regularisation: picks the
#: smallest input among near-equal fits).
LSQ_INPUT_WEIGHT = 1e-8


@dataclass(frozen=True)
class InverseSystem:
    """The exact inverse (S1) of a reference model of uniform relative degree ``κ``.

    As a system from ``w_{·+κ}`` to ``s*``: ``x⁺ = A_z x + B_z w``, ``s* = C_z x + D w``.

    Attributes
    ----------
    kappa : int
        Relative degree: the samples of preview ``s*_k`` needs.
    M : (p, p) float
        ``C A^{κ−1} B``.
    A_z : (r, r) float
        ``A − B M⁻¹ C A^κ``, the zero dynamics.
    B_z, C_z, D : (r, p), (m, r), (m, p) float
        ``B M⁻¹``, ``−M⁻¹ C A^κ``, ``M⁻¹``.
    zero_radius : float
        ``ρ(A_z)``: the largest transmission zero (0 for a chain).
    dc_inverse : (m, p) float
        ``G(1)⁻¹ = D + C_z (I − A_z)⁻¹ B_z``, the inverse of ``C (I − A)⁻¹ B``.
    tails : (J, m, p) float
        ``R_i = C_z A_z^i (I − A_z)⁻¹ B_z`` of (S2), until they are negligible.
    tail_bound : float
        A rigorous bound of ``Σ_{i ≥ J} ‖R_i‖₂`` (the terms not kept).
    """

    kappa: int
    M: np.ndarray
    A_z: np.ndarray
    B_z: np.ndarray
    C_z: np.ndarray
    D: np.ndarray
    zero_radius: float
    dc_inverse: np.ndarray
    tails: np.ndarray
    tail_bound: float

    @property
    def bounded(self) -> bool:
        """Whether (S1) is a stable (bounded) inverse."""
        return self.zero_radius < ZERO_RADIUS_MAX

    @property
    def dc_inverse_norm(self) -> float:
        """``‖G(1)⁻¹‖₂``."""
        return float(np.linalg.norm(self.dc_inverse, 2))

    @property
    def difference_gain(self) -> float:
        """``Σ_i ‖R_i‖₂`` of (S3), tail included."""
        return float(sum(np.linalg.norm(R, 2) for R in self.tails)) + self.tail_bound


@dataclass(frozen=True)
class Shaped:
    """A shaped reference: input, state and output of the reference model, (T, ·).

    Attributes
    ----------
    s_star : (T, m_s) float
        ``s*_k``, ``k = 0 … T−1``.
    x_star : (T+1, r) float
        Reference state from rest.
    y_ref : (T+1, p_t) float
        ``y*_k = C x*_k``.
    wanted : (T+1, p_t) float
        The wanted trajectory, with the internal rows' references as chosen.
    preview : int
        Samples of the wanted trajectory ahead that ``s*_k`` uses (``κ``).
    method : str
        ``"exact"`` (S1), ``"exact, internal rows within the limits"`` or ``"least-squares"``.
    exact : bool
        The reference output equals the wanted rows to rounding.
    residual : float
        ``max_k ‖y*_k − w_k‖_∞`` over the wanted (not internal) rows, output units.
    bound : float or None
        The a-priori bound (S3) on ``max_k ‖s*_k‖`` from the (final) wanted trajectory.
    violation : (sample, input, excess) or None
        The first sample and input where ``s*`` leaves the limits (excess in input units), or
        None (also when no limits were given).
    info : dict
    """

    s_star: np.ndarray
    x_star: np.ndarray
    y_ref: np.ndarray
    wanted: np.ndarray
    preview: int
    method: str
    exact: bool
    residual: float
    bound: float | None
    violation: tuple[int, int, float] | None = None
    info: dict = field(default_factory=dict)

    @property
    def s_max(self) -> float:
        """``max_k ‖s*_k‖₂``."""
        return float(np.max(np.linalg.norm(self.s_star, axis=1))) if self.s_star.size else 0.0


def relative_degree(A: np.ndarray, B: np.ndarray, C: np.ndarray, *,
                    rcond: float = RELATIVE_DEGREE_RCOND) -> int | None:
    """The smallest ``κ ≥ 1`` with ``C A^{κ−1} B`` square and invertible, or None.

    Judged by conditioning (``σ_min/σ_max > rcond``), up to ``κ = r``.
    """
    A, B, C = (np.asarray(a, float) for a in (A, B, C))
    if C.shape[0] != B.shape[1]:
        return None
    X = B.copy()
    for kappa in range(1, A.shape[0] + 1):
        Mk = C @ X
        s = np.linalg.svd(Mk, compute_uv=False)
        if s[0] > 0 and s[-1] / s[0] > rcond:
            return kappa
        X = A @ X
    return None


def inverse_system(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> InverseSystem:
    """The inverse (S1) of ``(A, B, C)`` and the terms of its bound (S2)–(S3).

    Raises
    ------
    DesignImpossibleError
        No uniform relative degree (``C A^{κ−1} B`` singular for every ``κ ≤ r``), or the
        DC gain is singular.
    """
    A, B, C = (np.asarray(a, float) for a in (A, B, C))
    r = A.shape[0]
    kappa = relative_degree(A, B, C)
    if kappa is None:
        raise DesignImpossibleError(
            f"the reference model ({C.shape[0]} outputs, {B.shape[1]} inputs) has no uniform "
            "relative degree: no Markov parameter C A^(κ−1) B is square and invertible, so no "
            "reference input reproduces an arbitrary trajectory")
    Ak = np.linalg.matrix_power(A, kappa)
    M = C @ np.linalg.matrix_power(A, kappa - 1) @ B
    D = np.linalg.inv(M)
    A_z = A - B @ D @ C @ Ak
    B_z, C_z = B @ D, -D @ C @ Ak
    zr = float(np.max(np.abs(np.linalg.eigvals(A_z)))) if r else 0.0
    G1 = C @ np.linalg.solve(np.eye(r) - A, B)
    if np.linalg.cond(G1) > 1.0 / RELATIVE_DEGREE_RCOND:
        raise DesignImpossibleError("the reference model's DC gain is singular: a constant "
                                    "trajectory cannot be held")
    if zr >= 1.0:
        return InverseSystem(kappa, M, A_z, B_z, C_z, D, zr, np.linalg.inv(G1),
                             np.zeros((0,) + D.shape), float("inf"))
    X = np.linalg.solve(np.eye(r) - A_z, B_z)
    tails, tail = _tails(A_z, C_z, X, zr)
    return InverseSystem(kappa, M, A_z, B_z, C_z, D, zr, D + C_z @ X, tails, tail)


def _tails(A_z: np.ndarray, C_z: np.ndarray, X: np.ndarray, zero_radius: float
           ) -> tuple[np.ndarray, float]:
    """``R_i = C_z A_z^i X`` until ``‖R_i‖ ≤`` :data:`TAIL_RTOL` ``‖R_0‖``, and a rigorous bound
    of the rest.

    The rest: with ``q`` such that ``θ = ‖A_z^q‖₂ < 1``, ``‖R_{J+j+lq}‖ ≤ ‖C_z A_z^{J+j}‖ θ^l ‖X‖``,
    so ``Σ_{i≥J} ‖R_i‖ ≤ ‖X‖/(1 − θ) Σ_{j<q} ‖C_z A_z^{J+j}‖``.
    """
    terms = []
    CA = C_z.copy()
    first = None
    for _ in range(TAIL_MAX_TERMS):
        R = CA @ X
        nrm = float(np.linalg.norm(R, 2))
        first = nrm if first is None else first
        terms.append(R)
        CA = CA @ A_z
        if nrm <= TAIL_RTOL * max(first, np.finfo(float).tiny) or not np.any(CA):
            break
    else:
        raise DesignImpossibleError(f"the inverse's impulse response has not decayed in "
                                    f"{TAIL_MAX_TERMS} samples (zero radius {zero_radius:.6f})")
    if not np.any(CA):
        return np.array(terms), 0.0
    P, q, theta = A_z.copy(), 1, float(np.linalg.norm(A_z, 2))
    while theta >= 1.0 and q < TAIL_MAX_TERMS:
        P, q = P @ A_z, q + 1
        theta = float(np.linalg.norm(P, 2))
    rest, CAj = 0.0, CA
    for _ in range(q):
        rest += float(np.linalg.norm(CAj, 2))
        CAj = CAj @ A_z
    return np.array(terms), rest * float(np.linalg.norm(X, 2)) / (1.0 - theta)


def inverse_bound(inverse: InverseSystem, wanted: np.ndarray) -> float:
    """The bound (S3) of ``max_k ‖s*_k‖₂`` from a trajectory ``w`` (T+1, p) that starts at rest.

    From (S2), term by term: ``‖s*_k‖ ≤ max_j ‖G(1)⁻¹ w_j‖ + Σ_i max_j ‖R_i Δw_j‖`` plus the
    tail bound times ``max_j ‖Δw_j‖``. It is never above the coarser
    ``‖G(1)⁻¹‖ max‖w‖ + (Σ‖R_i‖) max‖Δw‖`` (:attr:`InverseSystem.dc_inverse_norm`,
    :attr:`InverseSystem.difference_gain`).
    """
    W = np.asarray(wanted, float)
    if W.shape[0] == 0:
        return 0.0
    amp = float(np.max(np.linalg.norm(W @ inverse.dc_inverse.T, axis=1)))
    if W.shape[0] == 1:
        return amp
    dW = np.diff(W, axis=0)
    terms = np.linalg.norm(np.einsum("imp,tp->itm", inverse.tails, dW), axis=2).max(axis=1)
    dmax = float(np.max(np.linalg.norm(dW, axis=1)))
    return amp + float(terms.sum()) + inverse.tail_bound * dmax


def exact_inverse(A: np.ndarray, B: np.ndarray, C: np.ndarray, wanted: np.ndarray,
                  inverse: InverseSystem | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(S1) from rest: ``s*`` (T, m_s) and ``x*`` (T+1, r) with ``C x*_k = w_k`` for ``k ≥ κ``.

    Parameters
    ----------
    A, B, C : reference model (r, r), (r, m_s), (p, r)
    wanted : (T+1, p) float
        At rest (0) for its first ``κ`` samples; held at its last sample beyond ``T``.
    inverse : InverseSystem, optional
        From :func:`inverse_system` (computed when not given).

    Raises
    ------
    InputError
        The trajectory does not start at rest for ``κ`` samples.
    """
    A, B, C = (np.asarray(a, float) for a in (A, B, C))
    inv = inverse_system(A, B, C) if inverse is None else inverse
    W = np.asarray(wanted, float)
    T = W.shape[0] - 1
    k = inv.kappa
    scale = max(float(np.abs(W).max()), np.finfo(float).tiny) if W.size else 1.0
    head = W[:min(k, T + 1)]
    if np.any(np.abs(head) > REST_RTOL * scale):
        raise InputError(
            f"the reference model needs {k} sample(s) of preview, so the wanted trajectory must "
            f"be at rest for its first {k} sample(s) ({k * 1:d} × h); it moves at sample "
            f"{int(np.flatnonzero(np.any(np.abs(head) > REST_RTOL * scale, axis=1))[0])}: give "
            "it a lead at rest")
    padded = np.vstack([W, np.repeat(W[-1:], k, axis=0)])
    Ak = np.linalg.matrix_power(A, k)
    CAk = C @ Ak
    Minv = inv.D
    x = np.zeros(A.shape[0])
    S = np.empty((T, B.shape[1]))
    X = np.empty((T + 1, A.shape[0]))
    X[0] = x
    for j in range(T):
        s = Minv @ (padded[j + k] - CAk @ x)
        S[j] = s
        x = A @ x + B @ s
        X[j + 1] = x
    return S, X


def _amplitude(W: np.ndarray) -> float:
    """``max_k ‖W_k‖₂`` (0 for no rows)."""
    return float(np.max(np.linalg.norm(W, axis=1))) if W.size else 0.0


def _bounds(limits, m: int, margin: float) -> tuple[np.ndarray, np.ndarray]:
    lo = np.asarray(limits[0], float).reshape(m)
    hi = np.asarray(limits[1], float).reshape(m)
    shrink = np.maximum(float(margin), QP_BOUND_SHRINK * (hi - lo))
    return lo + shrink, hi - shrink


def first_violation(s_star: np.ndarray, limits, margin: float = 0.0,
                    names: tuple[str, ...] | None = None) -> tuple[int, int, float] | None:
    """The first sample and input at which ``s*`` leaves ``[lo + margin, hi − margin]``.

    Returns
    -------
    (sample, input, excess) or None
        ``excess`` > 0 in input units (N).
    """
    S = np.asarray(s_star, float)
    lo = np.asarray(limits[0], float) + margin
    hi = np.asarray(limits[1], float) - margin
    over = np.maximum(S - hi[None, :], lo[None, :] - S)
    bad = np.argwhere(over > 0)
    if bad.size == 0:
        return None
    k, j = (int(v) for v in bad[0])
    return k, j, float(over[k, j])


def _qp_internal(A, B, C, wanted, given, internal, lo, hi, *, exact_rows: bool,
                 input_weight: float = LSQ_INPUT_WEIGHT):
    """The program over the horizon behind :func:`shape` (cvxpy, Clarabel).

    Variables ``x*`` (T+1, r) from rest and ``s*`` (T, m); ``lo ≤ s* ≤ hi``. With
    ``exact_rows``: the given rows equal the wanted ones from sample 1 on, and the internal rows'
    size ``Σ‖C_I x*‖²`` is minimised; otherwise every row's misfit is minimised (least squares).
    Scaled so that each output row and each input has unit size.
    """
    import cvxpy as cp

    T = wanted.shape[0] - 1
    r, m = B.shape
    ys = np.maximum(np.abs(C @ np.linalg.solve(np.eye(r) - A, B)).sum(axis=1), np.finfo(float).tiny)
    us = np.maximum(hi - lo, np.finfo(float).tiny)
    Cs = C / ys[:, None]
    Ws = wanted / ys[None, :]
    Bs = B * us[None, :]
    X = cp.Variable((T + 1, r))
    V = cp.Variable((T, m))  # s* = us · V
    cons = [X[0] == 0, X[1:] == X[:-1] @ A.T + V @ Bs.T,
            V >= (lo / us)[None, :], V <= (hi / us)[None, :]]
    reg = input_weight * cp.sum_squares(V)
    if exact_rows:
        cons.append(X[1:] @ Cs[given].T == Ws[1:, given])
        obj = (cp.sum_squares(X[1:] @ Cs[internal].T) if len(internal) else 0.0) + reg
    else:
        obj = cp.sum_squares(X[1:] @ Cs.T - Ws[1:]) + reg
    prob = cp.Problem(cp.Minimize(obj), cons)
    rep = sdp.solve(prob, "clarabel", what="reference shaping over the horizon")
    return np.asarray(V.value) * us[None, :], np.asarray(X.value), rep


def shape(A: np.ndarray, B: np.ndarray, C: np.ndarray, wanted: np.ndarray, *,
          internal: tuple[int, ...] = (), limits: tuple[np.ndarray, np.ndarray] | None = None,
          margin: float = 0.0) -> Shaped:
    """Shape ``s*`` so that the reference model's output is the wanted trajectory (module notes).

    Parameters
    ----------
    A, B, C : reference model (r, r), (r, m_s), (p_t, r)
    wanted : (T+1, p_t) float
        Wanted tracked outputs, at rest for the first ``κ`` samples.
    internal : tuple of int
        Rows whose reference is free for the tension limits (internal combinations of the cable
        displacements, wanted 0).
    limits : (lo, hi) of (m_s,) float, optional
        Range of ``s*`` (the actuator-space references of the model-following law: ``u_min``,
        ``u_max``). None: no limits (the decoupled chains, whose ``s*`` is an output).
    margin : float, ≥ 0
        Kept inside the limits for the feedback (input units).

    Returns
    -------
    Shaped

    Raises
    ------
    InputError
        A trajectory not at rest at its start; one that needs more than the limits give even
        with the internal rows (the first sample and input are named).
    """
    A, B, C = (np.asarray(a, float) for a in (A, B, C))
    W = np.asarray(wanted, float)
    if W.ndim != 2 or W.shape[1] != C.shape[0]:
        raise InputError(f"wanted must have shape (T+1, {C.shape[0]}), got {W.shape}")
    if not np.all(np.isfinite(W)):
        raise InputError("the wanted trajectory has non-finite values")
    p = C.shape[0]
    internal = tuple(int(i) for i in internal)
    given = [i for i in range(p) if i not in internal]
    try:
        inv = inverse_system(A, B, C)
    except DesignImpossibleError:
        inv = None
    if inv is not None and inv.bounded:
        S, X = exact_inverse(A, B, C, W, inv)
        method = "exact"
        if limits is not None and internal:
            lo, hi = _bounds(limits, B.shape[1], margin)
            if first_violation(S, (lo, hi)) is not None:
                try:
                    _, Xq, _ = _qp_internal(A, B, C, W, given, list(internal), lo, hi, exact_rows=True)
                except (sdp.InfeasibleLMIError, sdp.InaccurateSolveError):
                    # not even the internal rows help (Clarabel reports some infeasible
                    # programs as a failure): the exact input's violation is reported
                    Xq = None
                if Xq is not None:
                    W = W.copy()
                    rows = list(internal)
                    W[1:, rows] = Xq[1:] @ C[rows].T
                    W[0, rows] = 0.0
                    S, X = exact_inverse(A, B, C, W, inv)
                    method = "exact, internal rows within the limits"
        y = X @ C.T
        resid = float(np.max(np.abs(y[:, given] - W[:, given]))) if given else 0.0
        shaped = Shaped(S, X, y, W, inv.kappa, method, True, resid, inverse_bound(inv, W), None,
                        {"zero_radius": inv.zero_radius, "dc_inverse_norm": inv.dc_inverse_norm,
                         "difference_gain": inv.difference_gain,
                         "coarse_bound": inv.dc_inverse_norm * _amplitude(W)
                         + inv.difference_gain * _amplitude(np.diff(W, axis=0))})
    else:
        if limits is None:
            lo = np.full(B.shape[1], -1e6)
            hi = -lo
        else:
            lo, hi = _bounds(limits, B.shape[1], margin)
        S, _, _ = _qp_internal(A, B, C, W, given, list(internal), lo, hi, exact_rows=False)
        X = np.zeros((S.shape[0] + 1, A.shape[0]))
        for j in range(S.shape[0]):
            X[j + 1] = A @ X[j] + B @ S[j]
        y = X @ C.T
        resid = float(np.max(np.abs(y[:, given] - W[:, given]))) if given else 0.0
        why = ("no uniform relative degree" if inv is None else
               f"a transmission zero at |z| = {inv.zero_radius:.4f} ≥ {ZERO_RADIUS_MAX}")
        shaped = Shaped(S, X, y, W, 1, "least-squares", False, resid, None, None, {"why": why})
    if limits is not None:
        from dataclasses import replace

        shaped = replace(shaped, violation=first_violation(shaped.s_star, limits))
    return shaped
