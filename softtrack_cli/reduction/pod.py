"""Proper orthogonal decomposition from snapshot simulations (method.md §3).

Snapshots are states ``x_k = (v_k, q_k)`` of backward-Euler simulations of the full model
(method.md §2) from rest: a step in each cable alone, and random piecewise-constant inputs
(seeded). The POD basis is the leading left singular vectors of the snapshot matrix in an
inner product ``⟨x, y⟩_Θ = xᵀ Θ y``:

- ``"energy"`` (default): ``Θ = blockdiag(M, K)``, so ``‖x‖_Θ² = vᵀMv + qᵀKq`` is twice the
  mechanical energy (J): velocities and displacements are weighed in one physical unit.
- ``"euclidean"``: ``Θ = I`` (mixes m/s and m).

Computation, rank-revealing and without squaring the condition number: a thin Euclidean SVD
``X = U₁ S₁ Y₁ᵀ`` (rank ``ρ``: singular values above ``SNAPSHOT_RANK_RTOL · s₁``), the Cholesky
factor ``U₁ᵀ Θ U₁ = L Lᵀ`` of the Gram matrix of that basis, and the SVD
``Lᵀ S₁ = Ũ Σ Ỹᵀ``. Then ``X = V Σ (Y₁Ỹ)ᵀ`` with ``V = U₁ L⁻ᵀ Ũ``, ``VᵀΘV = I``: ``Σ`` are the
POD singular values in the Θ-norm and ``Σ_{i≤r} σ_i² / Σ_i σ_i²`` the energy captured at
order ``r``.

Projection (method.md §3, (3)): ``"state"`` (default) is Galerkin in the POD inner product on
the explicit form ``x⁺ = A x + B u``: the effective left basis is ``W_r = Θ V`` (``W_rᵀ V = I``,
``A_r = VᵀΘ A V``). With ``Θ = blockdiag(M, K)`` and the exact backward-Euler scheme, ``A`` is a
contraction in ``‖·‖_Θ`` (backward Euler of a system that dissipates ``vᵀMv + qᵀKq``), so
``‖A_r‖_Θ ≤ 1``: the reduced model cannot be unstable. The descriptor left basis passed to
``make_reduced_model`` is ``W = E⁻ᵀ W_r`` (then ``WᵀEV = W_rᵀV = I`` and ``WᵀFV = W_rᵀAV``).
``"descriptor"`` is the literal Galerkin ``W = V`` on ``E x⁺ = F x + G u`` (effective left basis
``EᵀV (VᵀEV)⁻ᵀ``), kept as an option; it has no such stability guarantee.

If every snapshot lies in the span of ``V`` (``r`` = the snapshot rank), the reduced model
reproduces each training trajectory exactly, whatever the left basis.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp

from ..errors import DesignImpossibleError, NumericalError, ParameterError

#: Singular values of the snapshot matrix below this fraction of the largest are rounding
#: (about 100 ulps of float64): they fix the numerical rank of the snapshot set.
SNAPSHOT_RANK_RTOL: float = 1e-13

#: Default number of simulated steps per run (100 steps = 4 s at h = 0.04 s: the backward-
#: Euler trunk settles in about 0.4 s, the accurate one in about 2 s, method.md §8).
DEFAULT_STEPS: int = 100

#: Default number of random piecewise-constant input runs (beside one step per cable).
DEFAULT_RANDOM_RUNS: int = 4

#: Default hold of a random input level, in steps (0.2 s at h = 0.04 s: between the first
#: bending period, 0.25 s, and the settling time).
DEFAULT_HOLD_STEPS: int = 5

INNER_PRODUCTS = ("energy", "euclidean")
PROJECTIONS = ("state", "descriptor")

Progress = Callable[[str, float], None] | None


@dataclass(frozen=True)
class PODBases:
    """POD bases of order ``r``.

    Attributes
    ----------
    V : (2n, r) float
        POD modes, ``VᵀΘV = I``.
    W : (2n, r) float
        Descriptor left basis for ``make_reduced_model``.
    W_effective : (2n, r) float
        Effective left basis ``W_r``, ``W_rᵀ V = I``.
    singular_values : (ρ,) float
        POD singular values in the Θ-norm (all ``ρ`` of the snapshot rank), decreasing.
    energy : (ρ,) float
        ``energy[r−1] = Σ_{i≤r} σ_i² / Σ σ_i²``, the fraction captured at each order.
    info : dict
    """

    V: np.ndarray
    W: np.ndarray
    W_effective: np.ndarray
    singular_values: np.ndarray
    energy: np.ndarray
    info: dict = field(default_factory=dict)


def snapshot_inputs(
    m: int,
    n_steps: int = DEFAULT_STEPS,
    *,
    n_random: int = DEFAULT_RANDOM_RUNS,
    hold_steps: int = DEFAULT_HOLD_STEPS,
    amplitude: float | np.ndarray = 1.0,
    steps: bool = True,
    seed: int = 0,
) -> np.ndarray:
    """Training inputs: one step per cable and random piecewise-constant runs.

    Parameters
    ----------
    m : int
        Number of inputs (cables).
    n_steps : int
        Samples per run ``T``.
    n_random : int
        Number of random runs; each holds a level, uniform in ``[−a, a]`` per cable, for
        ``hold_steps`` samples.
    hold_steps : int
        Samples per random level.
    amplitude : float or (m,) float, N
        ``a``: step height and random range per cable.
    steps : bool
        Include the ``m`` step runs (input ``a_i`` on cable ``i`` alone).
    seed : int
        Seed of the random levels (``numpy.random.default_rng``).

    Returns
    -------
    inputs : (T, m, k) float, N
        ``k = m·steps + n_random`` runs.
    """
    for name, value, least in (("n_steps", n_steps, 1), ("hold_steps", hold_steps, 1), ("n_random", n_random, 0)):
        if value < least:
            raise ParameterError(name, f"must be ≥ {least}, got {value} (POD snapshots)")
    a = np.broadcast_to(np.asarray(amplitude, dtype=float), (m,))
    runs = []
    if steps:
        for i in range(m):
            u = np.zeros((n_steps, m))
            u[:, i] = a[i]
            runs.append(u)
    rng = np.random.default_rng(seed)
    n_levels = -(-n_steps // hold_steps)
    for _ in range(n_random):
        levels = rng.uniform(-1.0, 1.0, size=(n_levels, m)) * a
        runs.append(np.repeat(levels, hold_steps, axis=0)[:n_steps])
    if not runs:
        raise ParameterError("n_random", "no runs: steps is off and n_random = 0 (POD snapshots)")
    return np.stack(runs, axis=2)


def collect_snapshots(system, inputs: np.ndarray, x0: np.ndarray | None = None, progress: Progress = None) -> np.ndarray:
    """Simulate the full model and stack its states as snapshot columns.

    Parameters
    ----------
    system : DiscreteSystem
    inputs : (T, m, k) float, N
    x0 : (2n, k) float or None
        Initial states (default: rest).
    progress : callable(str, float) or None

    Returns
    -------
    X : (2n, T·k) float
        States ``x_1 … x_T`` of each run (plus ``x_0`` of each run when it is nonzero).
    """
    U = np.asarray(inputs, dtype=float)
    if U.ndim == 2:
        U = U[:, :, None]
    k = U.shape[2]
    X0 = np.zeros((system.nx, k)) if x0 is None else np.asarray(x0, dtype=float).reshape(system.nx, k)
    states = system.simulate(X0, U, progress=progress)  # (T+1, 2n, k)
    first = 0 if np.any(X0) else 1
    return np.ascontiguousarray(states[first:].transpose(1, 2, 0).reshape(system.nx, -1))


def inner_product_matrix(system, inner_product: str = "energy") -> sp.csr_matrix | None:
    """``Θ`` of the POD inner product on ``x = (v, q)``: ``blockdiag(M, K)`` or ``None`` (identity)."""
    if inner_product == "euclidean":
        return None
    if inner_product == "energy":
        return sp.block_diag([system.model.M, system.model.K], format="csr")
    raise ParameterError("inner_product", f"must be one of {INNER_PRODUCTS}, got {inner_product!r} (POD)")


def pod_modes(
    snapshots: np.ndarray, theta: sp.spmatrix | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """All POD modes of a snapshot matrix in the inner product ``Θ``.

    Parameters
    ----------
    snapshots : (N, s) float
    theta : (N, N) sparse SPD or None
        Inner product matrix (``None``: Euclidean).

    Returns
    -------
    modes : (N, ρ) float
        ``modesᵀ Θ modes = I``, ``ρ`` the numerical rank of the snapshots.
    singular_values : (ρ,) float
        Decreasing.
    """
    X = np.asarray(snapshots, dtype=float)
    if not np.all(np.isfinite(X)):
        raise NumericalError("POD: the snapshot matrix has non-finite entries (unstable simulation?)")
    U1, s1, _ = np.linalg.svd(X, full_matrices=False)
    if s1.size == 0 or s1[0] == 0.0:
        raise DesignImpossibleError("POD: every snapshot is zero (no input reached the state)")
    rank = int(np.sum(s1 > SNAPSHOT_RANK_RTOL * s1[0]))
    U1, s1 = U1[:, :rank], s1[:rank]
    if theta is None:
        return U1, s1
    G = U1.T @ (theta @ U1)
    try:
        Lc = np.linalg.cholesky(0.5 * (G + G.T))
    except np.linalg.LinAlgError as exc:
        raise NumericalError("POD: the inner product matrix is not positive definite on the snapshots") from exc
    Ut, sig, _ = np.linalg.svd(Lc.T * s1, full_matrices=False)
    modes = U1 @ np.linalg.solve(Lc.T, Ut)
    return modes, sig


def left_basis_from_effective(system, W_eff: np.ndarray) -> np.ndarray:
    """Descriptor left basis ``W = E⁻ᵀ W_r`` whose effective basis (method.md §3) is ``W_r``.

    ``Eᵀ = [[S, −hI], [0, I]]``: ``w_q = y_q``, ``w_v = S⁻¹(y_v + h y_q)``; one solve with the
    cached factor of ``S``. Then ``WᵀEV = W_rᵀV`` and ``WᵀFV = W_rᵀAV``.

    Parameters
    ----------
    system : DiscreteSystem
    W_eff : (2n, r) float

    Returns
    -------
    (2n, r) float
    """
    n, h = system.n, system.model.h
    yv, yq = W_eff[:n], W_eff[n:]
    wv = system.solve_S(yv + h * yq)
    return np.vstack([np.asarray(wv).reshape(yv.shape), yq])


def _check_order(order, rank: int, n_snapshots: int) -> int:
    if order is None:
        return rank
    if not isinstance(order, (int, np.integer)) or isinstance(order, bool) or order < 1:
        raise ParameterError("order", f"must be a positive integer, got {order!r} (POD)")
    if order > rank:
        raise DesignImpossibleError(
            f"POD: order r = {order} exceeds the rank {rank} of the {n_snapshots} snapshots; "
            f"add runs or steps, or choose r ≤ {rank}"
        )
    return int(order)


def _bases_from_modes(system, modes: np.ndarray, order: int, theta, projection: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(V, W, W_eff)`` of order ``r`` from all POD modes (see the module docstring)."""
    V = modes[:, :order]
    if projection == "state":
        W_eff = V if theta is None else np.asarray(theta @ V)
        return V, left_basis_from_effective(system, W_eff), W_eff
    E = system.model.E()
    WEV = V.T @ np.asarray(E @ V)
    cond = np.linalg.cond(WEV)
    if not np.isfinite(cond) or cond > 1e12:
        raise DesignImpossibleError(
            f"POD: descriptor Galerkin matrix VᵀEV is singular (condition {cond:.1e}); use projection 'state'"
        )
    W_eff = np.asarray(E.T @ V) @ np.linalg.inv(WEV).T
    return V, V, W_eff


def _all_modes(
    system,
    *,
    snapshots,
    inputs,
    inner_product: str,
    projection: str,
    n_steps: int,
    n_random: int,
    hold_steps: int,
    amplitude,
    seed: int,
    progress: Progress,
) -> tuple[np.ndarray, np.ndarray, object, dict]:
    """Snapshots (simulated unless given) and all their POD modes; the info common to all orders."""
    if projection not in PROJECTIONS:
        raise ParameterError("projection", f"must be one of {PROJECTIONS}, got {projection!r} (POD)")
    theta = inner_product_matrix(system, inner_product)
    source = "given snapshots"
    if snapshots is None:
        source = "simulated, given inputs"
        if inputs is None:
            source = "simulated"
            inputs = snapshot_inputs(
                system.m, n_steps, n_random=n_random, hold_steps=hold_steps, amplitude=amplitude, seed=seed
            )
        sub = None if progress is None else (lambda msg, f: progress(f"POD snapshots: {msg}", 0.8 * f))
        snapshots = collect_snapshots(system, inputs, progress=sub)
    X = np.asarray(snapshots, dtype=float)
    if X.ndim != 2 or X.shape[0] != system.nx:
        raise ParameterError("snapshots", f"must have shape (2n = {system.nx}, s), got {X.shape} (POD)")
    if progress is not None:
        progress(f"POD: SVD of {X.shape[1]} snapshots", 0.8)
    modes, sig = pod_modes(X, theta)
    energy = np.cumsum(sig**2) / np.sum(sig**2)
    if progress is not None:
        progress("POD: modes", 1.0)
    info = {
        "inner_product": inner_product,
        "projection": projection,
        "snapshots": source,
        "n_snapshots": int(X.shape[1]),
        "snapshot_rank": int(modes.shape[1]),
        "singular_values": sig.tolist(),
        "energy_captured": energy.tolist(),
    }
    if source == "simulated":
        info.update(
            seed=int(seed), n_steps=int(n_steps), n_random=int(n_random), hold_steps=int(hold_steps),
            amplitude=np.broadcast_to(np.asarray(amplitude, float), (system.m,)).tolist(),
        )
    return modes, sig, theta, info


def pod_bases(
    system,
    order: int | None,
    *,
    snapshots: np.ndarray | None = None,
    inputs: np.ndarray | None = None,
    inner_product: str = "energy",
    projection: str = "state",
    n_steps: int = DEFAULT_STEPS,
    n_random: int = DEFAULT_RANDOM_RUNS,
    hold_steps: int = DEFAULT_HOLD_STEPS,
    amplitude: float | np.ndarray = 1.0,
    seed: int = 0,
    progress: Progress = None,
) -> PODBases:
    """POD bases from snapshot simulations (method.md §3).

    Parameters
    ----------
    system : DiscreteSystem
        Factorised backward-Euler descriptor model (method.md §2).
    order : int or None
        ``r``; ``None`` takes the numerical rank of the snapshots (every snapshot kept).
    snapshots : (2n, s) float or None
        Snapshots given directly (e.g. from the accurate plant); otherwise simulated.
    inputs : (T, m, k) float or None, N
        Training inputs; default :func:`snapshot_inputs` with the parameters below.
    inner_product : {"energy", "euclidean"}
    projection : {"state", "descriptor"}
        See the module docstring.
    n_steps, n_random, hold_steps, amplitude, seed
        Passed to :func:`snapshot_inputs` when neither ``snapshots`` nor ``inputs`` is given.
    progress : callable(str, float) or None

    Returns
    -------
    PODBases

    Raises
    ------
    ParameterError
        Bad parameters.
    DesignImpossibleError
        ``r`` exceeds the snapshot rank, or the Galerkin matrix ``VᵀEV`` is singular.
    """
    modes, sig, theta, info = _all_modes(
        system, snapshots=snapshots, inputs=inputs, inner_product=inner_product, projection=projection,
        n_steps=n_steps, n_random=n_random, hold_steps=hold_steps, amplitude=amplitude, seed=seed,
        progress=progress,
    )
    order = _check_order(order, modes.shape[1], info["n_snapshots"])
    V, W, W_eff = _bases_from_modes(system, modes, order, theta, projection)
    energy = np.asarray(info["energy_captured"])
    info["energy_captured_at_order"] = float(energy[order - 1])
    return PODBases(V, W, W_eff, sig, energy, info)


def proper_orthogonal_decomposition(
    system,
    order: int | None,
    *,
    design: str = "zoh",
    coordinates: str = "balanced",
    progress: Progress = None,
    **options,
):
    """POD reduced model of order ``r`` (method.md §3) as a :class:`ReducedModel`.

    Parameters
    ----------
    system : DiscreteSystem
    order : int or None
        ``r`` (``None``: the snapshot rank).
    design : {"zoh", "backward-euler"}
        Passed to ``make_reduced_model`` (method.md §8).
    coordinates : {"balanced", "as-is"}
        Passed to ``make_reduced_model``.
    progress : callable(str, float) or None
    **options
        Keyword arguments of :func:`pod_bases`.

    Returns
    -------
    ReducedModel
        ``method="pod"``; ``info`` holds the singular values and the energy per order.
    """
    from .projection import make_reduced_model

    bases = pod_bases(system, order, progress=progress, **options)
    return make_reduced_model(
        system, bases.V, bases.W, "pod", design=design, coordinates=coordinates, info=dict(bases.info)
    )


def pod_reducer(
    system,
    *,
    design: str = "zoh",
    coordinates: str = "balanced",
    progress: Progress = None,
    **options,
) -> Callable[[int], object]:
    """A callable ``r ↦ ReducedModel`` that simulates and decomposes once (on first call).

    Parameters as :func:`proper_orthogonal_decomposition`; for order scans.
    """
    from .projection import make_reduced_model

    projection = options.get("projection", "state")
    cache: dict[str, tuple] = {}

    def reduce(order: int | None):
        if "m" not in cache:
            kw = dict(
                snapshots=None, inputs=None, inner_product="energy", projection="state", n_steps=DEFAULT_STEPS,
                n_random=DEFAULT_RANDOM_RUNS, hold_steps=DEFAULT_HOLD_STEPS, amplitude=1.0, seed=0,
            )
            unknown = set(options) - set(kw)
            if unknown:
                raise ParameterError("options", f"unknown POD options {sorted(unknown)}")
            kw.update(options)
            cache["m"] = _all_modes(system, progress=progress, **kw)
        modes, sig, theta, info = cache["m"]
        r = _check_order(order, modes.shape[1], info["n_snapshots"])
        V, W, _ = _bases_from_modes(system, modes, r, theta, projection)
        info = dict(info, energy_captured_at_order=float(info["energy_captured"][r - 1]))
        return make_reduced_model(system, V, W, "pod", design=design, coordinates=coordinates, info=info)

    return reduce
