"""The reference model (9) of the tracking controller (method.md §6, §6b).

``x_r*⁺ = A_r* x_r* + B_r* s*``, ``y_r* = C_t* x_r*``, with as many states as the reduced
model. Three kinds:

- ``"model-following"`` (the default, method.md §6b): the design model itself, ``A_r* = A_r``,
  ``B_r* = B_r``, ``C_t* = C_t``, with ``s*`` the cable tensions (about ``λ0``) that make its
  tracked output the wanted trajectory (:mod:`~softtrack_cli.lmi.shaping`), applied as
  feedforward ``u_ff = s*``; the feedback acts on ``x̂_r − x_r*`` only (``L* = −L``), so the
  tracking error of the design model is not driven by the reference.
- ``"decoupled"`` (the authors' toolbox, ``buildReferenceModel.m``): one chain of ``k = r/p_t``
  first-order lags per tracked output, the outputs decoupled, unit DC gain. Its input ``s*`` is
  an output-space reference. Each chain is defined directly in discrete time,
  ``Π_l (1 − z_l)/(z − z_l)`` with ``z_l = e^{p_l h}`` (``discretisation="direct"``): no
  finite zeros, so the reference input that reproduces a trajectory exactly is bounded and
  needs ``k`` samples of preview. ``discretisation="zoh"`` (the default, the toolbox's) is the
  zero-order hold of the continuous chain, whose sampling zeros lie outside the unit circle
  (about −9.9 for ``k = 4``): its exact inverse diverges.
- ``"plant"``: ``A_r* = A_r``, ``B_r* = B_r``, ``C_t* = C_t``, with the paper's law (``L*``
  free, no feedforward); ``s*`` is an actuator-space reference.

Pole rule of ``"decoupled"`` (this module's exact rule). The continuous-time poles ``λ_i`` of
the reduced model are taken from ``A_cont`` when the model has it, else recovered from the
discrete ``A``: ``λ = log(z)/h`` for a zero-order-hold design model, ``λ = (1 − 1/z)/h`` for a
backward-Euler one (method.md §8). Their real parts are made distinct (conjugate pairs and
repeated values within a relative ``1e-9`` count once) and multiplied by 1.5. The chain uses
``k`` of them:

- ``pole_choice="slowest"`` (default): the ``k`` of smallest magnitude, so the reference is as
  fast as 1.5 × the plant's own slowest decay rates: well damped (real poles) without asking
  for an effort the plant's fast modes would need;
- ``pole_choice="fastest"``: the ``k`` of largest magnitude, which is what the toolbox's
  ascending ``unique`` of the (negative) real parts picks.

When fewer than ``k`` distinct real parts exist, the last one used is repeated (a repeated
real pole is a valid lag chain). Real parts ``≥ 0`` (an unstable or marginal reduced model)
are refused.

Realisation of one chain, poles ``p_1 … p_k`` (all < 0), input ``s``, output ``y``:
``ẋ_l = p_l x_l − p_l x_{l+1}`` for ``l < k``, ``ẋ_k = p_k x_k − p_k s``, ``y = x_1``: each lag has
unit DC gain (every state equals ``s`` in steady state), so the chain has unit DC gain and
well-scaled states. It has the transfer function ``Π_l (−p_l)/(σ − p_l)`` of the toolbox's
companion-like chain rescaled to unit DC gain. Directly in discrete time, with
``z_l = e^{p_l h}``: ``x_l⁺ = z_l x_l + (1 − z_l) x_{l+1}``, ``x_k⁺ = z_k x_k + (1 − z_k) s``, the
transfer function ``Π_l (1 − z_l)/(z − z_l)``: the same poles and DC gain as the zero-order
hold, without its sampling zeros.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import REFERENCE_POLE_FACTOR as POLE_FACTOR
from ..errors import DesignImpossibleError, InputError
from ..reduction.types import ReducedModel

#: Relative tolerance under which two real parts count as the same (conjugate pairs).
DISTINCT_RTOL = 1e-9
#: Reference model kinds (module docstring); the first is the default.
KINDS = ("model-following", "decoupled", "plant")
#: Discretisations of the decoupled chains (module docstring); the first is the default (the
#: toolbox's, so that the paper's law is reproduced as it was).
CHAIN_DISCRETISATIONS = ("zoh", "direct")


@dataclass(frozen=True)
class ReferenceModel:
    """A discrete reference model (9).

    Attributes
    ----------
    A_s : (r, r) float
        ``A_r*``.
    B_s : (r, m_s) float
        ``B_r*`` (``m_s = p_t`` for ``"decoupled"``, ``m`` for ``"plant"``).
    C_s : (p_t, r) float
        ``C_t*``.
    h : float, s
        Sampling step.
    kind : str
        One of :data:`KINDS`.
    poles_cont : (k,) float or None
        The continuous-time poles of each chain, 1/s (``"decoupled"`` only).
    discretisation : str or None
        ``"direct"`` or ``"zoh"`` for ``"decoupled"``, else None.
    """

    A_s: np.ndarray
    B_s: np.ndarray
    C_s: np.ndarray
    h: float
    kind: str
    poles_cont: np.ndarray | None = None
    discretisation: str | None = None

    @property
    def follows_model(self) -> bool:
        """The model-following law: feedforward ``s*``, feedback on ``x̂_r − x_r*``."""
        return self.kind == "model-following"

    @property
    def dc_gain(self) -> np.ndarray:
        """``C_s (I − A_s)⁻¹ B_s``, (p_t, m_s)."""
        r = self.A_s.shape[0]
        return self.C_s @ np.linalg.solve(np.eye(r) - self.A_s, self.B_s)


def continuous_poles(model: ReducedModel) -> np.ndarray:
    """Continuous-time poles of the reduced model, 1/s.

    From ``A_cont`` if present; else ``log(z)/h`` (``design="zoh"``) or ``(1 − 1/z)/h``
    (``design="backward-euler"``) of the eigenvalues ``z`` of ``A``. From a ZOH model the
    real parts are exact but a mode above the Nyquist frequency ``π/h`` comes back aliased in
    its imaginary part; the pole rule uses real parts only.
    """
    if model.A_cont is not None:
        return np.linalg.eigvals(np.asarray(model.A_cont, float))
    z = np.linalg.eigvals(np.asarray(model.A, float))
    if np.any(z == 0):
        raise DesignImpossibleError("the reduced model has a pole at z = 0: no continuous-time "
                                    "pole to build the reference model from")
    if model.design == "backward-euler":
        return (1.0 - 1.0 / z) / model.h
    return np.log(z.astype(complex)) / model.h


def zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation ``(e^{Ah}, ∫₀ʰ e^{Aτ} dτ B)``."""
    n, m = B.shape
    Z = sla.expm(np.block([[A, B], [np.zeros((m, n + m))]]) * h)
    return Z[:n, :n], Z[:n, n:]


def decoupled_reference(model: ReducedModel, p_t: int | None = None, *,
                        pole_choice: str = "slowest",
                        factor: float = POLE_FACTOR,
                        discretisation: str = CHAIN_DISCRETISATIONS[0]) -> ReferenceModel:
    """The ``"decoupled"`` reference model (module docstring for the exact pole rule).

    Parameters
    ----------
    model : ReducedModel
        Supplies r, h, the continuous-time poles and (by default) p_t = rows of ``C_t``.
    p_t : int, optional
        Number of tracked outputs.
    pole_choice : {"slowest", "fastest"}
    factor : float, > 0
        Multiplier of the real parts (1.5).
    discretisation : {"direct", "zoh"}
        The chains defined directly in discrete time (no finite zeros), or the zero-order
        hold of the continuous chains (the toolbox's).

    Returns
    -------
    ReferenceModel
        ``A_s`` block diagonal (one k×k chain per output), ``B_s`` (r, p_t), ``C_s``
        (p_t, r), unit DC gain ``C_s (I − A_s)⁻¹ B_s = I``.

    Raises
    ------
    DesignImpossibleError
        ``r`` not a multiple of ``p_t``, or no stable pole to take the rule from.
    """
    r = model.r
    p_t = int(model.C_t.shape[0] if p_t is None else p_t)
    if p_t <= 0:
        raise InputError(f"the decoupled reference model needs p_t ≥ 1 tracked outputs, got {p_t}")
    if r % p_t != 0:
        raise DesignImpossibleError(
            f"the decoupled reference model needs the reduced order r = {r} to be a multiple "
            f"of the number of tracked outputs p_t = {p_t} (one chain of r/p_t lags per "
            f"output); choose r in {{{', '.join(str(p_t * j) for j in range(1, 5))}, …}} or use "
            "the 'plant' reference model")
    if pole_choice not in ("slowest", "fastest"):
        raise InputError(f"pole_choice must be 'slowest' or 'fastest', got {pole_choice!r}")
    if discretisation not in CHAIN_DISCRETISATIONS:
        raise InputError(f"discretisation must be one of {CHAIN_DISCRETISATIONS}, got "
                         f"{discretisation!r}")
    k = r // p_t
    re = np.sort(np.real(continuous_poles(model)))
    if np.any(re >= 0):
        raise DesignImpossibleError(
            f"the reduced model has continuous-time poles with real part ≥ 0 "
            f"(max {re.max():.3g} 1/s): the decoupled reference model takes its poles from a "
            "stable model")
    distinct: list[float] = []
    for v in re[::-1]:                      # from the slowest (closest to 0) to the fastest
        if not distinct or abs(v - distinct[-1]) > DISTINCT_RTOL * abs(v):
            distinct.append(float(v))
    if pole_choice == "fastest":
        distinct = distinct[::-1]
    chosen = distinct[:k] + [distinct[min(k, len(distinct)) - 1]] * max(0, k - len(distinct))
    poles = factor * np.asarray(chosen)
    Ck = np.zeros((1, k))
    Ck[0, 0] = 1.0
    C_s = np.kron(np.eye(p_t), Ck)
    Bk = np.zeros((k, 1))
    if discretisation == "direct":
        zl = np.exp(poles * model.h)
        Ak = np.diag(zl) + np.diag(1.0 - zl[:-1], 1)
        Bk[-1, 0] = 1.0 - zl[-1]
        A_s, B_s = np.kron(np.eye(p_t), Ak), np.kron(np.eye(p_t), Bk)
    else:
        Ak = np.diag(poles) - np.diag(poles[:-1], 1)
        Bk[-1, 0] = -poles[-1]
        A_s, B_s = zoh(np.kron(np.eye(p_t), Ak), np.kron(np.eye(p_t), Bk), model.h)
    return ReferenceModel(A_s=A_s, B_s=B_s, C_s=C_s, h=float(model.h), kind="decoupled",
                          poles_cont=poles, discretisation=discretisation)


def plant_reference(model: ReducedModel, kind: str = "plant") -> ReferenceModel:
    """The design model as reference model: ``A_r* = A_r``, ``B_r* = B_r``, ``C_t* = C_t``.

    ``kind`` is ``"plant"`` (the paper's law around it) or ``"model-following"`` (module
    docstring).
    """
    if kind not in ("plant", "model-following"):
        raise InputError(f"plant_reference builds 'plant' or 'model-following', not {kind!r}")
    return ReferenceModel(A_s=np.array(model.A, float), B_s=np.array(model.B, float),
                          C_s=np.array(model.C_t, float), h=float(model.h), kind=kind)


def reference_model(model: ReducedModel, kind: str = KINDS[0], **kwargs) -> ReferenceModel:
    """Build the reference model (9) of the given kind (one of :data:`KINDS`)."""
    if kind == "decoupled":
        return decoupled_reference(model, **kwargs)
    if kind in ("plant", "model-following"):
        if kwargs:
            raise InputError(f"the {kind} reference model takes no options, got {sorted(kwargs)}")
        return plant_reference(model, kind)
    raise InputError(f"unknown reference model kind {kind!r}; use one of {KINDS}")
