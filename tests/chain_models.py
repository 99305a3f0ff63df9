"""A small test model shared by the LMI tests: a mass chain, balanced and ZOH-discretised."""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from softtrack_cli.reduction.types import ReducedModel

H = 0.04


def mass_chain(n_mass: int, inputs, meas, track, r: int, *, mass=0.05, k=200.0, zeta=0.05,
               h=H) -> ReducedModel:
    """Chain of masses fixed at one end; forces at ``inputs``, positions at ``meas``/``track``.

    Balanced truncation of the continuous model to order r, then exact ZOH at h.
    """
    n = n_mass
    K = 2 * k * np.eye(n) - k * np.eye(n, k=1) - k * np.eye(n, k=-1)
    K[-1, -1] = k                                          # free end
    M = mass * np.eye(n)
    w = np.sqrt(sla.eigh(K, M, eigvals_only=True))
    a_K = 2 * zeta / (w[0] + w[-1])
    D = a_K * w[0] * w[-1] * M + a_K * K                    # ζ at the first and last mode
    Mi = np.linalg.inv(M)
    Ac = np.block([[-Mi @ D, -Mi @ K], [np.eye(n), np.zeros((n, n))]])
    Bc = np.vstack([Mi[:, list(inputs)], np.zeros((n, len(inputs)))])

    def pos(idx):
        C = np.zeros((len(idx), 2 * n))
        C[np.arange(len(idx)), n + np.asarray(idx, int)] = 1.0
        return C

    Cm, Ct = pos(meas), pos(track)
    return balanced_zoh(Ac, Bc, Cm, Ct, r, h)


def balanced_zoh(Ac: np.ndarray, Bc: np.ndarray, Cm: np.ndarray, Ct: np.ndarray, r: int,
                 h: float = H) -> ReducedModel:
    """Square-root balanced truncation of a small stable continuous model (dense Gramians of
    the stacked outputs ``[C_m; C_t]``) to order r, then the exact ZOH discretisation at h."""
    Call = np.vstack([Cm, Ct])
    Wc = sla.solve_continuous_lyapunov(Ac, -Bc @ Bc.T)
    Wo = sla.solve_continuous_lyapunov(Ac.T, -Call.T @ Call)
    Lc = np.linalg.cholesky((Wc + Wc.T) / 2)
    Lo = np.linalg.cholesky((Wo + Wo.T) / 2)
    U, s, Vt = np.linalg.svd(Lo.T @ Lc)
    S = np.diag(s[:r] ** -0.5)
    V, W = Lc @ Vt[:r].T @ S, Lo @ U[:, :r] @ S
    Ar, Br = W.T @ Ac @ V, W.T @ Bc
    Z = sla.expm(np.block([[Ar, Br], [np.zeros((Br.shape[1], r + Br.shape[1]))]]) * h)
    return ReducedModel(A=Z[:r, :r], B=Z[:r, r:], C_m=Cm @ V, C_t=Ct @ V, V=V, W=W, h=h,
                        method="bt", design="zoh", A_cont=Ar, B_cont=Br,
                        info={"hankel_singular_values": s})
