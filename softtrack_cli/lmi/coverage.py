"""What the certificate covers: the verdict's words, with the plant η came from (method.md §7, §10).

Stage ``certify`` combines the ISS certificate (35) and the full-order spectral radii into a
:class:`~softtrack_cli.lmi.certificate.Verdict`. Which robot that verdict speaks for depends on
where stage ``bound`` measured η:

- ``"nonlinear"`` (the corotational plant): ``‖ε‖ ≤ η`` was measured on the nonlinear robot's
  trajectories, so a verdict at level ``"robot"`` (the manifold (41') inside the workspace level
  ``c``, and the sampled-data loop stable on the accurate linear plant, the robot's
  linearisation at its equilibrium, and on the other models) covers the nonlinear robot
  within the level ``c``: "CERTIFIED for the nonlinear robot within level c";
- ``"accurate"``: the linear robot: "CERTIFIED for the robot";
- ``"design"``: the design model only (the verdict is then never at level ``"robot"``).

Any other verdict keeps its own wording, "NOT certified for the robot (level: …)", with the
plant η came from named.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from .certificate import Verdict

#: The plants stage ``bound`` measures η on (``bound.plant``) and how the verdict names them.
ETA_PLANTS = {"accurate": "the accurate linear plant", "nonlinear": "the nonlinear (corotational) robot",
              "design": "the backward-Euler design model"}

#: The plants whose η covers the robot (``eta_on_accurate_plant`` of
#: :func:`~softtrack_cli.lmi.certificate.verdict`).
ROBOT_ETA_PLANTS = ("accurate", "nonlinear")

__all__ = ["Coverage", "coverage", "ETA_PLANTS", "ROBOT_ETA_PLANTS"]


@dataclass(frozen=True)
class Coverage:
    """The verdict with what it covers.

    Attributes
    ----------
    nonlinear_robot : bool
        Certified for the nonlinear robot within the level ``c`` (module notes).
    eta_plant : str
        ``bound.plant``: ``"accurate"``, ``"nonlinear"`` or ``"design"``.
    statement : str
        The verdict's line, e.g. ``"CERTIFIED for the nonlinear robot within level c = 0.0612
        (…)"``.
    """

    nonlinear_robot: bool
    eta_plant: str
    statement: str


def coverage(decision: Verdict, eta_plant: str, workspace_level: float,
             accurate_radius: float | None, other_models: Sequence[str] = (),
             material_box: str | None = None) -> Coverage:
    """The words of the verdict, from the plant η came from (module notes).

    Parameters
    ----------
    decision : Verdict
        From :func:`~softtrack_cli.lmi.certificate.verdict`, called with
        ``eta_on_accurate_plant = eta_plant in ROBOT_ETA_PLANTS``.
    eta_plant : {"accurate", "nonlinear", "design"}
    workspace_level : float
        ``c`` of stage ``bound``.
    accurate_radius : float or None
        The loop's full-order spectral radius on the accurate linear plant.
    other_models : sequence of str
        The other models of the robot the loop was checked on.
    material_box : str or None
        The material box the loop holds at every vertex of (e.g. ``"E ±5 %, ζ ±20 % (4
        vertices)"``), named in a certified verdict; None without one or when a vertex fails
        (the verdict is then not at the robot's level).

    Returns
    -------
    Coverage

    Raises
    ------
    ValueError
        An unknown ``eta_plant``.
    """
    if eta_plant not in ETA_PLANTS:
        raise ValueError(f"eta_plant must be one of {sorted(ETA_PLANTS)}, got {eta_plant!r}")
    where = ETA_PLANTS[eta_plant]
    on = "".join(f", {name}" for name in other_models)
    box = f" and the material box {material_box}" if material_box else ""
    if decision.certified_for_robot and eta_plant == "nonlinear":
        return Coverage(True, eta_plant, (
            f"CERTIFIED for the nonlinear robot{box} within level c = {workspace_level:.4g} (η measured on {where}; "
            f"the loop's spectral radius {accurate_radius:.5f} < 1 on the accurate linear plant, the robot's "
            f"linearisation at its equilibrium{on})"))
    if decision.certified_for_robot:
        return Coverage(False, eta_plant, f"CERTIFIED for the robot{box} (accurate full-order plant{on}; η measured on {where})")
    return Coverage(False, eta_plant, f"NOT certified for the robot (level: {decision.level}; η measured on {where})")
