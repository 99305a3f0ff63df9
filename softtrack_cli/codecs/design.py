"""``observer.h5`` and ``controller.h5``: the designed gains, and the loop made of them
(docs/artifacts.md).

The stages store more than the gains (the LMI's variables, its checks, the solver's record);
these are the entries the loop is rebuilt from, which :func:`loop_from_artifacts` reads.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from . import entries
from .reduced import reduced_from_payload

OBSERVER_KEYS = ("A_o", "B_o", "C_o", "K_o", "q_d", "alpha_o", "gamma_o", "spectral_radius_physical")
CONTROLLER_KEYS = ("reference", "L", "L_star", "L_i", "feedforward", "alpha_c", "spectral_radius_physical")


def observer_gains_to_payload(gains) -> dict[str, Any]:
    """An :class:`~softtrack_cli.tune.evaluate.ObserverGains` as ``observer.h5`` entries (its
    spectral radius, of the physical loop, as ``spectral_radius_physical``)."""
    return {"A_o": gains.A_o, "B_o": gains.B_o, "C_o": gains.C_o, "K_o": gains.K_o, "q_d": int(gains.q_d),
            "alpha_o": float(gains.alpha_o), "gamma_o": float(gains.gamma_o),
            "spectral_radius_physical": gains.spectral_radius}


def observer_gains_from_payload(d: Mapping[str, Any]):
    """Inverse of :func:`observer_gains_to_payload`.

    Returns
    -------
    ObserverGains
    """
    from ..tune.evaluate import ObserverGains

    return ObserverGains(A_o=d["A_o"], B_o=d["B_o"], C_o=d["C_o"], K_o=d["K_o"], q_d=int(d["q_d"]),
                         alpha_o=float(d["alpha_o"]), gamma_o=float(d["gamma_o"]),
                         spectral_radius=float(d["spectral_radius_physical"]))


def controller_gains_to_payload(gains) -> dict[str, Any]:
    """A :class:`~softtrack_cli.tune.evaluate.ControllerGains` as ``controller.h5`` entries:
    the reference model under ``reference/``, no feedforward as an empty matrix."""
    return {"L": gains.L, "L_star": gains.L_star, "L_i": gains.L_i,
            "feedforward": gains.feedforward if gains.feedforward is not None else np.zeros((0, 0)),
            "alpha_c": float(gains.alpha_c), "spectral_radius_physical": gains.spectral_radius,
            "reference": {"A_s": gains.A_s, "B_s": gains.B_s, "C_s": gains.C_s, "kind": gains.kind}}


def controller_gains_from_payload(d: Mapping[str, Any]):
    """Inverse of :func:`controller_gains_to_payload`.

    Returns
    -------
    ControllerGains
    """
    from ..tune.evaluate import ControllerGains

    ref, ff = d["reference"], d["feedforward"]
    return ControllerGains(A_s=ref["A_s"], B_s=ref["B_s"], C_s=ref["C_s"], kind=str(ref["kind"]), L=d["L"],
                           L_star=d["L_star"], L_i=d["L_i"], feedforward=ff if np.size(ff) else None,
                           alpha_c=float(d["alpha_c"]), spectral_radius=float(d["spectral_radius_physical"]))


def loop_from_payloads(reduced, observer: Mapping[str, Any], controller: Mapping[str, Any]):
    """The designed loop around ``reduced`` from the observer's and the controller's entries
    (:func:`~softtrack_cli.tune.evaluate.loop_of` of the decoded gains: the same arrays).

    Returns
    -------
    LoopDesign
    """
    from ..tune.evaluate import loop_of

    return loop_of(reduced, observer_gains_from_payload(observer), controller_gains_from_payload(controller))


def loop_from_artifacts(reduce_art, observer_art, controller_art):
    """The designed loop from the ``reduce``, ``synth-observer`` and ``synth-controller``
    artifacts (what tune's confirmation, certify, simulate and export use).

    Returns
    -------
    LoopDesign
    """
    return loop_from_payloads(reduced_from_payload(reduce_art), entries(observer_art, OBSERVER_KEYS),
                              entries(controller_art, CONTROLLER_KEYS))
