"""The nonlinear (corotational) robot of a config, for the stages that run it (method.md §10).

One home for how a config's mesh, material and linear model become a
:class:`~softtrack_cli.fem.corotational.CorotationalBody` and a
:class:`~softtrack_cli.simulate.nonlinear_plant.CorotationalPlant`: stage ``assemble`` (the
tangent at the equilibrium), stage ``simulate`` (``simulate.nonlinear``: the plant, built once)
and the benchmark call these, and map the typed errors of the numerics to config keys;
whether the nonlinear plant covers the config is the preflight's
:func:`~softtrack_cli.preflight.not_covered`.
"""

from __future__ import annotations

from ..config import PipelineConfig
from ..errors import ConfigError
from ..fem.types import MechanicalModel
from ..preflight import not_covered

#: The name of the nonlinear plant (``simulate.nonlinear``; ``plant.kind`` of
#: :class:`~softtrack_cli.simulate.nonlinear_plant.CorotationalPlant`).
NONLINEAR = "corotational"


def covered(config: PipelineConfig, where: str) -> None:
    """Refuse, with the reason, a config whose robot the nonlinear plant does not cover.

    Raises
    ------
    ConfigError
        Located at ``where`` (the key that asked for the nonlinear plant), with
        :func:`~softtrack_cli.preflight.not_covered`'s reason.
    """
    reason = not_covered(config)
    if reason is not None:
        raise ConfigError(f"[{where}] {reason}")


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


def nonlinear_plant(config: PipelineConfig, mesh, mech: MechanicalModel, h: float, *, where: str, load=None,
                    force_basis=None, W=None):
    """The config's robot as the corotational plant, built once for every run of a stage.

    The same mesh, material, free DOFs, mass, Rayleigh coefficients, pretension, output rows,
    load matrix and force basis as the linear plant of ``mech``; ``plant.rho_inf`` of the
    config; ``simulate.nonlinear_substeps`` substeps (default
    :data:`~softtrack_cli.simulate.nonlinear_plant.DEFAULT_NONLINEAR_SUBSTEPS`). It starts at
    the equilibrium under the pretension and gravity, found by Newton from ``mech.equilibrium``.

    Parameters
    ----------
    config : PipelineConfig
    mesh : BodyMesh
    mech : MechanicalModel
    h : float, s
    where : str
        The key that asked for the plant (the located errors name it).
    load : (n, 3) sparse or None
    force_basis : (3, q) float or None
    W : (2n, r) float or None

    Returns
    -------
    CorotationalPlant

    Raises
    ------
    ConfigError
        The robot has no mesh (:func:`covered`).
    NumericalError
        No equilibrium under the pretension and gravity (exit 3), located at ``where``.
    """
    from ..errors import NumericalError
    from ..simulate.nonlinear_plant import CorotationalPlant

    covered(config, where)
    body = nonlinear_body(config, mesh, mech)
    try:
        return CorotationalPlant.build(body, mech, h, substeps=config.simulate.nonlinear_substeps,
                                       rho_inf=config.plant.rho_inf, load=load, force_basis=force_basis, W=W)
    except NumericalError as exc:
        raise NumericalError(f"[{where}] the nonlinear plant has no equilibrium under the pretension "
                             f"and gravity: {exc}") from None
