"""A design checked on another model of the same robot (a refined mesh, another element or
material): the full-order closed loop's spectral radius on that model's exact sampled plant,
and the design's scenarios run on it.

The design (observer, reference model, gains) stays what it is; only the plant changes. The
other model's plant is the exact zero-order-hold modal plant
(:class:`~softtrack_cli.model.modal_plant.ModalPlant`): its closed loop is a small dense
matrix, so the spectral radius is every eigenvalue, not an iteration, and each scenario is a
small dense recursion (a 30 000-DOF model costs one Lanczos run). A model without Rayleigh
damping falls back to ARPACK on the generalised-α plant and to the stepped plant.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..lmi.loop import LoopDesign


@dataclass(frozen=True)
class ModelCheck:
    """The design on one model.

    Attributes
    ----------
    name : str
    n_dofs : int
    frequencies_hz : (k,) float
        The model's lowest natural frequencies (the modal plant's first ones).
    spectral_radius : float
        Of the full-order sampled-data loop on that model.
    method : str
        ``"modal"`` (exact, every eigenvalue) or ``"arpack"``.
    scenarios : dict
        Scenario name → ``{"tip_rms_error", "amplitude", "settling_time", "overshoot",
        "push_recovery_time", "max_abs_u", "finite"}``.
    info : dict
    """

    name: str
    n_dofs: int
    frequencies_hz: np.ndarray
    spectral_radius: float
    method: str
    scenarios: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    @property
    def stable(self) -> bool:
        """``spectral_radius < 1``."""
        return bool(self.spectral_radius < 1.0)


def match_names(design_names: dict[str, tuple], model_names: dict[str, tuple], model: str) -> None:
    """Refuse a model whose cables or outputs are not the design's, naming the differences.

    Parameters
    ----------
    design_names, model_names : dict with keys ``"cables"``, ``"measured"``, ``"tracked"``
    model : str
        The model's name, for the message.

    Raises
    ------
    InputError
    """
    problems = []
    for key in ("cables", "measured", "tracked"):
        a, b = tuple(design_names[key]), tuple(model_names[key])
        if a != b:
            missing = [n for n in a if n not in b]
            extra = [n for n in b if n not in a]
            what = []
            if missing:
                what.append(f"missing {missing}")
            if extra:
                what.append(f"not in the design {extra}")
            if not what:
                what.append(f"in another order {list(b)} (the design's: {list(a)})")
            problems.append(f"{key}: {', '.join(what)}")
    if problems:
        raise InputError(f"model {model!r} does not match the design: " + "; ".join(problems))


def check_on_model(design: LoopDesign, mech, h: float, scenarios, limits, *, name: str,
                   marker: str = "tip", method: str = "auto", substeps: int | None = None,
                   rho_inf: float | None = None) -> ModelCheck:
    """Check ``design`` on the model ``mech`` (module docstring).

    Parameters
    ----------
    design : LoopDesign
    mech : MechanicalModel
        Another model of the robot, with the design's cable and output names (checked by the
        caller with :func:`match_names`).
    h : float, s
        The design's period (the model is sampled at it).
    scenarios : list of ShapedScenario
        Run on the model with their shaped references (those that allow saturation are
        skipped: the beyond-workspace experiment is not a robustness figure).
    limits : ActuatorLimits
    name : str
    method : {"auto", "modal", "arpack"}
        ``auto``: modal when the model has Rayleigh damping.
    substeps, rho_inf
        Of the generalised-α plant when ``method`` falls back to ARPACK.

    Returns
    -------
    ModelCheck
    """
    from ..lmi.fullorder import full_order_spectral_radius, modal_spectral_radius
    from ..model.modal_plant import ModalPlant
    from ..model.loads import force_directions, point_load
    from .closed_loop import simulate_closed_loop
    from .loop_plants import FullOrderPlant
    from .metrics import scenario_metrics

    runs = [s for s in scenarios if s.covered]
    pushes = [s.scenario.push.force for s in runs if s.scenario.push is not None]
    basis = force_directions(pushes)
    load = point_load(mech, marker) if basis.shape[1] else None
    use_modal = method == "modal"
    if method == "auto":
        try:
            plant = ModalPlant.from_mechanical(mech, h, load=load, force_basis=basis if load is not None else None)
            use_modal = True
        except InputError:
            use_modal = False
    elif use_modal:
        plant = ModalPlant.from_mechanical(mech, h, load=load, force_basis=basis if load is not None else None)
    if use_modal:
        sc = modal_spectral_radius(design, plant)
        freqs = plant.frequencies_hz[:6]
    else:
        from ..model.plant import AccuratePlant

        robot = AccuratePlant.from_mechanical(mech, h, substeps=substeps, rho_inf=rho_inf)
        sc = full_order_spectral_radius(design, robot, mech.C_m, mech.C_t)
        plant = FullOrderPlant.accurate(mech, h, substeps=substeps, rho_inf=rho_inf, load=load,
                                        force_basis=basis if load is not None else None)
        freqs = np.array([])
    results = {}
    names = list(mech.tracked_names)
    feedforward = design.feedforward is not None
    try:
        for item in runs:
            s = item.scenario
            res = simulate_closed_loop(design, plant, item.s_star, limits, feedforward=feedforward,
                                       push=s.push)
            m = scenario_metrics(res, s.wanted, names, push=s.push, judged_from=s.start)
            tip = [a for a in m.axes if a.name.startswith(f"{marker}.")]
            settle = [a.settling_time for a in tip if a.settling_time is not None]
            over = [a.overshoot for a in tip if a.overshoot is not None]
            results[s.name] = {
                "tip_rms_error": m.tip_rms_error, "amplitude": s.amplitude,
                "settling_time": max(settle) if settle and s.push is None else None,
                "overshoot": max(over) if over and s.push is None else None,
                "push_recovery_time": None if m.push is None else m.push.recovery_time,
                "push_recovered": None if m.push is None else bool(m.push.recovered),
                "max_abs_u": m.max_abs_u, "finite": m.finite,
            }
    finally:
        close = getattr(plant, "close", None)
        if close is not None:
            close()
    return ModelCheck(name=name, n_dofs=int(mech.n), frequencies_hz=np.asarray(freqs, float),
                      spectral_radius=float(sc.spectral_radius), method="modal" if use_modal else "arpack",
                      scenarios=results,
                      info={"n_modes": int(plant.n_modes) if use_modal else None,
                            "residual": float(sc.residual)})
