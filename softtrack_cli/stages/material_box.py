"""The vertex models of ``material.uncertainty`` for stages ``bound`` and ``certify``.

Each vertex of the box (softtrack_cli/model/uncertainty.py) is this config with its material
parameters scaled by ``1 ± δ``; it is meshed and assembled into ``<out>/models/<vertex name>``
by the ordinary stages, as ``certify.other_models`` are (stages/other_models.py), and reused
while up to date. A vertex model must have the nominal model's degrees of freedom and outputs
(the same mesh): the nominal reduced model projects its states.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..config import PipelineConfig
from ..model.uncertainty import MaterialBox, Vertex
from . import config_error

#: The config key of the box, for located messages.
KEY = "material -> uncertainty"


def material_box(config: PipelineConfig) -> MaterialBox | None:
    """The config's box, or None when the material is certain.

    Raises
    ------
    ConfigError
        A box on a model read from files (its material is not this config's).
    """
    spec = config.material.uncertainty
    if spec is None:
        return None
    if config.assemble.source == "files":
        raise config_error(KEY, "needs a model assembled from a mesh (assemble.source: mesh): the material of a "
                                "model read from files is not this config's to vary")
    try:
        return MaterialBox.from_bounds(spec.bounds())
    except ValueError as exc:
        raise config_error(KEY, str(exc)) from None


def vertex_overrides(config: PipelineConfig, vertex: Vertex) -> dict[str, Any]:
    """The ``material`` section of ``vertex``: E, the damping and the density scaled by its
    factors (the damping ratio, or both Rayleigh coefficients when they are given; the
    density, or the total mass when it is given), the box itself removed."""
    mat = config.material
    over: dict[str, Any] = {"uncertainty": None}
    if vertex.factor("young_modulus") != 1.0:
        over["young_modulus"] = mat.young_modulus * vertex.factor("young_modulus")
    f = vertex.factor("damping_ratio")
    if f != 1.0:
        if mat.uses_coefficients:
            over["rayleigh_mass"] = mat.rayleigh_mass * f
            over["rayleigh_stiffness"] = mat.rayleigh_stiffness * f
        else:
            over["damping_ratio"] = mat.damping_ratio * f
    f = vertex.factor("density")
    if f != 1.0:
        if mat.total_mass is not None:
            over["total_mass"] = mat.total_mass * f
        else:
            over["density"] = mat.density * f
    return {"material": over}


def vertex_models(config: PipelineConfig, base_dir: Path, out_dir: Path, reporter, nominal) -> list[dict]:
    """Each vertex's model, built or reused: ``{"vertex", "sampled", "content_hash"}`` (``sampled``:
    its :class:`~softtrack_cli.codecs.sampled.SampledModel`).

    Parameters
    ----------
    nominal : MechanicalModel
        The design's model: every vertex must have its DOFs, cables and outputs.

    Raises
    ------
    ConfigError
        A vertex whose material is invalid (a damping ratio pushed to 1), or whose model does
        not have the nominal model's DOFs and outputs.
    """
    from ..artifacts import open_artifact
    from ..ui import Reporter
    from . import run_stage_for
    from ..codecs.model import sampled_from_artifact
    from .other_models import derived_config

    box = material_box(config)
    if box is None:
        return []
    quiet = Reporter(quiet=True)
    out = []
    for vertex in box.vertices:
        where = f"{KEY} (vertex {vertex.name})"
        cfg = derived_config(config, vertex_overrides(config, vertex), where)
        target = out_dir / "models" / vertex.name
        reporter.info(f"material box: vertex {vertex.name} ({vertex.label}): mesh and assemble into {target}")
        run_stage_for("mesh", cfg, base_dir, target, reporter=quiet)
        art = open_artifact(run_stage_for("assemble", cfg, base_dir, target, reporter=quiet), "assemble")
        sampled = sampled_from_artifact(art)
        _same_dofs(nominal, sampled.mech, where)
        out.append({"vertex": vertex, "sampled": sampled, "content_hash": art.content_hash})
    return out


def _same_dofs(nominal, mech, where: str) -> None:
    """Refuse a vertex model that the nominal reduced model cannot project."""
    n0, n1 = nominal.K.shape[0], mech.K.shape[0]
    if n1 != n0:
        raise config_error(where, f"the vertex model has {n1} DOFs, the nominal model {n0}: a vertex must be the "
                                  "nominal mesh with another material")
    if not (nominal.free_dofs.shape == mech.free_dofs.shape and (nominal.free_dofs == mech.free_dofs).all()):
        raise config_error(where, "the vertex model's free DOFs differ from the nominal model's: not the same mesh "
                                  "and supports")
    for what in ("cable_names", "measured_names", "tracked_names"):
        if tuple(getattr(mech, what)) != tuple(getattr(nominal, what)):
            raise config_error(where, f"the vertex model's {what.replace('_', ' ')} differ from the nominal model's")
    for what in ("C_m", "C_t", "H"):
        if getattr(mech, what).shape != getattr(nominal, what).shape:
            raise config_error(where, f"the vertex model's {what} is {getattr(mech, what).shape}, the nominal "
                                      f"model's {getattr(nominal, what).shape}: not the same mesh and DOFs")
