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
  cannot be reached; a sine at or above the Nyquist frequency cannot be sampled.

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
    nyq = 0.5 / h
    if sim.sinusoid is not None and sim.sinusoid.frequency >= nyq:
        out.append(Refusal("simulate -> sinusoid -> frequency", f"{sim.sinusoid.frequency:g} Hz is not below the "
                           f"Nyquist frequency {nyq:g} Hz of assemble.h = {h:g} s"))
    for i, tr in enumerate(sim.trajectories):
        if tr.kind == "sine" and tr.frequency >= nyq:
            out.append(Refusal(f"simulate -> trajectories -> [{i}] ({tr.name}) -> frequency",
                               f"{tr.frequency:g} Hz is not below the Nyquist frequency {nyq:g} Hz"))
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
