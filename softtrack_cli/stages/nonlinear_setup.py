"""The nonlinear (corotational) robot of a config, for the stages that run it (method.md §10).

One home for how a config's mesh, material and linear model become a
:class:`~softtrack_cli.fem.corotational.CorotationalBody` and a
:class:`~softtrack_cli.simulate.nonlinear_plant.CorotationalPlant`: stage ``assemble`` (the
tangent at the equilibrium) and the benchmark call these, and map the typed errors of the
numerics to config keys.
"""

from __future__ import annotations

from ..config import PipelineConfig
from ..errors import ConfigError
from ..fem.types import MechanicalModel

#: The plant kinds a config may name (``bound.plant``, ``simulate.plants``).
NONLINEAR = "corotational"


def covered(config: PipelineConfig, where: str) -> None:
    """Refuse, with the reason, a config whose robot the nonlinear plant does not cover.

    The corotational plant needs the mesh (its elements, cables and markers): a model from
    matrix files has no geometry to rotate.

    Raises
    ------
    ConfigError
        Located at ``where`` (the key that asked for the nonlinear plant).
    """
    if config.assemble.source != "mesh":
        raise ConfigError(
            f"[{where}] the corotational plant needs the robot's mesh (its elements, cables and markers); "
            "assemble.source 'files' brings matrices only: use the accurate linear plant"
        )


def density(config: PipelineConfig, mesh) -> float:
    """The material's density, kg/m³ (from ``material.total_mass`` when it is given)."""
    from ..fem.mass import density_for_total_mass

    mat = config.material
    return mat.density if mat.total_mass is None else density_for_total_mass(mesh.nodes, mesh.tets, mat.total_mass)


def nonlinear_body(config: PipelineConfig, mesh, mech: MechanicalModel):
    """The corotational body of the config's robot, on the free DOFs of its linear model.

    Parameters
    ----------
    config : PipelineConfig
        ``material`` (E, ν, density), ``assemble.gravity``, ``assemble.element``.
    mesh : BodyMesh
    mech : MechanicalModel
        The linear model assembled from the same mesh and element.

    Returns
    -------
    CorotationalBody
    """
    from ..fem.corotational import CorotationalBody

    mat = config.material
    return CorotationalBody.from_mesh(mesh, mech.free_dofs, young_modulus=mat.young_modulus,
                                      poisson_ratio=mat.poisson_ratio, density=density(config, mesh),
                                      gravity=config.assemble.gravity, element=config.assemble.element)
