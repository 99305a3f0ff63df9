"""The designed controller in a SOFA scene: a SofaPython3 ``Sofa.Core.Controller``.

Runs :class:`~softtrack_cli.runtime.Controller` (numpy only) inside SOFA, on the scene's
SoftRobots cables and markers (``softtrack export CONFIG --format sofa`` writes a small file
that builds it for one design; docs/runtime.md). Every control period ``h`` of the bundle, at
``onAnimateBeginEvent``:

1. it reads the measured outputs in the bundle's order: a marker coordinate
   ``<marker>.<axis>`` is the marker point's ``position − rest_position``; a cable's
   shortening is computed from its points as SoftRobots' ``CableModel`` computes its length
   (the pull point, or the first point when ``hasPullPoint`` is false, then the points at
   ``indices``): ``initial length − length``, the initial length being ``cableInitialLength``
   when the scene sets it, else the length at ``rest_position``. (The ``displacement`` data
   itself is stored by SoftRobots one time step late, so it is not used.) Lengths are
   converted to m with ``length_to_m``;
2. it calls the runtime's step with the wanted trajectory ``κ`` samples ahead (``wanted``:
   a function of time or a sampled array), or with a precomputed ``s*`` series (``s_star``);
3. it writes each cable's tension into its ``CableConstraint`` with ``valueType`` "force",
   in SOFA's convention: SOFA's constraint solver works with impulses, so ``value`` is the
   force times the time step, in the scene's units, ``value = λ / force_to_N · dt`` (a
   SoftRobots scene in mm, kg, s has forces in mN: ``force_to_N = 1e-3``, so 0.1 N over
   ``dt = 0.01 s`` is ``value = 1.0``; SoftRobots' ``force`` output, "to get the actual force
   you should divide this value by dt", is the same quantity). The value is held over the
   ``h / dt`` SOFA steps of one control period (zero-order hold, as designed).

A cable whose ``valueType`` is "displacement" is switched to "force" when the controller
starts: the controller commands tensions. The linear model has no gravity, so under gravity
the sensors at rest under ``λ0`` differ from the bundle's operating point; pass
``operating_point="first"`` to take the first sample's sensors as the operating point (start
the scene settled at ``λ0``), or the values themselves.

Only numpy, the standard library and SOFA's own ``Sofa`` module are imported.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import Sofa.Core

from ..runtime import Controller, ControllerBundle, read_bundle

#: A scene's ``dt`` must divide the control period ``h`` to this relative tolerance.
PERIOD_RTOL = 1e-9


def _data(obj: Any, name: str) -> Any:
    data = obj.findData(name)
    if data is None:
        raise ValueError(f"{obj.getPathName()}: no data '{name}'")
    return data


def _positions(state: Any, name: str) -> np.ndarray:
    return np.asarray(_data(state, name).value, dtype=float).reshape(-1, 3)


class CableSensor:
    """The shortening of one SoftRobots cable, from its points (as ``CableModel`` does).

    Parameters
    ----------
    cable : CableConstraint
        Its context's mechanical state holds the cable's points.
    """

    def __init__(self, cable: Any) -> None:
        self.cable = cable
        self.state = cable.getContext().getMechanicalState()
        if self.state is None:
            raise ValueError(f"{cable.getPathName()}: the cable's node has no MechanicalObject")
        self.indices = np.asarray(_data(cable, "indices").value, dtype=np.int64).reshape(-1)
        if self.indices.size == 0:
            self.indices = np.zeros(1, dtype=np.int64)  # SoftRobots' default
        has = cable.findData("hasPullPoint")
        self.has_pull_point = True if has is None else bool(has.value)
        pull = cable.findData("pullPoint")
        self.pull_point = np.zeros(3) if pull is None else np.asarray(pull.value, dtype=float).reshape(3)
        initial = cable.findData("cableInitialLength")
        if initial is not None and initial.isSet() and float(initial.value) > 0:
            self.initial_length = float(initial.value)
        else:
            rest = _positions(self.state, "rest_position")
            self.initial_length = self.length(rest if rest.size else _positions(self.state, "position"))

    def length(self, positions: np.ndarray) -> float:
        """Pull point (or the first point) to the points at ``indices``, scene units."""
        pts = positions[self.indices]
        prev = self.pull_point if self.has_pull_point else pts[0]
        return float(np.sum(np.linalg.norm(np.diff(np.vstack([prev[None, :], pts]), axis=0), axis=1)))

    def shortening(self) -> float:
        """``initial length − length`` now, scene units."""
        return self.initial_length - self.length(_positions(self.state, "position"))


class SofttrackController(Sofa.Core.Controller):
    """The softtrack controller of one design, on a SoftRobots scene (module docstring).

    Parameters
    ----------
    bundle : ControllerBundle, str or Path
        The design (``controller_bundle.json``).
    cables : sequence or mapping of CableConstraint
        One per cable, in the bundle's cable order (a mapping: by cable name).
    markers : mapping of str -> (MechanicalObject, int) or MechanicalObject
        The scene point of each marker the bundle measures (``tip`` for ``tip.x``).
    length_to_m, force_to_N : float
        The scene's units: metres per length unit, newtons per force unit (mm, kg, s:
        1e-3 and 1e-3).
    wanted : callable(t) -> (p_t,), or (K, p_t) array, optional
        The wanted tracked outputs (m, about the operating point) at time ``t`` (s, from the
        controller's first sample) or at sample ``k`` (held after the last row); the
        controller asks for ``t_{k+κ}``.
    s_star : (K, m_s) array, optional
        A precomputed reference input (held after the last row). Exactly one of ``wanted``
        and ``s_star``.
    operating_point : "bundle", "first" or (p_m,) float
        Where the sensors sit at the operating point (module docstring).
    allow_uncertified : bool
        Run a design that is not certified for the robot.
    on_invalid : {"raise", "hold"}
        As :class:`~softtrack_cli.runtime.Controller`.
    dt : float, optional
        The scene's time step when the events do not carry one.
    name : str
    """

    def __init__(self, *args: Any, bundle: "ControllerBundle | str | Path", cables: Any,
                 markers: Mapping[str, Any] | None = None, length_to_m: float, force_to_N: float,
                 wanted: "Callable[[float], Sequence[float]] | np.ndarray | None" = None,
                 s_star: np.ndarray | None = None, operating_point: Any = "bundle",
                 allow_uncertified: bool = False, on_invalid: str = "raise", dt: float | None = None,
                 **kwargs: Any) -> None:
        Sofa.Core.Controller.__init__(self, *args, **kwargs)
        b = bundle if isinstance(bundle, ControllerBundle) else read_bundle(bundle)
        if (wanted is None) == (s_star is None):
            raise ValueError("give exactly one of wanted= (a trajectory) and s_star= (a reference series)")
        self.runtime_bundle = b
        self.length_to_m, self.force_to_N = float(length_to_m), float(force_to_N)
        self.wanted, self.s_star = wanted, None if s_star is None else np.atleast_2d(np.asarray(s_star, float))
        self.scene_dt = None if dt is None else float(dt)
        if isinstance(cables, Mapping):
            missing = [c for c in b.cables.names if c not in cables]
            if missing:
                raise ValueError(f"no scene cable given for {missing} (the bundle's cables: {list(b.cables.names)})")
            cables = [cables[c] for c in b.cables.names]
        cables = list(cables)
        if len(cables) != b.m:
            raise ValueError(f"{len(cables)} scene cables for the bundle's {b.m} ({list(b.cables.names)})")
        self.cables = cables
        self._sensors: dict[str, CableSensor] = {n: CableSensor(c) for n, c in zip(b.cables.names, cables)}
        self._readers = [self._reader(name, dict(markers or {})) for name in b.measured.names]
        self._operating_point = operating_point
        offset = None
        if not isinstance(operating_point, str):
            offset = np.asarray(operating_point, float)
        elif operating_point not in ("bundle", "first"):
            raise ValueError(f"operating_point must be 'bundle', 'first' or the values, got {operating_point!r}")
        self.runtime = Controller.from_bundle(b, allow_uncertified=allow_uncertified, on_invalid=on_invalid,
                                              measured_offset=offset)
        self._ratio: int | None = None
        self._count = 0
        self._values = b.pretension.copy()
        self.tensions: list[np.ndarray] = []

    # sensors ---------------------------------------------------------------------------
    def _reader(self, name: str, markers: dict[str, Any]) -> Callable[[], float]:
        if name in self._sensors:
            sensor = self._sensors[name]
            return lambda: sensor.shortening() * self.length_to_m
        marker, dot, axis = name.rpartition(".")
        if dot and axis in ("x", "y", "z") and marker in markers:
            target = markers[marker]
            state, index = target if isinstance(target, tuple) else (target, 0)
            rest = _positions(state, "rest_position")
            rest = rest if rest.size else _positions(state, "position")
            j = "xyz".index(axis)
            origin = float(rest[int(index), j])
            return lambda: (float(_positions(state, "position")[int(index), j]) - origin) * self.length_to_m
        raise ValueError(f"measured output {name!r} is neither a cable of the bundle ({list(self._sensors)}) nor a "
                         f"coordinate of a given marker ({sorted(markers)}); pass markers={{'{marker or name}': ...}}")

    def measurements(self) -> np.ndarray:
        """The measured outputs now, SI, from the undeformed rest, (p_m,)."""
        return np.array([read() for read in self._readers])

    # the loop --------------------------------------------------------------------------
    def _reference(self, k: int) -> np.ndarray:
        b = self.runtime_bundle
        if self.s_star is not None:
            return self.s_star[min(k, self.s_star.shape[0] - 1)]
        ahead = k + b.preview
        if callable(self.wanted):
            return np.asarray(self.wanted(ahead * b.h), float)
        w = np.atleast_2d(np.asarray(self.wanted, float))
        return w[min(ahead, w.shape[0] - 1)]

    def _start(self, dt: float) -> None:
        h = self.runtime_bundle.h
        ratio = int(round(h / dt))
        if ratio < 1 or abs(ratio * dt - h) > PERIOD_RTOL * h:
            raise ValueError(f"the scene's dt = {dt} s does not divide the control period h = {h} s")
        self._ratio = ratio
        for cable in self.cables:
            kind = cable.findData("valueType")
            if kind is not None and str(kind.value) != "force":
                kind.value = "force"  # the controller commands tensions (module docstring)
        if self._operating_point == "first":
            self.runtime.set_measured_offset(self.measurements())

    def onAnimateBeginEvent(self, event: Any) -> None:
        """One SOFA time step: a control sample every ``h / dt`` steps, the impulse held."""
        dt = float(event["dt"]) if isinstance(event, Mapping) and "dt" in event else self.scene_dt
        if dt is None or not dt > 0:
            raise ValueError("the animation event carries no dt: pass dt= to the controller")
        if self._ratio is None:
            self._start(dt)
        if self._count % self._ratio == 0:
            k = self._count // self._ratio
            reference = self._reference(k)
            measured = self.measurements()
            if self.s_star is not None:
                tension = self.runtime.step_with_s_star(measured, reference)
            else:
                tension = self.runtime.step(measured, reference)
            self._values = tension
            self.tensions.append(tension)
        for cable, tension in zip(self.cables, self._values):
            _data(cable, "value").value = [float(tension) / self.force_to_N * dt]
        self._count += 1
