"""``bound.h5``'s ``cable_impulse/*``: the accurate plant's
:class:`~softtrack_cli.model.plant.ImpulsePrefix` that ``simulate`` continues (docs/artifacts.md)."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

#: The group of ``bound.h5`` that holds it.
IMPULSE_GROUP = "cable_impulse"


def impulse_to_payload(prefix) -> dict[str, Any]:
    """An :class:`~softtrack_cli.model.plant.ImpulsePrefix` as artifact entries (its
    state as the vector ``(v, q, ã)``, (3n, m))."""
    return {"markov": prefix.markov, "energy": prefix.energy, "state": prefix.state.to_vector(),
            "substeps": int(prefix.substeps), "rho_inf": float(prefix.rho_inf)}


def impulse_from_payload(d: Mapping[str, Any]):
    """Inverse of :func:`impulse_to_payload`.

    Returns
    -------
    ImpulsePrefix
    """
    from ..model.plant import ImpulsePrefix, PlantState

    markov = np.asarray(d["markov"], float)
    state = np.asarray(d["state"], float)
    return ImpulsePrefix(markov=markov, energy=np.asarray(d["energy"], float),
                         state=PlantState.from_vector(np.asfortranarray(state), state.shape[0] // 3),
                         substeps=int(d["substeps"]), rho_inf=float(d["rho_inf"]))


def impulse_from_artifact(artifact):
    """The cable columns' impulse response a ``bound`` artifact stores, or None (method
    ``direct``, or the design model as the plant).

    Returns
    -------
    ImpulsePrefix or None
    """
    if IMPULSE_GROUP not in artifact.keys():
        return None
    return impulse_from_payload(artifact.read(IMPULSE_GROUP))
