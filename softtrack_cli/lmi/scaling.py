"""Output scaling for the LMI designs: FEM units give outputs of millimetres per newton.

A gain bound such as ``K̃ᵀP⁻¹K̃ ≺ κ I`` (method.md §5) is not unit-free: with outputs in
metres it forbids any observer fast enough to be useful. The designs are therefore solved
on outputs normalised by their own DC gain, and the gains are mapped back exactly:

- measured rows ``y'_m = S_m⁻¹ y_m``, ``S_m = diag(‖row_i of G_m(1)‖)``, so that
  ``K_o = K'_o S_m⁻¹`` (the LMI (29) is the same constraint in ``K̃ = K̃' S_m⁻¹``);
- tracked rows ``y'_t = S_t⁻¹ y_t``: the integrator state is ``x'_i = S_t⁻¹ x_i`` and the
  reference input ``s*' = S_t⁻¹ s*``, so ``L_i = L'_i S_t⁻¹``, ``B_s = B'_s S_t⁻¹``,
  ``C_s = S_t C'_s``, ``N_ff = N'_ff S_t⁻¹``; ``L`` and ``L*`` are unchanged.

Because ``S`` is computed from the model, a change of output units (metres to millimetres)
changes ``S`` by the same factor and leaves the physical gains unchanged. Inputs stay in
newtons (cable tensions of soft robots are O(1) N).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import REFERENCE_POLE_FACTOR
from ..reduction.types import ReducedModel

#: Rows whose DC gain is below this fraction of the largest row's are scaled like it
#: (a row the inputs barely move must not be blown up to O(1) noise).
ROW_FLOOR = 1e-6


@dataclass(frozen=True)
class OutputScaling:
    """Scales of the measured and tracked rows (output units per scaled unit).

    Attributes
    ----------
    measured : (p_m,) float
    tracked : (p_t,) float
    """

    measured: np.ndarray
    tracked: np.ndarray


def _row_scales(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    dc = C @ np.linalg.solve(np.eye(A.shape[0]) - A, B)
    norms = np.linalg.norm(dc, axis=1)
    floor = ROW_FLOOR * max(norms.max(), np.finfo(float).tiny)
    return np.maximum(norms, floor)


def output_scaling(model: ReducedModel) -> OutputScaling:
    """DC-gain row norms of the measured and tracked outputs."""
    return OutputScaling(
        measured=_row_scales(model.A, model.B, model.C_m),
        tracked=_row_scales(model.A, model.B, model.C_t),
    )


def scaled_model(model: ReducedModel, scaling: OutputScaling) -> ReducedModel:
    """The reduced model with outputs divided by their scales (states and inputs unchanged)."""
    return replace(
        model,
        C_m=model.C_m / scaling.measured[:, None],
        C_t=model.C_t / scaling.tracked[:, None],
    )


@dataclass(frozen=True)
class PhysicalObserver:
    """An observer designed on scaled outputs, mapped back to physical units.

    Attributes
    ----------
    design : ObserverDesign
        As solved (scaled outputs).
    K_o : (r+N, p_m) float
        Gain in physical output units, ``K'_o S_m⁻¹``.
    C_o : (p_m, r+N) float
        ``[C_m, 0]`` in physical units.
    check : LMICheck
        (29) re-assembled from ``P_o`` and the physical ``K_o``, ``C_o`` and proved again.
    spectral_radius : float
        ``ρ(A_o − K_o C_o)`` computed from the physical matrices.
    scaling : OutputScaling
    """

    design: object
    K_o: np.ndarray
    C_o: np.ndarray
    check: object
    spectral_radius: float
    scaling: OutputScaling


def design_observer_physical(model: ReducedModel, **options) -> PhysicalObserver:
    """:func:`~softtrack_cli.lmi.observer.design_observer` on DC-gain-scaled outputs,
    with the gain mapped back and (29) proved again in physical units.

    Raises
    ------
    NumericalError
        When (29) does not verify in physical units.
    """
    from ..errors import NumericalError
    from .observer import design_observer, observer_lmi_matrix
    from .verify import check_lmi

    scaling = output_scaling(model)
    design = design_observer(scaled_model(model, scaling), **options)
    K_o = design.K_o / scaling.measured[None, :]
    C_o = design.C_o * scaling.measured[:, None]
    check = check_lmi(
        "(29), physical units",
        observer_lmi_matrix(design.A_o, C_o, design.E, design.P_o, K_o, design.alpha_o, design.gamma_o),
        design.verify_margin_model,
    )
    if not check.passed:
        raise NumericalError(
            f"synth-observer: (29) does not verify in physical units (λ_max = "
            f"{check.eigenvalue.lambda_max:.3e}, required below −{design.verify_margin_model:.1e}); "
            "raise observer.margin"
        )
    rho = float(np.max(np.abs(np.linalg.eigvals(design.A_o - K_o @ C_o))))
    return PhysicalObserver(design, K_o, C_o, check, rho, scaling)


@dataclass(frozen=True)
class PhysicalController:
    """A controller designed on scaled tracked outputs, mapped back to physical units.

    Attributes
    ----------
    design : ControllerDesign
        As solved (scaled outputs).
    reference : ReferenceModel
        In physical units (``B_s = B'_s S_t⁻¹``, ``C_s = S_t C'_s`` for ``decoupled``).
    L, L_star : (m, r) float
    L_i : (m, p_t) float
        ``L'_i S_t⁻¹``.
    K_c : (m, 2r + p_t) float
        ``[L, L + L*, L_i]`` (``[L, 0, L_i]`` for the model-following law).
    feedforward : (m, m_s) float or None
    spectral_radius : float
        ``ρ(A_c − B̄K_c)`` of (21) built from the physical matrices (of the error loop
        ``(e_t, x_i)`` for the model-following law).
    scaling : OutputScaling
    """

    design: object
    reference: object
    L: np.ndarray
    L_star: np.ndarray
    L_i: np.ndarray
    K_c: np.ndarray
    feedforward: np.ndarray | None
    spectral_radius: float
    scaling: OutputScaling


def design_controller_physical(model: ReducedModel, *, reference: str = "model-following",
                               pole_choice: str = "slowest", pole_factor: float = REFERENCE_POLE_FACTOR,
                               chain: str = "zoh", **options) -> PhysicalController:
    """:func:`~softtrack_cli.lmi.controller.design_controller` on DC-gain-scaled tracked
    outputs, with the reference model and the gains mapped back (module docstring).

    ``reference`` is one of :data:`~softtrack_cli.lmi.reference.KINDS`; ``chain`` the
    discretisation of the decoupled chains. For ``"model-following"`` the reported spectral
    radius is that of the error loop ``(e_t, x_i)`` (the reference generator ``A_r`` is outside
    the feedback loop, method.md §6b); otherwise that of (21).
    """
    from .controller import design_controller
    from .reference import decoupled_reference, reference_model

    scaling = output_scaling(model)
    scaled = scaled_model(model, scaling)
    if reference == "decoupled":
        ref_s = decoupled_reference(scaled, pole_choice=pole_choice, factor=pole_factor,
                                    discretisation=chain)
    else:
        ref_s = reference_model(scaled, reference)
    design = design_controller(scaled, ref_s, **options)
    S_t = scaling.tracked
    L_i = design.L_i / S_t[None, :]
    if ref_s.kind in ("plant", "model-following"):
        ref = replace(ref_s, C_s=ref_s.C_s * S_t[:, None])
        ff = design.feedforward
    else:
        ref = replace(ref_s, B_s=ref_s.B_s / S_t[None, :], C_s=ref_s.C_s * S_t[:, None])
        ff = None if design.feedforward is None else design.feedforward / S_t[None, :]
    K_c = np.hstack([design.L, design.L + design.L_star, L_i])
    A_r, B_r, C_t = model.A, model.B, model.C_t
    r, p_t = A_r.shape[0], C_t.shape[0]
    if ref.follows_model:
        A_e = np.block([[A_r, np.zeros((r, p_t))], [C_t, np.eye(p_t)]])
        B_e = np.vstack([B_r, np.zeros((p_t, B_r.shape[1]))])
        rho = float(np.max(np.abs(np.linalg.eigvals(A_e - B_e @ np.hstack([design.L, L_i])))))
    else:
        A_c = np.block([
            [A_r, A_r - ref.A_s, np.zeros((r, p_t))],
            [np.zeros((r, r)), ref.A_s, np.zeros((r, p_t))],
            [C_t, C_t - ref.C_s, np.eye(p_t)],
        ])
        B_bar = np.vstack([B_r, np.zeros((r + p_t, B_r.shape[1]))])
        rho = float(np.max(np.abs(np.linalg.eigvals(A_c - B_bar @ K_c))))
    return PhysicalController(design, ref, design.L, design.L_star, L_i, K_c, ff, rho, scaling)
