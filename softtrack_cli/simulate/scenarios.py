"""Experiments of the paper's Section VI-G on the full-order plant (method.md §8).

A :class:`Scenario` is a wanted trajectory of the tracked outputs, sampled every ``h``,
plus an optional push. Builders:

- :func:`point_to_point`: through a list of tip targets, each held (Fig. 7, 8);
- :func:`push_on_target`: reach a target, then a force on the tip region for a while, once
  on target (Fig. 7: the tip moved about 1 cm);
- :func:`sinusoid`: one tip axis follows ``a sin(2π f t)``, the other tip axes stay 0
  (Fig. 9: along x with y = 0);
- :func:`beyond_workspace`: a target a factor beyond the linear static workspace along a
  direction (Fig. 10–11);
- :func:`trajectory_scenario`: any path of :mod:`~softtrack_cli.simulate.trajectories` (a
  circle, a figure-8, a sine, waypoints, a file's series) placed on chosen tracked outputs,
  after a rest lead and a C² lead-in from rest;
- the open-loop baseline (Fig. 5–6): :func:`open_loop_inputs` gives tensions from the static
  inverse of the full model ``G = C_t K⁻¹ Hᵀ`` (:func:`static_gain`), by bounded least squares
  within the tension limits, applied without feedback.

Tracked outputs that are not tip coordinates (the cable saddle combination) have the wanted
value 0. The reference input ``s*`` of (9) (:func:`reference_input`): shaped exactly
(:mod:`~softtrack_cli.lmi.shaping`) so that the reference model's output is the wanted
trajectory, for the ``model-following`` reference model (``s*`` the feedforward tensions,
internal rows free within the tension limits) and for the ``decoupled`` chains defined in
discrete time; unshaped for the paper's variants (``shaping=False``, or the zero-order-hold
chains, whose exact inverse diverges): ``s*`` is then the wanted output itself (decoupled) or
the bounded least-squares inverse of the DC gain ``C_t*(I − A_r*)⁻¹B_r*`` within the tension
limits (plant).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import scipy.sparse as sp

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import BEYOND_FACTOR, PUSH_AFTER, PUSH_SETTLE, SCENARIO_LEAD
from ..errors import InputError
from ..fem.types import MechanicalModel
from ..lmi.loop import LoopDesign
from ..model.loads import Push, first_load_period
from .closed_loop import ActuatorLimits, ClosedLoopResult, simulate_closed_loop, simulate_open_loop

#: Scenario kinds.
KINDS = ("point-to-point", "push", "sinusoid", "beyond-workspace", "trajectory")

#: A reference model counts as ``decoupled`` when its DC gain is the identity to this
#: (relative) tolerance: it is exact up to the rounding of the ZOH discretisation.
UNIT_DC_GAIN_TOL = 1e-8

#: Tolerance of the bounded least-squares inverse (scipy ``lsq_linear``): far below the
#: 0.1 mm the tracking is judged at, relative to the gains (m/N).
LSQ_TOL = 1e-12


@dataclass(frozen=True)
class Scenario:
    """A wanted trajectory of the tracked outputs and an optional push.

    Attributes
    ----------
    name : str
    kind : str
        One of :data:`KINDS`.
    wanted : (T+1, p_t) float
        Wanted tracked outputs at ``t_k = k h``, m (tip rows) and 0 for the others.
    h : float, s
    tracked_names : tuple of str
    push : Push or None
    info : dict
        The builder's parameters (targets, amplitude, reach, ...).
    start : int
        First sample of the trajectory proper (after the rest lead and the lead-in): the tip
        RMS errors are judged from there.
    amplitude : float or None, m
        The size the tip RMS error is judged against (a shape's radius or half-width, a move's
        length).
    allow_saturation : bool
        The shaped input may leave the tension limits (a warning, not an error): the
        beyond-workspace experiment, or a trajectory the config asks to run anyway.
    """

    name: str
    kind: str
    wanted: np.ndarray
    h: float
    tracked_names: tuple[str, ...]
    push: Push | None = None
    info: dict = field(default_factory=dict)
    start: int = 0
    amplitude: float | None = None
    allow_saturation: bool = False

    @property
    def T(self) -> int:
        """Number of control periods."""
        return self.wanted.shape[0] - 1

    @property
    def t(self) -> np.ndarray:
        """Sample times, (T+1,) s."""
        return np.arange(self.T + 1) * self.h


def tip_rows(tracked_names: Sequence[str], marker: str = "tip") -> list[int | None]:
    """Row index in the tracked outputs of ``<marker>.x``, ``.y``, ``.z`` (None if absent)."""
    names = list(tracked_names)
    return [names.index(f"{marker}.{a}") if f"{marker}.{a}" in names else None for a in "xyz"]


def _n_samples(duration: float, h: float, what: str) -> int:
    if not (np.isfinite(duration) and duration > 0):
        raise InputError(f"{what} must be a positive duration, got {duration!r} s")
    return max(1, int(round(duration / h)))


def _tip_vector(target, tracked_names, marker: str, what: str) -> np.ndarray:
    """A wanted tracked-output vector from a tip target (3,) m; other rows 0."""
    target = np.asarray(target, float).reshape(-1)
    if target.shape != (3,) or not np.all(np.isfinite(target)):
        raise InputError(f"{what}: a tip target must be 3 finite numbers (m), got {target.tolist()}")
    rows = tip_rows(tracked_names, marker)
    out = np.zeros(len(tracked_names))
    for axis, (row, value) in enumerate(zip(rows, target)):
        if row is None:
            if value != 0.0:
                raise InputError(f"{what}: {marker}.{'xyz'[axis]} is not a tracked output, so its "
                                 f"target must be 0, got {value}")
            continue
        out[row] = value
    if not any(r is not None for r in rows):
        raise InputError(f"{what}: no {marker}.x/.y/.z among the tracked outputs {list(tracked_names)}")
    return out


def point_to_point(tracked_names: Sequence[str], targets, h: float, *, hold: float = 2.0,
                   lead: float = SCENARIO_LEAD, marker: str = "tip", name: str = "point-to-point",
                   move_time: float | None = None) -> Scenario:
    """Rest for ``lead`` s, then each tip target (m, from rest) held for ``hold`` s.

    Parameters
    ----------
    tracked_names : sequence of str
    targets : (k, 3) float, m
        Tip displacements from rest.
    h : float, s
    hold, lead : float, s
    marker : str
    name : str
    move_time : float or None, s
        Each move is a minimum-jerk transition of this duration
        (:func:`~softtrack_cli.simulate.trajectories.move_path`), after which the target is
        held for ``hold``; None: steps (the paper's Fig. 7–8).

    Returns
    -------
    Scenario
    """
    from .trajectories import move_path

    targets = np.atleast_2d(np.asarray(targets, float))
    if targets.shape[1] != 3 or targets.shape[0] == 0:
        raise InputError(f"point_to_point: targets must be a (k, 3) list, got {targets.shape}")
    n_lead = int(round(lead / h)) if lead > 0 else 0
    n_hold = _n_samples(hold, h, "point_to_point hold")
    p_t = len(tracked_names)
    rows = [np.zeros((n_lead, p_t))]
    prev = np.zeros(p_t)
    for i, tgt in enumerate(targets):
        vec = _tip_vector(tgt, tracked_names, marker, f"point_to_point target {i}")
        if move_time is None:
            rows.append(np.tile(vec, (n_hold, 1)))
        else:
            path = move_path(prev, vec, move_time, hold, h)
            rows.append(path[:-1] if i < len(targets) - 1 else path[:-1])
        prev = vec
    wanted = np.vstack(rows)
    wanted = np.vstack([wanted, wanted[-1:]])
    amp = float(np.max(np.linalg.norm(np.diff(np.vstack([np.zeros((1, 3)), targets]), axis=0), axis=1)))
    return Scenario(name, "point-to-point", wanted, float(h), tuple(tracked_names),
                    info={"targets": targets.tolist(), "hold": hold, "lead": lead,
                          "move_time": move_time},
                    start=n_lead, amplitude=amp)


def push_on_target(tracked_names: Sequence[str], target, force, h: float, *,
                   settle: float = PUSH_SETTLE, duration: float = 0.2, after: float = PUSH_AFTER,
                   lead: float = SCENARIO_LEAD, marker: str = "tip", name: str = "push",
                   move_time: float | None = None) -> Scenario:
    """Reach ``target``, then push once on target: ``force`` for ``duration`` s.

    Parameters
    ----------
    target : (3,) float, m
    force : (3,) float, N
        Applied through the plant's load matrix (the tip region).
    settle : float, s
        Time on target before the push (after ``lead``).
    duration : float, s
    after : float, s
        Time simulated after the push ends.
    move_time : float or None, s
        The approach to the target is a minimum-jerk move of this duration (None: a step).

    Returns
    -------
    Scenario
        ``push.start = lead + settle``.
    """
    from .trajectories import minimum_jerk

    n_lead = int(round(lead / h)) if lead > 0 else 0
    start = n_lead * h + _n_samples(settle, h, "push settle") * h
    push = Push(np.asarray(force, float), start, _n_samples(duration, h, "push duration") * h)
    n_total = int(round((push.end + after) / h))
    vec = _tip_vector(target, tracked_names, marker, "push target")
    wanted = np.zeros((n_total + 1, len(tracked_names)))
    if move_time is None:
        wanted[n_lead:] = vec
    else:
        n_move = _n_samples(move_time, h, "push move_time")
        s_k = minimum_jerk((np.arange(n_total + 1 - n_lead)) / n_move)
        wanted[n_lead:] = s_k[:, None] * vec[None, :]
    return Scenario(name, "push", wanted, float(h), tuple(tracked_names), push=push,
                    info={"target": np.asarray(target, float).tolist(), "force": push.force.tolist(),
                          "settle": settle, "duration": push.duration, "after": after,
                          "move_time": move_time},
                    start=n_lead, amplitude=float(np.linalg.norm(target)))


def sinusoid(tracked_names: Sequence[str], amplitude: float, frequency: float, h: float, *,
             duration: float = 10.0, axis: str = "x", marker: str = "tip",
             name: str = "sinusoid", lead: float = SCENARIO_LEAD) -> Scenario:
    """``<marker>.<axis>`` follows ``a sin(2π f t)``, the other tracked outputs 0 (Fig. 9).

    Parameters
    ----------
    amplitude : float, m
    frequency : float, Hz
        Below the Nyquist frequency ``1/(2h)``.
    duration : float, s
    axis : {"x", "y", "z"}
    lead : float, s
        Time at rest before the sine starts (the sine starts at 0 with its full speed).
    """
    if axis not in ("x", "y", "z"):
        raise InputError(f"sinusoid axis must be x, y or z, got {axis!r}")
    if not (np.isfinite(frequency) and 0 < frequency < 0.5 / h):
        raise InputError(f"sinusoid frequency must lie in (0, {0.5 / h:g}) Hz (Nyquist), got {frequency!r}")
    row = tip_rows(tracked_names, marker)["xyz".index(axis)]
    if row is None:
        raise InputError(f"sinusoid: {marker}.{axis} is not a tracked output ({list(tracked_names)})")
    n = _n_samples(duration, h, "sinusoid duration")
    n_lead = int(round(lead / h)) if lead > 0 else 0
    t = np.arange(n + 1) * h
    wanted = np.zeros((n_lead + n + 1, len(tracked_names)))
    wanted[n_lead:, row] = float(amplitude) * np.sin(2 * np.pi * float(frequency) * t)
    return Scenario(name, "sinusoid", wanted, float(h), tuple(tracked_names),
                    info={"amplitude": float(amplitude), "frequency": float(frequency), "axis": axis,
                          "duration": duration, "lead": lead},
                    start=n_lead, amplitude=float(amplitude))


def trajectory_scenario(tracked_names: Sequence[str], axes: Sequence[str], path: np.ndarray,
                        h: float, *, start_state: tuple | None = None, lead: float = SCENARIO_LEAD,
                        lead_in: float = 1.0, name: str = "trajectory", kind: str = "trajectory",
                        amplitude: float | None = None, allow_saturation: bool = False,
                        info: dict | None = None) -> Scenario:
    """A path of some tracked outputs, after a rest lead and a C² lead-in from rest.

    Parameters
    ----------
    tracked_names : sequence of str
    axes : sequence of str
        The tracked outputs the path's columns are (e.g. ``["tip.x", "tip.y"]``); the others
        stay 0.
    path : (n+1, d) float, m
        Samples at ``h`` (:mod:`~softtrack_cli.simulate.trajectories`).
    h : float, s
    start_state : (p, v, a) of (d,) float, optional
        The path's position, velocity and acceleration at its first sample (for the
        lead-in); default: the first sample, at rest.
    lead : float, s
        Time at rest first (the shaped reference needs its preview at rest).
    lead_in : float, s
        Duration of :func:`~softtrack_cli.simulate.trajectories.lead_in` when the path does
        not start at rest (0: none; then it must start at rest in position).
    amplitude : float or None, m
        The size the RMS error is judged against (default: the path's largest distance from
        its first sample's... centre: the mean of its samples).
    allow_saturation : bool

    Returns
    -------
    Scenario
        ``start`` is the path's first sample.
    """
    from .trajectories import lead_in as _lead_in

    names = list(tracked_names)
    unknown = [a for a in axes if a not in names]
    if unknown:
        raise InputError(f"trajectory {name!r}: {', '.join(map(repr, unknown))} is not a tracked "
                         f"output (tracked: {names})")
    if len(set(axes)) != len(axes):
        raise InputError(f"trajectory {name!r}: an output is named twice in {list(axes)}")
    P = np.asarray(path, float)
    if P.ndim != 2 or P.shape[1] != len(axes) or P.shape[0] < 2:
        raise InputError(f"trajectory {name!r}: the path must have shape (n+1, {len(axes)}), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise InputError(f"trajectory {name!r}: the path has non-finite values")
    p0, v0, a0 = (start_state if start_state is not None
                  else (P[0], np.zeros(P.shape[1]), np.zeros(P.shape[1])))
    moving = bool(np.any(np.asarray(p0) != 0) or np.any(np.asarray(v0) != 0)
                  or np.any(np.asarray(a0) != 0))
    n_lead = int(round(lead / h)) if lead > 0 else 0
    pieces = [np.zeros((n_lead, P.shape[1]))]
    if moving and lead_in > 0:
        pieces.append(_lead_in(p0, v0, a0, lead_in, h))
    elif np.any(np.asarray(p0) != 0):
        raise InputError(f"trajectory {name!r} starts at {np.asarray(p0).tolist()} m, not at rest: "
                         "give it a lead_in > 0 s")
    start = sum(p.shape[0] for p in pieces)
    pieces.append(P)
    full = np.vstack(pieces)
    wanted = np.zeros((full.shape[0], len(names)))
    for j, a in enumerate(axes):
        wanted[:, names.index(a)] = full[:, j]
    if amplitude is None:
        centre = P.mean(axis=0)
        amplitude = float(np.max(np.linalg.norm(P - centre[None, :], axis=1)))
    return Scenario(name, kind, wanted, float(h), tuple(names),
                    info={"axes": list(axes), "lead": lead, "lead_in": lead_in, **(info or {})},
                    start=int(start), amplitude=float(amplitude), allow_saturation=allow_saturation)


def internal_rows(mech: MechanicalModel, rtol: float = 1e-9) -> tuple[int, ...]:
    """Tracked rows that are combinations of the cable displacements only (the saddle).

    A row ``c`` of ``C_t`` is internal when it lies in the row space of ``H`` (cable
    displacements ``δ = H q``): ``‖c − Hᵀ(HHᵀ)⁻¹Hc‖ ≤ rtol ‖c‖``. Such rows are tracked at
    reference 0 to make the tracking square; the shaping may use their references to keep
    the tensions within limits (:func:`~softtrack_cli.lmi.shaping.shape`).
    """
    H = sp.csr_matrix(mech.H)
    C = sp.csr_matrix(mech.C_t)
    HHt = (H @ H.T).toarray()
    coef = np.linalg.solve(HHt, (H @ C.T).toarray())           # (m, p_t)
    out = []
    for j in range(C.shape[0]):
        c = C.getrow(j)
        resid = c - sp.csr_matrix(coef[:, j]) @ H
        if np.sqrt(resid.multiply(resid).sum()) <= rtol * np.sqrt(c.multiply(c).sum()):
            out.append(j)
    return tuple(out)


def linear_reach(G: np.ndarray, limits: ActuatorLimits, direction, tracked_names: Sequence[str],
                 marker: str = "tip") -> float:
    """Largest static tip displacement along a direction within the tension limits, m.

    ``max dᵀ G_tip u`` over the box ``u_min ≤ u ≤ u_max`` is separable:
    ``Σ_j max(g_j u_min,j, g_j u_max,j)`` with ``g = G_tipᵀ d``, ``d`` the unit direction.
    """
    d = np.asarray(direction, float).reshape(-1)
    if d.shape != (3,) or not np.linalg.norm(d) > 0:
        raise InputError(f"direction must be a nonzero 3-vector, got {d.tolist()}")
    d = d / np.linalg.norm(d)
    rows = tip_rows(tracked_names, marker)
    Gt = np.zeros((3, G.shape[1]))
    for axis, row in enumerate(rows):
        if row is not None:
            Gt[axis] = G[row]
    g = Gt.T @ d
    return float(np.sum(np.maximum(g * limits.u_min, g * limits.u_max)))


#: The default scenarios' targets are this fraction of the quasi-static reach along each tip
#: axis (:func:`robot_scaled_targets`): well inside the workspace, large enough to be seen.
DEFAULT_REACH_FRACTION = 0.1
#: The default push moves the tip statically by this multiple of the point-to-point target.
DEFAULT_PUSH_FACTOR = 2.0


def robot_scaled_targets(G: np.ndarray, limits: ActuatorLimits, tracked_names: Sequence[str],
                         tip_compliance: np.ndarray | None = None, marker: str = "tip",
                         fraction: float = DEFAULT_REACH_FRACTION) -> dict:
    """Default scenario targets inside this robot's quasi-static reach.

    The two tip axes with the largest reach (:func:`linear_reach`, both signs) get one target
    each at ``fraction`` of it; the push target is the first one, and the push force the one
    whose static deflection is :data:`DEFAULT_PUSH_FACTOR` times its size along the second
    axis (``tip_compliance``: ``C_tip K⁻¹ C_tipᵀ``, m/N); the sine's amplitude is the first
    target's size.

    Returns
    -------
    dict with ``targets`` ((2, 3) m), ``push_target`` (3,), ``push_force`` (3,) N or None,
    ``amplitude`` (m), ``axis`` ("x", "y" or "z"), ``reach`` ((3,) m per axis).
    """
    rows = tip_rows(tracked_names, marker)
    reach = np.zeros(3)
    for a, row in enumerate(rows):
        if row is None:
            continue
        e = np.eye(3)[a]
        reach[a] = min(linear_reach(G, limits, e, tracked_names, marker),
                       linear_reach(G, limits, -e, tracked_names, marker))
    if not np.any(reach > 0):
        raise InputError("the robot cannot move its tip statically in either direction of any axis "
                         "within the tension limits: no default scenario fits; give simulate's targets")
    order = np.argsort(-reach)
    first, second = int(order[0]), int(order[1]) if reach[order[1]] > 0 else int(order[0])
    t1 = np.zeros(3)
    t1[first] = fraction * reach[first]
    t2 = np.zeros(3)
    t2[second] = fraction * reach[second]
    force = None
    if tip_compliance is not None:
        c = float(tip_compliance[second, second])
        if c > 0:
            force = np.zeros(3)
            force[second] = DEFAULT_PUSH_FACTOR * float(np.linalg.norm(t1)) / c
    return {"targets": np.array([t1, t2]), "push_target": t1, "push_force": force,
            "amplitude": float(np.linalg.norm(t1)), "axis": "xyz"[first], "reach": reach}


def beyond_workspace(tracked_names: Sequence[str], G: np.ndarray, limits: ActuatorLimits,
                     direction, h: float, *, factor: float = BEYOND_FACTOR, hold: float = 3.0,
                     lead: float = SCENARIO_LEAD, marker: str = "tip",
                     name: str = "beyond-workspace") -> Scenario:
    """A target ``factor`` times the linear static reach along ``direction`` (Fig. 10–11).

    Parameters
    ----------
    G : (p_t, m) float, m/N
        Static gain of the full model (:func:`static_gain`).
    limits : ActuatorLimits
    direction : (3,) float
    factor : float, > 1
    """
    if not factor > 1.0:
        raise InputError(f"beyond_workspace factor must be > 1, got {factor}")
    reach = linear_reach(G, limits, direction, tracked_names, marker)
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    target = factor * reach * d
    sc = point_to_point(tracked_names, target[None, :], h, hold=hold, lead=lead, marker=marker, name=name)
    return Scenario(name, "beyond-workspace", sc.wanted, sc.h, sc.tracked_names,
                    info={**sc.info, "reach": reach, "factor": factor, "direction": d.tolist()})


# ----------------------------------------------------------------------------------------
# Static inverse and the reference input
# ----------------------------------------------------------------------------------------
def static_gain(mech: MechanicalModel, backend: str = "auto") -> np.ndarray:
    """``G = C_t K⁻¹ Hᵀ``, (p_t, m) m/N: the full model's static response (one K factor)."""
    from ..linsolve import factorize

    fac = factorize(sp.csc_matrix(mech.K), spd=True, backend=backend)
    X = np.asarray(fac.solve(sp.csr_matrix(mech.H).T.toarray()))
    return np.asarray(mech.C_t @ X.reshape(mech.n, -1))


def static_inverse(G: np.ndarray, wanted: np.ndarray, u_min: np.ndarray,
                   u_max: np.ndarray) -> np.ndarray:
    """``argmin ‖G u − y‖²`` over ``u_min ≤ u ≤ u_max`` (bounded least squares), (m,).

    ``wanted`` may be (p,) or (T, p); rows are solved once each distinct value.
    """
    from scipy.optimize import lsq_linear

    G = np.asarray(G, float)
    Y = np.atleast_2d(np.asarray(wanted, float))
    if Y.shape[1] != G.shape[0]:
        raise InputError(f"wanted has {Y.shape[1]} columns, the gain {G.shape[0]} rows")
    out = np.empty((Y.shape[0], G.shape[1]))
    cache: dict[bytes, np.ndarray] = {}
    for k, y in enumerate(Y):
        key = y.tobytes()
        if key not in cache:
            cache[key] = lsq_linear(G, y, bounds=(u_min, u_max), tol=LSQ_TOL, method="bvls").x
        out[k] = cache[key]
    return out[0] if np.ndim(wanted) == 1 else out


def open_loop_inputs(G: np.ndarray, scenario: Scenario, limits: ActuatorLimits) -> np.ndarray:
    """The open-loop baseline's inputs: the static inverse of each wanted sample, (T, m) N."""
    return static_inverse(G, scenario.wanted[:-1], limits.u_min, limits.u_max)


def reference_kind(design: LoopDesign) -> str:
    """The design's reference model kind: stored (``LoopDesign.reference_kind``) for the
    model-following law; ``"decoupled"`` when the reference model (9) has unit DC gain, else
    ``"plant"``."""
    if design.follows_model:
        return "model-following"
    r = design.A_s.shape[0]
    dc = design.C_s @ np.linalg.solve(np.eye(r) - design.A_s, design.B_s)
    if dc.shape[0] == dc.shape[1] and np.allclose(dc, np.eye(dc.shape[0]), rtol=0.0,
                                                    atol=UNIT_DC_GAIN_TOL):
        return "decoupled"
    return "plant"


def shape_reference(design: LoopDesign, wanted: np.ndarray, limits: ActuatorLimits, *,
                    internal: Sequence[int] = (), margin: float = 0.0):
    """The exact shaping of ``s*`` for a wanted trajectory (:func:`~softtrack_cli.lmi.shaping.shape`).

    The model-following law shapes in actuator space within ``[u_min, u_max]`` (keeping
    ``margin`` N for the feedback, internal rows free); the decoupled chains in output space
    without limits.

    Returns
    -------
    Shaped
    """
    from ..lmi.shaping import shape

    if design.follows_model:
        return shape(design.A_s, design.B_s, design.C_s, wanted, internal=tuple(internal),
                     limits=(limits.u_min, limits.u_max), margin=margin)
    return shape(design.A_s, design.B_s, design.C_s, wanted)


def reference_input(design: LoopDesign, wanted: np.ndarray, limits: ActuatorLimits,
                    kind: str | None = None, *, shaping: bool = False,
                    internal: Sequence[int] = (), margin: float = 0.0) -> np.ndarray:
    """The reference input ``s*_k`` of (9) for the wanted outputs ``y_w,k``, (T, m_s).

    ``model-following``: shaped exactly, in actuator space (:func:`shape_reference`).
    ``decoupled``: shaped exactly when ``shaping`` (bounded for the chains defined in discrete
    time), else ``s* = y_w``. ``plant``: the bounded least-squares inverse of the reference
    model's DC gain within the tension limits.

    Parameters
    ----------
    design : LoopDesign
    wanted : (T+1, p_t) float
        The last sample is not used by the unshaped variants (``s*`` drives ``k → k+1``).
    limits : ActuatorLimits
    kind : {"model-following", "decoupled", "plant"} or None
        None: from the design (:func:`reference_kind`).
    shaping : bool
        Shape the decoupled reference (the model-following law is always shaped).
    internal, margin
        As in :func:`shape_reference`.
    """
    kind = reference_kind(design) if kind is None else kind
    W = np.asarray(wanted, float)
    if kind == "model-following" or (kind == "decoupled" and shaping):
        return shape_reference(design, W, limits, internal=internal, margin=margin).s_star
    if kind == "decoupled":
        return W[:-1].copy()
    if kind == "plant":
        r = design.A_s.shape[0]
        dc = design.C_s @ np.linalg.solve(np.eye(r) - design.A_s, design.B_s)
        return static_inverse(dc, W[:-1], limits.u_min, limits.u_max).reshape(W.shape[0] - 1, -1)
    raise InputError(f"reference kind must be 'model-following', 'decoupled' or 'plant', got {kind!r}")


def impulse_horizons(scenarios: Sequence[Scenario]) -> tuple[int, int]:
    """How far the runs of ``scenarios`` use a plant's impulse responses, periods.

    Returns
    -------
    horizon : int
        The longest scenario (every input column's ``Y_j`` for ``j ≤ T``).
    load_horizon : int
        The most periods from a push's first sample to the end of its scenario (0: no push);
        the load columns' ``Y_j`` are used that far only (:class:`~softtrack_cli.simulate.
        loop_plants.ImpulseResponsePlant`).
    """
    horizon = max((sc.T for sc in scenarios), default=0)
    load_horizon = 0
    for sc in scenarios:
        if sc.push is None:
            continue
        k0 = first_load_period(sc.push.series(sc.T, sc.h))
        if k0 is not None:
            load_horizon = max(load_horizon, sc.T - k0)
    return int(horizon), int(load_horizon)


def run_scenario(scenario: Scenario, design: LoopDesign, plant, limits: ActuatorLimits, *,
                 reference: str | None = None, s_star: np.ndarray | None = None,
                 progress: Callable[[str, float], None] | None = None,
                 **loop_options) -> ClosedLoopResult:
    """Simulate the designed loop on one scenario (``loop_options`` go to
    :func:`~softtrack_cli.simulate.closed_loop.simulate_closed_loop`).

    ``s_star`` (T, m_s): the reference input, when shaped already; else
    :func:`reference_input` of the scenario (kind ``reference``).
    """
    if abs(scenario.h - plant.h) > 1e-12 * plant.h:
        raise InputError(f"scenario {scenario.name!r} is sampled at {scenario.h} s, the plant at {plant.h} s")
    if s_star is None:
        s_star = reference_input(design, scenario.wanted, limits, reference)
    return simulate_closed_loop(design, plant, s_star, limits, push=scenario.push,
                                progress=progress, **loop_options)


def run_baseline(scenario: Scenario, plant, limits: ActuatorLimits, G: np.ndarray, *,
                 progress: Callable[[str, float], None] | None = None) -> ClosedLoopResult:
    """The open-loop inverse-model baseline on one scenario (Fig. 5–6)."""
    U = open_loop_inputs(G, scenario, limits)
    return simulate_open_loop(plant, U, limits, push=scenario.push, progress=progress)
