"""The designed loop as plain matrices: what ``certify`` and ``simulate`` need (method.md §5–§7).

A :class:`LoopDesign` is rebuilt from the stored artifacts (reduced model, observer gain,
reference model, controller gains) without any solver object, so every later check uses
exactly what was stored.

Signals, with ``r`` reduced states, ``m`` cables, ``p_m`` measured and ``p_t`` tracked rows,
``N = (q_d + 1) m`` disturbance states:

- observer (11): ``ξ⁺ = A_o ξ + B_o u + K_o (y_m − C_o ξ)``, ``ξ = (x̂_r, D̂_u)`` ∈ R^{r+N};
- reference model (9): ``x_r*⁺ = A_s x_r* + B_s s*``, ``y_t* = C_s x_r*``;
- integrator (20): ``x_i⁺ = x_i + (y_t − y_t*)``;
- control law (15), (20): ``u = −L* x_r* − L x̂_r − d̂_u − L_i x_i (+ N_ff s*)``,
  where ``d̂_u`` is the first ``m`` entries of ``D̂_u``.

The model-following law (method.md §6b) is the same equations with the design model as
reference model (``A_s = A_r``, ``B_s = B_r``, ``C_s = C_t``), ``L* = −L`` and ``N_ff = I``:
``u = s* − L (x̂_r − x_r*) − d̂_u − L_i x_i``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..reduction.types import ReducedModel


@dataclass(frozen=True)
class LoopDesign:
    """Observer, reference model and controller gains around one reduced model.

    Attributes
    ----------
    reduced : ReducedModel
    A_o : (r+N, r+N) float
        Extended observer model (12).
    B_o : (r+N, m) float
        ``[B_r; 0]``.
    C_o : (p_m, r+N) float
        ``[C_m, 0]``.
    K_o : (r+N, p_m) float
        Observer gain.
    q_d : int
        Disturbance model order.
    A_s, B_s, C_s : (r, r), (r, p_t), (p_t, r) float
        Reference model (9) (``B_s`` has one column per entry of ``s*``).
    L : (m, r) float
        Gain on ``x̂_r``.
    L_star : (m, r) float
        Gain on ``x_r*``.
    L_i : (m, p_t) float
        Gain on the integrator state.
    feedforward : (m, p_t) float or None
        ``N_ff`` with ``u_ff = N_ff s*`` (off when None).
    alpha_o, alpha_c : float
        Decay rates the designs were made for.
    reference_kind : str
        ``"model-following"``, ``"decoupled"`` or ``"plant"``
        (:data:`~softtrack_cli.lmi.reference.KINDS`).
    """

    reduced: ReducedModel
    A_o: np.ndarray
    B_o: np.ndarray
    C_o: np.ndarray
    K_o: np.ndarray
    q_d: int
    A_s: np.ndarray
    B_s: np.ndarray
    C_s: np.ndarray
    L: np.ndarray
    L_star: np.ndarray
    L_i: np.ndarray
    feedforward: np.ndarray | None
    alpha_o: float
    alpha_c: float
    reference_kind: str = "decoupled"

    @property
    def follows_model(self) -> bool:
        """The model-following law: its reference generator ``x_r*`` is outside the feedback
        loop (driven by ``s*`` only), so the homogeneous loop has no ``x_r*`` state."""
        return self.reference_kind == "model-following"

    @property
    def r(self) -> int:
        """Reduced order."""
        return self.reduced.r

    @property
    def m(self) -> int:
        """Inputs (cables)."""
        return self.reduced.m

    @property
    def n_observer(self) -> int:
        """Observer states ``r + N``."""
        return self.A_o.shape[0]

    @property
    def p_t(self) -> int:
        """Tracked outputs."""
        return self.L_i.shape[1]


def loop_design(model, observer, controller, reference) -> LoopDesign:
    """Assemble a :class:`LoopDesign` from the designs of stages ``synth-observer`` and
    ``synth-controller``.

    Parameters
    ----------
    model : ReducedModel
    observer : ObserverDesign
    controller : ControllerDesign
    reference : ReferenceModel

    Returns
    -------
    LoopDesign
    """
    return LoopDesign(
        reduced=model, A_o=observer.A_o, B_o=observer.B_o, C_o=observer.C_o, K_o=observer.K_o,
        q_d=observer.q_d, A_s=reference.A_s, B_s=reference.B_s, C_s=reference.C_s,
        L=controller.L, L_star=controller.L_star, L_i=controller.L_i,
        feedforward=controller.feedforward, alpha_o=observer.alpha_o,
        alpha_c=controller.alpha_c, reference_kind=reference.kind)
