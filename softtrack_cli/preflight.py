"""Refusals that the config alone decides, made before any stage computes anything.

A design that cannot exist should not cost a mesh, an assembly and a bound first. From the
config alone softtrack knows the number of cables ``m`` (the trunk's and box's generators,
or the ``cables`` list; a model from files is read first), the measured and tracked rows and
the reduced order, and so:

- **square tracking**: integral action holds at most ``m`` tracked outputs (method.md §6); more
  than ``m`` is refused (fewer is completed by internal cable combinations unless
  ``assemble.complete_tracking: off``; the design then needs an effort penalty, and the shaping
  is a least-squares one);
- **detectability**: the observer's disturbance of ``m`` cables needs at least ``m`` measured
  rows (method.md §5, the lost constraint (13));
- **the order**: the split (4) needs ``r > m``; modal truncation needs an even ``r``; the paper's
  decoupled reference model needs ``r`` a multiple of the tracked outputs (after completion, of
  ``m``), for the order given and for every candidate of ``order: auto``;
- **targets**: a scenario target or trajectory point farther from rest than the body is long
  cannot be reached; a sine at or above the Nyquist frequency cannot be sampled;
- **the sampling period**: ``assemble.h`` far above the time a stress wave takes to cross the
  body samples no dynamics (:data:`MAX_PERIOD_WAVE_TRANSITS`), and one so small that a bound
  trajectory takes millions of samples cannot be computed;
- **the nonlinear robot**: ``simulate.nonlinear`` and ``bound.plant: nonlinear`` need the mesh (the corotational plant has
  no geometry to rotate in a model from matrix files).

Each refusal names the key to change; all of them are reported at once (exit 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import PipelineConfig
from .errors import ConfigError


@dataclass(frozen=True)
class Refusal:
    """One config-only refusal: where, why, and what to change."""

    key: str
    reason: str

    def __str__(self) -> str:
        return f"[{self.key}] {self.reason}"


def cable_count(config: PipelineConfig) -> int | None:
    """The number of cables the config's body will have (None: a model read from files)."""
    if config.assemble.source == "files":
        return None
    mesh = config.mesh
    if mesh.cables is not None:
        return len(mesh.cables)
    if mesh.source == "trunk":
        return int(mesh.trunk.n_cables)
    if mesh.source == "box":
        return int(mesh.box.n_cables)
    return None


def body_length(config: PipelineConfig) -> float | None:
    """The generated body's largest extent, m (None when it comes from a file)."""
    mesh = config.mesh
    if mesh.source == "trunk":
        return float(mesh.trunk.length)
    if mesh.source == "box":
        return float(max(mesh.box.length, mesh.box.width, mesh.box.height))
    return None


def not_covered(config: PipelineConfig) -> str | None:
    """Why the nonlinear plant does not cover the config's robot, or None when it does.

    The corotational plant needs the mesh (its elements, cables and markers): a model from
    matrix files has no geometry to rotate.
    """
    if config.assemble.source != "mesh":
        return ("the corotational plant needs the robot's mesh (its elements, cables and markers); "
                "assemble.source 'files' brings matrices only: use the accurate linear plant")
    return None


def refusals(config: PipelineConfig) -> list[Refusal]:
    """Every config-only refusal of ``config`` (module docstring), in the config's order."""
    out: list[Refusal] = []
    m = cable_count(config)
    p_t = len(config.assemble.tracked)
    p_m = len(config.assemble.measured)
    completes = config.assemble.complete_tracking != "off"
    if m is not None:
        if p_t > m:
            out.append(Refusal("assemble -> tracked", f"{p_t} tracked outputs for {m} cables: integral action "
                               f"holds at most {m} (the tracking must be square, method.md §6); track at most {m} "
                               "outputs or add cables"))
        if p_m < m:
            out.append(Refusal("assemble -> measured", f"{p_m} measured outputs for {m} cables: the observer's "
                               f"input disturbance of {m} cables is not detectable with fewer than {m} measured "
                               "rows (method.md §5); add the cable displacements (cable1, …) to assemble.measured"))
    p_eff = m if (m is not None and completes and p_t < m) else p_t
    red = config.reduce
    orders = [int(red.order)] if red.order != "auto" else sorted(set(red.candidate_orders))
    key = "reduce -> order" if red.order != "auto" else "reduce -> candidate_orders"
    if m is not None:
        small = [r for r in orders if r <= m]
        if small and len(small) == len(orders):
            out.append(Refusal(key, f"order(s) {small} not above the {m} cables: the split of the modelling "
                               "error along B_r and its complement (4) needs r > m"))
    if red.method == "modal":
        odd = [r for r in orders if r % 2]
        if odd and red.order != "auto":
            out.append(Refusal(key, f"modal truncation needs an even order, got {odd}"))
    if config.controller.reference == "decoupled" and p_eff:
        bad = [r for r in orders if r % p_eff]
        if bad:
            top = max(orders)
            fix = [p_eff * k for k in range(1, top // p_eff + 2)]
            out.append(Refusal(key, f"the decoupled reference model needs r a multiple of the {p_eff} tracked "
                               f"outputs, not {bad}; give {key.split(' -> ')[-1]}: {fix if red.order == 'auto' else fix[:4]}, "
                               "or use controller.reference: model-following (any r)"))
    L = body_length(config)
    sim = config.simulate
    h = config.assemble.h
    if L is not None:
        pts = []
        if sim.point_to_point is not None:
            pts += [("simulate -> point_to_point -> targets", t) for t in sim.point_to_point.targets]
        if sim.push is not None:
            pts.append(("simulate -> push -> target", sim.push.target))
        for i, tr in enumerate(sim.trajectories):
            k = f"simulate -> trajectories -> [{i}] ({tr.name})"
            if tr.kind == "minimum-jerk":
                pts.append((k, tr.target))
            elif tr.kind == "waypoints":
                pts += [(k, p) for p in tr.points]
            elif tr.kind in ("circle", "figure8"):
                size = tr.radius if tr.kind == "circle" else max(tr.size)
                pts.append((k, [float(np.linalg.norm(tr.centre)) + size]))
        for k, p in pts:
            d = float(np.linalg.norm(np.asarray(p, float)))
            if d > L:
                out.append(Refusal(k, f"a target {d:.4g} m from rest, farther than the body is long ({L:.4g} m): "
                                   "no cable tension reaches it (are the units right?)"))
    out += _sampling_refusals(config, L)
    nyq = 0.5 / h
    if sim.sinusoid is not None and sim.sinusoid.frequency >= nyq:
        out.append(Refusal("simulate -> sinusoid -> frequency", f"{sim.sinusoid.frequency:g} Hz is not below the "
                           f"Nyquist frequency {nyq:g} Hz of assemble.h = {h:g} s"))
    for i, tr in enumerate(sim.trajectories):
        if tr.kind == "sine" and tr.frequency >= nyq:
            out.append(Refusal(f"simulate -> trajectories -> [{i}] ({tr.name}) -> frequency",
                               f"{tr.frequency:g} Hz is not below the Nyquist frequency {nyq:g} Hz"))
    for wanted, key in ((sim.nonlinear, "simulate -> nonlinear"), (config.bound.plant == "nonlinear", "bound -> plant")):
        reason = not_covered(config) if wanted else None
        if reason is not None:
            out.append(Refusal(key, reason))
    return out


#: Largest ``assemble.h`` as a multiple of the time a stress wave takes to cross the body,
#: L / c with c = √(E/ρ). The slowest mode of a body is its first bending mode, whose period
#: is about 1.8 (L/r)·L/c for a cantilever of radius of gyration r (the trunk: 28 L/c); even
#: a rod a hundred times longer than thick has its slowest period below 1000 L/c, so a period
#: of 10⁴ L/c samples no dynamics at all, and the sampled model is numerically singular.
MAX_PERIOD_WAVE_TRANSITS: float = 1.0e4
#: Largest control period, s, whatever the body: a loop sampled less than once a minute is
#: not a feedback loop (the paper's trunk runs at 25 Hz).
MAX_PERIOD_S: float = 60.0
#: Most samples in one bound trajectory (``bound.duration / assemble.h``): each is a solve
#: with the full model; a million is days of computing.
MAX_SAMPLES_PER_TRAJECTORY: int = 1_000_000


def _sampling_refusals(config: PipelineConfig, body_length_m: float | None) -> list[Refusal]:
    """``assemble.h`` against the body's time scales: the wave transit time L/c (when the
    config knows the body's length: a generated body, or ``bound.body_length``), an absolute
    ceiling, and the number of samples a bound trajectory takes."""
    out: list[Refusal] = []
    h = float(config.assemble.h)
    mat = config.material
    L = config.bound.body_length if config.bound.body_length is not None else body_length_m
    if L is not None and config.assemble.source != "files" and mat.total_mass is None:
        c = float(np.sqrt(mat.young_modulus / mat.density))
        transit = L / c
        if h > MAX_PERIOD_WAVE_TRANSITS * transit:
            out.append(Refusal("assemble -> h", f"h = {h:g} s is {h / transit:.3g} times the time a stress wave takes "
                               f"to cross the body (L/c = {transit:.3g} s, with L = {L:.3g} m and c = √(E/ρ) = {c:.3g} "
                               f"m/s); above {MAX_PERIOD_WAVE_TRANSITS:g} L/c = {MAX_PERIOD_WAVE_TRANSITS * transit:.3g} s "
                               "the sampled model has no dynamics left (its slowest mode is far faster than h)"))
            return out
    if h > MAX_PERIOD_S:
        out.append(Refusal("assemble -> h", f"h = {h:g} s: a control period above {MAX_PERIOD_S:g} s is no feedback "
                           "loop (the paper's trunk runs at 25 Hz, h = 0.04 s)"))
        return out
    n = config.bound.duration / h
    if n > MAX_SAMPLES_PER_TRAJECTORY:
        out.append(Refusal("assemble -> h", f"h = {h:g} s makes {n:.3g} samples of each {config.bound.duration:g} s "
                           f"bound trajectory (at most {MAX_SAMPLES_PER_TRAJECTORY:,}, each a full-model solve); "
                           "raise h or shorten bound.duration"))
    return out


def check(config: PipelineConfig, source: str = "config") -> None:
    """Raise one ConfigError listing every refusal (exit 2), or return.

    Raises
    ------
    ConfigError
    """
    found = refusals(config)
    if found:
        raise ConfigError(f"{source}: refused before computing anything:\n"
                          + "\n".join(f"  {r}" for r in found))
