"""The sampled mechanical model: the FEM model with the period and the scheme it is sampled at."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..fem.types import MechanicalModel

if TYPE_CHECKING:
    from ..model.descriptor import DescriptorModel, DiscreteSystem


@dataclass(frozen=True)
class SampledModel:
    """What ``model.h5`` holds: the mechanical model and how it is sampled.

    Attributes
    ----------
    mech : MechanicalModel
        ``M q'' + D q' + K q = Hᵀ u`` on the free DOFs (n of them).
    h : float, s
        Sampling period (``assemble.h``).
    scheme : str
        Backward-Euler variant of the descriptor model (``exact`` or ``paper-eq55``,
        method.md §2).
    """

    mech: MechanicalModel
    h: float
    scheme: str

    def descriptor(self) -> "DescriptorModel":
        """The sparse descriptor model ``E x⁺ = F x + G u`` at ``h`` by ``scheme`` (method.md §2),
        built from ``M, K, D, H`` (nothing stored is read for it)."""
        from ..model.descriptor import DescriptorModel

        return DescriptorModel.from_mechanical(self.mech, self.h, self.scheme)

    def design_system(self) -> "DiscreteSystem":
        """:meth:`descriptor` as a :class:`~softtrack_cli.model.descriptor.DiscreteSystem` (the
        backward-Euler design model ``reduce``, ``bound``, ``tune`` and ``certify`` use)."""
        from ..model.descriptor import DiscreteSystem

        return DiscreteSystem(self.descriptor())
