"""The tracking controller's LMI: the loop (21), (31), the matrices of (33'), (33) (method.md §6).

Equations (9)–(10), (15)–(21), (30)–(33') of method.md.

With ``z = (e_t, x_r*, x_i) ∈ R^{2r+p_t}`` (tracking error (10), reference state (9),
integral of the tracked-output error (20)) and the control law (20)

    u = −L* x_r* − L x̂_r − d̂_u − L_i x_i,     K_c = [L, L + L*, L_i],

the loop is (21) ``z⁺ = (A_c − B̄ K_c) z + B̄ w + B_s s* + B_ε ε`` with the actuator-channel
coupling ``w = L e_ox + (d_u − d̂_u) ∈ R^m`` (method.md §6: exact, and linear in the design
variables), and

    A_c = [[A_r, A_r − A_r*, 0], [0, A_r*, 0], [C_t, C_t − C_t*, I]],   B̄ = [B_r; 0; 0],
    B_s = [−B_r*; B_r*; 0],   B_ε = [B_r⊥; 0; 0]  (``uncertainty="complement"``, the paper's)
                              or [I_r; 0; 0]     (``uncertainty="full"``, the toolbox's),
    C̃ = [C_t, C_t − C_t*, 0]   (y_t − y_t* = C̃ z).

The gains come from (33') with a decay rate ``α_c`` (top-left block ``−(1 − α_c) X_t``), the gain
bound and an optional effort penalty ``ρ_u``:

    [[ −(1−α_c) X_t , *      , *     , *     , *    , *    , *    ],
     [  0           , −β_t I , *     , *     , *    , *    , *    ],
     [  0           ,  0     , −ω_t I, *     , *    , *    , *    ],
     [  0           ,  0     ,  0    , −γ_t I, *    , *    , *    ],
     [ A_c X_t − B̄ Y,  B̄     ,  B_s  ,  B_ε  , −X_t , *    , *    ],
     [ C̃ X_t        ,  0     ,  0    ,  0    ,  0   , −μ I , *    ],
     [ ρ_u Y        ,  0     ,  0    ,  0    ,  0   ,  0   , −μ I ]]  ≺ 0       (33')

(the last block row only when ``ρ_u > 0``), ``Y = K_c X_t``, ``μ = 1/α_t``.

Gain bound, as for the observer (in the input coordinates where ``B_r = Q R`` is orthonormal,
``u' = R u``): ``[[−κ_c X_t, (R Y)ᵀ], [R Y, −I]] ≺ 0`` with the normalisation ``X_t ⪰ I``.
Together they give ``‖B_r K_c‖₂ < √κ_c``: a bound on what the feedback does to the reduced state
per sample, independent of the units of ``u``. Without the normalisation the bound is void:
(33') is invariant under a congruence (:mod:`~softtrack_cli.lmi.controller`), and a small
``X_t`` satisfies any gain bound.

(33') states
``ΔV ≤ −α_c V − (‖C̃ z‖² + ρ_u²‖K_c z‖²)/μ + β_t ‖w‖² + ω_t ‖s*‖² + γ_t ‖ε‖²`` for
``V = zᵀ X_t⁻¹ z``, hence ``ρ(A_c − B̄ K_c) < √(1 − α_c)``.

The matrices here are assembled from stored ``X_t`` and ``K_c`` with rounding-error radii
(:class:`~softtrack_cli.lmi.verify.Bounded`), for the re-checks of a design
(:func:`~softtrack_cli.lmi.controller.verify_controller`); the solve itself, with its
reformulation (33''), is :func:`~softtrack_cli.lmi.controller.design_controller`.

The paper's literal block-diagonal variant (33) (``structure="block-diagonal"``) is offered
too: ``X_t = diag(X_1, X_2, X_3)``, the observer error ``e_o`` as input with
``B_e diag(X_1, I) = [[B_r Y_1, B̃_r], 0, 0]`` and weight ``β_t e_oᵀ diag(X_1⁻¹, I) e_o`` (after the
congruence, the block ``−β_t diag(X_1, I)``, linear for a fixed ``β_t``). It is infeasible
whenever the integrator is present: for ``z = (0, 0, x_i)`` the quadratic form of the
condition is ``‖B_r L_i x_i‖²_{P_1} + α_c x_iᵀ P_3 x_i ≥ 0`` (``P = X_t⁻¹``), and in the LMI itself
the fixed vector ``v = (z, 0, 0, 0, z, 0)`` gives ``vᵀ M v = α_c x_iᵀ X_3 x_i ≥ 0``
(:func:`integrator_witness`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .observer import orthonormal_complement
from .reference import ReferenceModel
from .verify import Bounded, bounded_block, one_minus


@dataclass(frozen=True)
class LoopMatrices:
    """The matrices of the tracking loop (21), (31).

    Attributes
    ----------
    A_c : (n_z, n_z) float, n_z = 2r + p_t
    B_bar : (n_z, m) float
        ``B̄ = [B_r; 0; 0]`` (input of ``u`` and of ``w``).
    B_s : (n_z, m_s) float
        ``[B_r N − B_r*; B_r*; 0]`` (``N = 0`` without feedforward).
    B_eps : (n_z, n_ε) float
        ``[B_r⊥; 0; 0]`` or ``[I; 0; 0]``.
    C_tilde : (p_t, n_z) float
    B_D : (n_z, N) float
        ``[B̃_r; 0; 0]``, the ``D_u`` part of ``B_e`` (used by the literal (33) only).
    r, p_t : int
    """

    A_c: np.ndarray
    B_bar: np.ndarray
    B_s: np.ndarray
    B_eps: np.ndarray
    C_tilde: np.ndarray
    B_D: np.ndarray
    r: int
    p_t: int


def _uncertainty_directions(B_r: np.ndarray, uncertainty: str) -> np.ndarray:
    """The columns of ``B_ε`` in the reduced state, (r, r − m) or (r, r): the orthonormal
    complement of ``B_r`` (``"complement"``, the modelling error where the input cannot
    cancel it) or every direction (``"full"``)."""
    if uncertainty == "complement":
        return orthonormal_complement(B_r)
    if uncertainty == "full":
        return np.eye(B_r.shape[0])
    raise InputError(f"uncertainty must be 'complement' or 'full', got {uncertainty!r}")


def loop_matrices(A_r: np.ndarray, B_r: np.ndarray, C_t: np.ndarray, ref: ReferenceModel, *,
                  uncertainty: str = "complement", feedforward: np.ndarray | None = None,
                  q_d: int = 0) -> LoopMatrices:
    """Build ``A_c, B̄, B_s, B_ε, C̃`` of (21), (31) (and ``[B̃_r; 0; 0]`` for the literal (33)).

    Parameters
    ----------
    A_r : (r, r), B_r : (r, m), C_t : (p_t, r) float
    ref : ReferenceModel
        ``A_s`` (r, r), ``B_s`` (r, m_s), ``C_s`` (p_t, r).
    uncertainty : {"complement", "full"}
    feedforward : (m, m_s) float, optional
        ``N``: the ``s*`` input of ``e_t`` becomes ``B_r N − B_r*``.
    q_d : int
        Disturbance order of the observer (sizes ``B_D``).

    Returns
    -------
    LoopMatrices
    """
    r, m = B_r.shape
    p_t = C_t.shape[0]
    As, Bs, Cs = ref.A_s, ref.B_s, ref.C_s
    if As.shape != (r, r) or Cs.shape != (p_t, r) or Bs.shape[0] != r:
        raise InputError(
            f"the reference model must have as many states as the reduced model (r = {r}) "
            f"and p_t = {p_t} outputs: A_s {As.shape}, B_s {Bs.shape}, C_s {Cs.shape}")
    ms = Bs.shape[1]
    Z = np.zeros
    A_c = np.block([[A_r, A_r - As, Z((r, p_t))],
                    [Z((r, r)), As, Z((r, p_t))],
                    [C_t, C_t - Cs, np.eye(p_t)]])
    B_bar = np.vstack([B_r, Z((r + p_t, m))])
    top = -Bs if feedforward is None else B_r @ feedforward - Bs
    B_s = np.vstack([top, Bs, Z((p_t, ms))])
    Be = _uncertainty_directions(B_r, uncertainty)
    B_eps = np.vstack([Be, Z((r + p_t, Be.shape[1]))])
    C_tilde = np.hstack([C_t, C_t - Cs, Z((p_t, p_t))])
    N = (int(q_d) + 1) * m
    B_D = Z((2 * r + p_t, N))
    B_D[:r, :m] = B_r
    return LoopMatrices(A_c, B_bar, B_s, B_eps, C_tilde, B_D, r, p_t)


def error_loop_matrices(A_r: np.ndarray, B_r: np.ndarray, C_t: np.ndarray, *,
                        uncertainty: str = "complement", q_d: int = 0) -> LoopMatrices:
    """The loop of the model-following law (method.md §6b): ``z_e = (e_t, x_i)``, no reference input.

    With the design model as reference model (``A_r* = A_r``, ``B_r* = B_r``, ``C_t* = C_t``), the
    feedforward ``u_ff = s*`` and the feedback on ``x̂_r − x_r*`` (``K_c = [L, 0, L_i]``), (21)
    splits: ``x_r*⁺ = A_r x_r* + B_r s*`` is the reference generator, and ::

        z_e⁺ = (A_e − B̄_e K_e) z_e + B̄_e w + B_ε,e ε,     K_e = [L, L_i],
        A_e = [[A_r, 0], [C_t, I]],   B̄_e = [B_r; 0],   B_ε,e = [B_r⊥; 0] (or [I; 0]),
        C̃_e = [C_t, 0]   (y_t − y_t* = C_t e_t),

    with no ``s*`` term at all: the tracking error is not driven by the reference. (33') is
    solved on this loop (its ``ω_t`` block is empty).

    Returns
    -------
    LoopMatrices
        ``n_z = r + p_t``, ``B_s`` with no column, ``r`` and ``p_t`` as for (21).
    """
    r, m = B_r.shape
    p_t = C_t.shape[0]
    Z = np.zeros
    A_c = np.block([[A_r, Z((r, p_t))], [C_t, np.eye(p_t)]])
    B_bar = np.vstack([B_r, Z((p_t, m))])
    Be = _uncertainty_directions(B_r, uncertainty)
    B_eps = np.vstack([Be, Z((p_t, Be.shape[1]))])
    C_tilde = np.hstack([C_t, Z((p_t, p_t))])
    N = (int(q_d) + 1) * m
    B_D = Z((r + p_t, N))
    B_D[:r, :m] = B_r
    return LoopMatrices(A_c, B_bar, Z((r + p_t, 0)), B_eps, C_tilde, B_D, r, p_t)


def controller_lmi_matrix(loop: LoopMatrices, X_t: np.ndarray, K_c: np.ndarray, *,
                          alpha_c: float, beta_t: float, omega_t: float, gamma_t: float,
                          mu: float, rho_u: float = 0.0) -> Bounded:
    """The matrix of (33') (module docstring) from stored ``X_t`` and ``K_c``, ``Y = K_c X_t``.

    Returns
    -------
    Bounded, square of size ``2 n_z + m + m_s + n_ε + p_t (+ m)``
    """
    nz, m = loop.B_bar.shape
    ms, ne, pt = loop.B_s.shape[1], loop.B_eps.shape[1], loop.C_tilde.shape[0]
    X = Bounded.exact(X_t)
    Y = Bounded.exact(K_c) @ X
    AXBY = Bounded.exact(loop.A_c) @ X - Bounded.exact(loop.B_bar) @ Y
    lower = [[-(X * one_minus(alpha_c))],
             [None, Bounded.exact(-float(beta_t) * np.eye(m))],
             [None, None, Bounded.exact(-float(omega_t) * np.eye(ms))],
             [None, None, None, Bounded.exact(-float(gamma_t) * np.eye(ne))],
             [AXBY, loop.B_bar, loop.B_s, loop.B_eps, -X],
             [Bounded.exact(loop.C_tilde) @ X, None, None, None, None,
              Bounded.exact(-float(mu) * np.eye(pt))]]
    sizes = [nz, m, ms, ne, nz, pt]
    if rho_u > 0:
        lower.append([Y * float(rho_u), None, None, None, None, None,
                      Bounded.exact(-float(mu) * np.eye(m))])
        sizes.append(m)
    return bounded_block(lower, sizes)


def literal_lmi_matrix(loop: LoopMatrices, X_t: np.ndarray, K_c: np.ndarray, *,
                       alpha_c: float, beta_t: float, omega_t: float, gamma_t: float,
                       mu: float) -> Bounded:
    """The matrix of the paper's block-diagonal (33), from stored ``X_t`` and ``K_c``.

        [[ −(1−α_c) X_t , *                  , *     , *     , *    , *    ],
         [  0           , −β_t diag(X_1, I_N), *     , *     , *    , *    ],
         [  0           ,  0                 , −ω_t I, *     , *    , *    ],
         [  0           ,  0                 ,  0    , −γ_t I, *    , *    ],
         [ A_c X_t − B̄ Y, [B̄ Y_1, B_D]       ,  B_s  ,  B_ε  , −X_t , *    ],
         [ C̃ X_t        ,  0                 ,  0    ,  0    ,  0   , −μ I ]]       (33)

    with ``Y = K_c X_t`` and ``Y_1 = Y[:, :r] = L X_1`` for a block-diagonal ``X_t``.
    """
    nz, m = loop.B_bar.shape
    r, N = loop.r, loop.B_D.shape[1]
    ms, ne, pt = loop.B_s.shape[1], loop.B_eps.shape[1], loop.C_tilde.shape[0]
    X = Bounded.exact(X_t)
    Y = Bounded.exact(K_c) @ X
    Y1 = Bounded(Y.mid[:, :r], Y.rad[:, :r])
    X1 = Bounded(X.mid[:r, :r], X.rad[:r, :r])
    W = bounded_block([[X1 * float(beta_t)], [None, Bounded.exact(float(beta_t) * np.eye(N))]],
                      [r, N])
    BY1 = Bounded.exact(loop.B_bar) @ Y1
    Be = Bounded(np.hstack([BY1.mid, loop.B_D]), np.hstack([BY1.rad, np.zeros_like(loop.B_D)]))
    AXBY = Bounded.exact(loop.A_c) @ X - Bounded.exact(loop.B_bar) @ Y
    lower = [[-(X * one_minus(alpha_c))],
             [None, -W],
             [None, None, Bounded.exact(-float(omega_t) * np.eye(ms))],
             [None, None, None, Bounded.exact(-float(gamma_t) * np.eye(ne))],
             [AXBY, Be, loop.B_s, loop.B_eps, -X],
             [Bounded.exact(loop.C_tilde) @ X, None, None, None, None,
              Bounded.exact(-float(mu) * np.eye(pt))]]
    return bounded_block(lower, [nz, r + N, ms, ne, nz, pt])


def input_basis(B_r: np.ndarray) -> np.ndarray:
    """``R`` of the thin QR ``B_r = Q R``: ``u' = R u`` makes the input matrix orthonormal."""
    return np.linalg.qr(B_r)[1]


def controller_gain_bound_matrix(X_t: np.ndarray, K_c: np.ndarray, R: np.ndarray,
                                 kappa_c: float) -> Bounded:
    """The gain bound ``[[−κ_c X_t, (R Y)ᵀ], [R Y, −I]]``, ``Y = K_c X_t``, as a Bounded matrix.

    ``≺ 0`` means ``(R K_c)ᵀ(R K_c) ≺ κ_c X_t⁻¹``; with ``X_t ⪰ I``, ``‖B_r K_c‖₂ < √κ_c``.
    """
    X = Bounded.exact(X_t)
    RY = Bounded.exact(R) @ (Bounded.exact(K_c) @ X)
    m = K_c.shape[0]
    return bounded_block([[-(X * float(kappa_c))], [RY, Bounded.exact(-np.eye(m))]],
                         [X_t.shape[0], m])


def integrator_witness(loop: LoopMatrices, x_i: np.ndarray | None = None) -> np.ndarray:
    """A fixed ``v`` with ``vᵀ M v ≥ 0`` for the literal (33) at every block-diagonal ``X_t``.

    With ``z = (0, 0, x_i)`` and ``v = (z, 0, 0, 0, z, 0)`` in the block layout of
    :func:`literal_lmi_matrix`: ``X_t z = (0, 0, X_3 x_i)`` for a block-diagonal ``X_t``, the
    ``x_i`` block row of ``A_c`` is ``[C_t, C_t − C_t*, I]``, ``B̄ᵀ z = 0`` and ``C̃`` has no
    ``x_i`` column, so

        vᵀ M v = −(1 − α_c) zᵀX_t z + 2 zᵀ(A_c X_t − B̄ Y) z − zᵀ X_t z = α_c x_iᵀ X_3 x_i ≥ 0,

    whatever ``Y`` (``K_c``), ``β_t, γ_t, ω_t, μ``: (33) ``≺ 0`` can never hold (method.md §6).
    ``v v ᵀ`` is a Farkas certificate of infeasibility of (33) ``⪯ −δ I``.

    Parameters
    ----------
    loop : LoopMatrices
    x_i : (p_t,) float, optional
        Integrator state of the witness (default all ones).

    Returns
    -------
    (n_M,) float
    """
    nz = loop.A_c.shape[0]
    r, pt, N = loop.r, loop.p_t, loop.B_D.shape[1]
    ms, ne = loop.B_s.shape[1], loop.B_eps.shape[1]
    z = np.zeros(nz)
    z[2 * r:] = np.ones(pt) if x_i is None else x_i
    return np.concatenate([z, np.zeros(r + N + ms + ne), z, np.zeros(pt)])



def literal_witness_value(loop: LoopMatrices, X_t: np.ndarray, K_c: np.ndarray, *,
                          alpha_c: float, beta_t: float, omega_t: float, gamma_t: float,
                          mu: float) -> float:
    """``vᵀ M v`` of the literal (33) at the :func:`integrator_witness` ``v``.

    Equals ``α_c x_iᵀ X_3 x_i ≥ 0`` for every block-diagonal ``X_t ≻ 0`` and every ``K_c``.
    """
    M = literal_lmi_matrix(loop, X_t, K_c, alpha_c=alpha_c, beta_t=beta_t, omega_t=omega_t,
                           gamma_t=gamma_t, mu=mu).mid
    v = integrator_witness(loop)
    return float(v @ M @ v)
