"""The controller bundle of a design: what the runtime needs beyond the gains (docs/runtime.md).

From the designed loop and the assembled model this module computes

- the terms of the on-line exact inverse (S1) of the reference model, ``M⁻¹`` and
  ``C_s A_s^κ`` with the preview ``κ`` (:func:`shaping_terms`), exactly as
  :func:`~softtrack_cli.lmi.shaping.exact_inverse` forms them, so that the runtime's on-line
  ``s*`` is the offline one bit for bit;
- the outputs at the operating point ``λ0``: the linear model's static equilibrium
  ``K q0 = Hᵀ λ0`` (one sparse Cholesky of ``K``), ``y0 = C q0`` (:func:`operating_point`);
- the map ``T`` with ``C_t = T C_m`` when every tracked row is a combination of the measured
  rows (:func:`tracked_from_measured`);
- the names, units and meaning of every signal (:func:`signal_sets`).

Pure numerics: no file is read or written here.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import DesignImpossibleError
from ..runtime import ControllerBundle, SignalSet

#: Relative residual under which the tracked rows count as combinations of the measured rows
#: (``C_t = T C_m``): rounding of the normal equations is ~1e-15, a row that is not a
#: combination misses by O(1).
TRACKED_FROM_MEASURED_RTOL = 1e-9


def shaping_terms(design: Any, kind: str, shaping_enabled: bool) -> dict[str, Any]:
    """How ``s*`` is formed on line, with the terms of (S1).

    Parameters
    ----------
    design : LoopDesign
    kind : {"model-following", "decoupled", "plant"}
        The reference kind (:func:`~softtrack_cli.simulate.scenarios.reference_kind`).
    shaping_enabled : bool
        ``simulate.shaping.enabled`` (the decoupled reference is shaped only then; the
        model-following law always is).

    Returns
    -------
    dict
        ``shaping`` (one of :data:`~softtrack_cli.runtime.SHAPING_MODES`), ``preview``,
        ``M_inv`` and ``CA_kappa`` (None unless ``"exact-inverse"``), and ``why`` (for an
        offline-only design, the reason).
    """
    from ..lmi.shaping import inverse_system

    if kind == "model-following" or (kind == "decoupled" and shaping_enabled):
        A, B, C = (np.asarray(a, float) for a in (design.A_s, design.B_s, design.C_s))
        try:
            inv = inverse_system(A, B, C)
        except DesignImpossibleError as exc:
            return {"shaping": "offline", "preview": 0, "M_inv": None, "CA_kappa": None, "why": str(exc)}
        if not inv.bounded:
            return {"shaping": "offline", "preview": 0, "M_inv": None, "CA_kappa": None,
                    "why": f"the reference model's exact inverse is unbounded (a transmission zero at "
                           f"|z| = {inv.zero_radius:.4f}): shaped by least squares, offline"}
        # the same expressions as shaping.exact_inverse: the on-line s* is the offline one
        CAk = C @ np.linalg.matrix_power(A, inv.kappa)
        return {"shaping": "exact-inverse", "preview": int(inv.kappa), "M_inv": inv.D, "CA_kappa": CAk,
                "why": None}
    if kind == "decoupled":
        return {"shaping": "wanted-as-reference", "preview": 0, "M_inv": None, "CA_kappa": None, "why": None}
    return {"shaping": "offline", "preview": 0, "M_inv": None, "CA_kappa": None,
            "why": "the plant reference's s* is the bounded static inverse within the tension limits: offline"}


def operating_point(mech: Any, backend: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """The measured and tracked outputs at the operating point, ``C_m q0`` and ``C_t q0``.

    ``K q0 = Hᵀ λ0``: the linear model's static equilibrium under the pretension (method.md §2
    linearises there; the model has no gravity, so a robot under gravity reads other values:
    the runtime takes them instead, ``Controller(..., measured_offset=...)``).

    Parameters
    ----------
    mech : MechanicalModel
    backend : str
        Factorisation backend (:func:`~softtrack_cli.linsolve.factorize`).

    Returns
    -------
    (p_m,), (p_t,) float, m
    """
    lam0 = np.asarray(mech.pretension, float)
    if not np.any(lam0):
        return np.zeros(mech.C_m.shape[0]), np.zeros(mech.C_t.shape[0])
    from ..linsolve import factorize

    fac = factorize(sp.csc_matrix(mech.K), spd=True, backend=backend)
    q0 = np.asarray(fac.solve(sp.csr_matrix(mech.H).T @ lam0)).reshape(-1)
    return np.asarray(mech.C_m @ q0).reshape(-1), np.asarray(mech.C_t @ q0).reshape(-1)


def tracked_from_measured(mech: Any, rtol: float = TRACKED_FROM_MEASURED_RTOL) -> np.ndarray | None:
    """``T`` (p_t, p_m) with ``C_t = T C_m``, or None when a tracked row is not a combination
    of the measured rows.

    A tracked row that is a measured row (same name) gets the unit row exactly; the others
    (cable combinations) are solved from the normal equations of the sparse rows.
    """
    Cm, Ct = sp.csr_matrix(mech.C_m), sp.csr_matrix(mech.C_t)
    measured, tracked = list(mech.measured_names), list(mech.tracked_names)
    T = np.zeros((Ct.shape[0], Cm.shape[0]))
    G = (Cm @ Cm.T).toarray()
    for i, name in enumerate(tracked):
        row = Ct.getrow(i)
        if name in measured and (row != Cm.getrow(measured.index(name))).nnz == 0:
            T[i, measured.index(name)] = 1.0
            continue
        coef = np.linalg.lstsq(G, (Cm @ row.T).toarray().ravel(), rcond=None)[0]
        resid = row - sp.csr_matrix(coef) @ Cm
        scale = max(abs(row).max(), np.finfo(float).tiny)
        if resid.nnz and abs(resid).max() > rtol * scale:
            return None
        T[i] = coef
    return T


def _meaning(name: str, cables: tuple[str, ...], role: str) -> str:
    marker, dot, axis = name.rpartition(".")
    if dot and axis in ("x", "y", "z"):
        return f"marker {marker}, {axis} coordinate"
    if name in cables:
        return f"shortening of cable {name} (initial length − length: SoftRobots CableConstraint displacement)"
    return f"a combination of the cable shortenings ({role})"


def signal_sets(mech: Any, reference_kind: str, offsets: tuple[np.ndarray, np.ndarray]) -> dict[str, SignalSet]:
    """Names, SI units, meaning and offsets of the measured, tracked, cable and ``s*`` signals."""
    cables = tuple(mech.cable_names)
    measured = SignalSet(mech.measured_names, ("m",) * len(mech.measured_names),
                         tuple(_meaning(n, cables, "measured") for n in mech.measured_names), offsets[0])
    tracked = SignalSet(mech.tracked_names, ("m",) * len(mech.tracked_names),
                        tuple(_meaning(n, cables, "tracked at 0 unless a trajectory says otherwise")
                              for n in mech.tracked_names), offsets[1])
    tensions = SignalSet(cables, ("N",) * len(cables),
                         tuple(f"tension of cable {c} (it only pulls)" for c in cables))
    if reference_kind == "decoupled":
        ref = SignalSet(tuple(f"{n}*" for n in mech.tracked_names), ("m",) * len(mech.tracked_names),
                        tuple(f"reference input of the lag chain of {n}" for n in mech.tracked_names))
    else:
        ref = SignalSet(tuple(f"{c}*" for c in cables), ("N",) * len(cables),
                        tuple(f"feedforward tension of cable {c} about its pretension" for c in cables))
    return {"measured": measured, "tracked": tracked, "cables": tensions, "reference_input": ref}


def build_bundle(design: Any, mech: Any, limits: Any, *, feedforward: bool | None, anti_windup: str,
                 back_calculation_gain: float, shaping_enabled: bool, certified: bool | None,
                 verdict: str, provenance: dict[str, str], softtrack_version: str,
                 backend: str = "auto") -> tuple[ControllerBundle, dict[str, Any]]:
    """The :class:`~softtrack_cli.runtime.ControllerBundle` of a design, and notes about it.

    Parameters
    ----------
    design : LoopDesign
    mech : MechanicalModel
        Names, outputs and cables of the assembled model.
    limits : ActuatorLimits
    feedforward, anti_windup, back_calculation_gain, shaping_enabled
        As stage ``simulate`` runs the loop (``simulate`` config section).
    certified, verdict
        The certificate's ``certified_for_robot`` and level.
    provenance : dict
        Content hashes of the artifacts it comes from.
    softtrack_version : str
    backend : str
        Factorisation backend for the operating point.

    Returns
    -------
    bundle : ControllerBundle
    notes : dict
        ``shaping_why`` (why ``s*`` is offline only, or None), ``tracked_map`` (bool).
    """
    from ..simulate.scenarios import reference_kind

    kind = reference_kind(design)
    terms = shaping_terms(design, kind, shaping_enabled)
    offsets = operating_point(mech, backend)
    T = tracked_from_measured(mech)
    bundle = ControllerBundle.from_loop(
        design, limits, feedforward=feedforward, anti_windup=anti_windup,
        back_calculation_gain=back_calculation_gain, shaping=terms["shaping"], preview=terms["preview"],
        M_inv=terms["M_inv"], CA_kappa=terms["CA_kappa"], tracked_from_measured=T,
        certified=certified, verdict=verdict, provenance=provenance, softtrack_version=softtrack_version,
        **signal_sets(mech, kind, offsets))
    return bundle, {"shaping_why": terms["why"], "tracked_map": T is not None}
