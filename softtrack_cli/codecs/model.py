"""``model.h5``: the :class:`~.sampled.SampledModel` (docs/artifacts.md)."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import scipy.sparse as sp

from ..fem.types import MechanicalModel
from . import entries
from .sampled import SampledModel

#: The entries :func:`sampled_from_payload` reads (``equilibrium`` only when stored).
MODEL_KEYS = ("M", "K", "D", "H", "C_m", "C_t", "measured_names", "tracked_names", "cable_names", "free_dofs",
              "n_nodes", "pretension", "tension_min", "tension_max", "rayleigh_mass", "rayleigh_stiffness", "h",
              "scheme")
OPTIONAL_MODEL_KEYS = ("equilibrium",)


def sampled_to_payload(sampled: SampledModel, *, mass_kind: str) -> dict[str, Any]:
    """The model entries of ``model.h5``; ``mass_kind`` (``consistent`` or ``lumped``) is
    recorded beside them."""
    mech = sampled.mech
    return {
        "M": mech.M,
        "K": mech.K,
        "D": mech.D,
        "H": mech.H,
        "C_m": mech.C_m,
        "C_t": mech.C_t,
        "measured_names": list(mech.measured_names),
        "tracked_names": list(mech.tracked_names),
        "cable_names": list(mech.cable_names),
        "free_dofs": np.asarray(mech.free_dofs, dtype=np.int64),
        "n_nodes": int(mech.n_nodes),
        "pretension": mech.pretension,
        "tension_min": mech.tension_min,
        "tension_max": mech.tension_max,
        "rayleigh_mass": float(mech.rayleigh_mass),
        "rayleigh_stiffness": float(mech.rayleigh_stiffness),
        "h": float(sampled.h),
        "scheme": sampled.scheme,
        "mass_kind": mass_kind,
        **({} if mech.equilibrium is None else {"equilibrium": np.asarray(mech.equilibrium, dtype=float)}),
    }


def sampled_from_payload(d: Mapping[str, Any]) -> SampledModel:
    """Inverse of :func:`sampled_to_payload` (a payload, or the entries of :data:`MODEL_KEYS`)."""
    mech = MechanicalModel(
        M=sp.csr_matrix(d["M"]),
        K=sp.csr_matrix(d["K"]),
        D=sp.csr_matrix(d["D"]),
        H=sp.csr_matrix(d["H"]),
        C_m=sp.csr_matrix(d["C_m"]),
        C_t=sp.csr_matrix(d["C_t"]),
        measured_names=tuple(d["measured_names"]),
        tracked_names=tuple(d["tracked_names"]),
        cable_names=tuple(d["cable_names"]),
        free_dofs=np.asarray(d["free_dofs"]),
        n_nodes=int(d["n_nodes"]),
        pretension=np.asarray(d["pretension"], dtype=float),
        tension_min=np.asarray(d["tension_min"], dtype=float),
        tension_max=np.asarray(d["tension_max"], dtype=float),
        rayleigh_mass=float(d["rayleigh_mass"]),
        rayleigh_stiffness=float(d["rayleigh_stiffness"]),
        equilibrium=np.asarray(d["equilibrium"], dtype=float) if d.get("equilibrium") is not None else None,
    )
    return SampledModel(mech=mech, h=float(d["h"]), scheme=str(d["scheme"]))


def sampled_from_artifact(artifact) -> SampledModel:
    """The :class:`SampledModel` of an ``assemble`` artifact (only its model entries read)."""
    return sampled_from_payload(entries(artifact, MODEL_KEYS, OPTIONAL_MODEL_KEYS))
