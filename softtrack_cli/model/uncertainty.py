"""A box of uncertain material parameters: its vertices, their names, and its verdict.

A box gives each uncertain parameter ``p_i`` a relative bound ``δ_i`` in (0, 1): the material
is any ``p_i ∈ [(1 − δ_i) p_i⁰, (1 + δ_i) p_i⁰]``. Its ``2^k`` vertices are the combinations
``p_i = (1 ± δ_i) p_i⁰`` (method.md §4b). The stages measure the modelling error η and the
closed loop's spectral radius at every vertex; this module only enumerates the vertices, names
them, and turns the per-vertex spectral radii into the box's verdict. It knows nothing of
configs or files: a parameter is one of :data:`PARAMETERS`, a vertex a set of factors.

The vertices are samples of the box, not a proof over its interior: neither η nor the spectral
radius is a convex (or monotone) function of the Young's modulus or the damping in general
(method.md §4b).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Mapping

#: The parameters a box may make uncertain, in the order a vertex names them, each with the
#: symbol the verdict prints and an ASCII tag for the vertex's name (a folder name).
PARAMETERS: dict[str, tuple[str, str]] = {
    "young_modulus": ("E", "E"),
    "damping_ratio": ("ζ", "zeta"),
    "density": ("ρ", "rho"),
}


@dataclass(frozen=True)
class Vertex:
    """One vertex of a :class:`MaterialBox`.

    Attributes
    ----------
    offsets : tuple of (str, float)
        Each uncertain parameter with its signed relative offset ``±δ_i`` (the parameter is
        ``(1 + offset) p⁰``), in the order of :data:`PARAMETERS`.
    """

    offsets: tuple[tuple[str, float], ...]

    def factor(self, parameter: str) -> float:
        """``1 ± δ`` of ``parameter`` at this vertex (1 for a parameter the box leaves fixed)."""
        return 1.0 + dict(self.offsets).get(parameter, 0.0)

    @property
    def name(self) -> str:
        """An ASCII name fit for a folder: ``E-20_zeta+50`` (percent offsets)."""
        return "_".join(f"{PARAMETERS[p][1]}{'+' if d > 0 else '-'}{_percent(abs(d))}" for p, d in self.offsets)

    @property
    def label(self) -> str:
        """The vertex as the verdict prints it: ``E −20 %, ζ +50 %``."""
        return ", ".join(f"{PARAMETERS[p][0]} {'+' if d > 0 else '−'}{_percent(abs(d))} %" for p, d in self.offsets)


@dataclass(frozen=True)
class MaterialBox:
    """Relative bounds on material parameters (method.md §4b).

    Attributes
    ----------
    bounds : tuple of (str, float)
        Each uncertain parameter of :data:`PARAMETERS` with its relative bound ``δ`` in (0, 1),
        in the order of :data:`PARAMETERS`.
    """

    bounds: tuple[tuple[str, float], ...]

    @classmethod
    def from_bounds(cls, bounds: Mapping[str, float]) -> "MaterialBox":
        """The box of the given relative bounds (parameters in any order).

        Raises
        ------
        ValueError
            An unknown parameter, a bound outside (0, 1), or no bound at all.
        """
        unknown = sorted(set(bounds) - set(PARAMETERS))
        if unknown:
            raise ValueError(f"unknown uncertain parameter(s) {unknown}; allowed: {list(PARAMETERS)}")
        for parameter, delta in bounds.items():
            if not 0.0 < float(delta) < 1.0:
                raise ValueError(f"{parameter}: the relative bound must be in (0, 1), got {delta}")
        if not bounds:
            raise ValueError("a box needs at least one uncertain parameter")
        return cls(tuple((p, float(bounds[p])) for p in PARAMETERS if p in bounds))

    @property
    def vertices(self) -> tuple[Vertex, ...]:
        """The ``2^k`` vertices, every sign combination, the first parameter varying slowest and
        the minus sign first (``E−ζ−, E−ζ+, E+ζ−, E+ζ+``)."""
        return tuple(
            Vertex(tuple((p, s * d) for (p, d), s in zip(self.bounds, signs)))
            for signs in itertools.product((-1.0, 1.0), repeat=len(self.bounds))
        )

    def describe(self) -> str:
        """``E ±20 %, ζ ±50 % (4 vertices)``."""
        n = 2 ** len(self.bounds)
        parts = ", ".join(f"{PARAMETERS[p][0]} ±{_percent(d)} %" for p, d in self.bounds)
        return f"{parts} ({n} vert{'ex' if n == 1 else 'ices'})"


@dataclass(frozen=True)
class BoxVerdict:
    """Whether the closed loop is stable at every vertex of a box.

    Attributes
    ----------
    holds : bool
        Every vertex's spectral radius is below 1.
    worst : Vertex
        The vertex of the largest spectral radius.
    worst_radius : float
        Its spectral radius.
    failing : tuple of (Vertex, float)
        Each vertex whose spectral radius is ≥ 1, with that radius, in vertex order.
    reasons : tuple of str
        One sentence per failing vertex: its name, parameter offsets, ρ and margin ``1 − ρ``.
    """

    holds: bool
    worst: Vertex
    worst_radius: float
    failing: tuple[tuple[Vertex, float], ...]
    reasons: tuple[str, ...]


def box_verdict(box: MaterialBox, radii: Mapping[str, float]) -> BoxVerdict:
    """The box's verdict from the closed loop's spectral radius at each vertex.

    Parameters
    ----------
    box : MaterialBox
    radii : mapping of vertex name → float
        The full-order sampled-data spectral radius at each vertex (every vertex present).

    Returns
    -------
    BoxVerdict

    Raises
    ------
    ValueError
        A vertex missing from ``radii``.
    """
    vertices = box.vertices
    missing = [v.name for v in vertices if v.name not in radii]
    if missing:
        raise ValueError(f"no spectral radius for the vertices {missing}")
    worst = max(vertices, key=lambda v: float(radii[v.name]))
    failing = tuple((v, float(radii[v.name])) for v in vertices if not float(radii[v.name]) < 1.0)
    reasons = tuple(
        f"the loop is unstable at the material-box vertex {v.name!r} ({v.label}): spectral radius "
        f"{rho:.6f}, margin 1 − ρ = {1.0 - rho:.3g}"
        for v, rho in failing
    )
    return BoxVerdict(holds=not failing, worst=worst, worst_radius=float(radii[worst.name]),
                      failing=failing, reasons=reasons)


def _percent(delta: float) -> str:
    return f"{100 * delta:.4g}"
