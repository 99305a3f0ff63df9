"""What a sampled full-order plant offers the checks built on it (lmi/, bound/, simulate/).

Two plants are one: the accurate plant (:class:`~softtrack_cli.model.plant.AccuratePlant`:
generalised-α with ``substeps`` per period, method.md §8) and the design model
(:class:`~softtrack_cli.model.descriptor.DiscreteSystem`: backward Euler at ``h``, method.md
§2, (48)). Both are linear and time invariant, advance one control period ``h`` under an
input held over it (zero-order hold), and are sampled on the same state ``x = (v, q)``
(2n: velocities in m/s, then displacements in m), so the output rows ``C_m``, ``C_t`` act on
``q = x[n:]`` of either.

They differ in their internal state: ``z = (v, q, ã)`` (3n) for the accurate plant, ``x``
itself (2n) for the design model. Only the plant reads it: a caller makes a state with
:meth:`Simulator.zero_state` or :meth:`Simulator.initial_state`, advances it with
:meth:`Simulator.step` and reads it with :meth:`Simulator.sample` and
:meth:`Simulator.energy`, and never needs to know which plant it holds. The one-period map
on the internal state as a flat vector, :meth:`Simulator.period_map`, is what the
full-order spectral radius iterates (:class:`~softtrack_cli.lmi.fullorder.FullOrderLoop`).

The exact modal plant (:class:`~softtrack_cli.model.modal_plant.ModalPlant`) is not a
Simulator: it is a small dense system on modal coordinates, run by the closed loop as a
:class:`~softtrack_cli.simulate.loop_plants.LoopPlant` and checked by a dense eigenvalue
solve (:func:`~softtrack_cli.lmi.fullorder.modal_spectral_radius`).
"""

from __future__ import annotations

from typing import Any, Callable, Iterator, Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp

from .plant import ImpulsePrefix

#: A plant's internal state, opaque to callers: :class:`~softtrack_cli.model.plant.PlantState`
#: (the accurate plant) or the (2n, k) array ``x`` (the design model).
State = Any


@runtime_checkable
class Simulator(Protocol):
    """A sampled full-order plant: one control period at a time, or whole trajectories.

    Attributes
    ----------
    kind : str
        ``"accurate"`` or ``"design-model"``: how reports name the plant.
    h : float, s
        Control (sampling) period.
    n : int
        DOFs.
    nx : int
        Sampled states ``2n``, ``x = (v, q)``.
    n_internal : int
        Length of the internal state as a vector (3n accurate, 2n design model).
    m : int
        Inputs (cables, and any load columns the plant was built with).
    """

    kind: str
    h: float

    @property
    def n(self) -> int: ...

    @property
    def nx(self) -> int: ...

    @property
    def n_internal(self) -> int: ...

    @property
    def m(self) -> int: ...

    def zero_state(self, k: int = 1) -> State:
        """Rest (the equilibrium) for ``k`` trajectories."""

    def initial_state(self, x0: np.ndarray) -> State:
        """The internal state of sampled states ``x0``, (2n,) or (2n, k)."""

    def step(self, state: State, U: np.ndarray) -> State:
        """One control period of every column with ``U`` ((m,) or (m, k), N) held."""

    def sample(self, state: State) -> np.ndarray:
        """The sampled states ``x = (v, q)``, (2n, k)."""

    def energy(self, state: State) -> np.ndarray:
        """Mechanical energy ``½vᵀMv + ½qᵀKq`` of every column, (k,), J."""

    def iterate(self, x0: np.ndarray, inputs: np.ndarray) -> Iterator[np.ndarray]:
        """Yield ``x_0, x_1, …, x_T`` ((2n, k) each) under ``inputs`` (T, m, k), N."""

    def simulate(self, x0: np.ndarray, inputs: np.ndarray,
                 progress: Callable[[str, float], None] | None = None) -> np.ndarray:
        """The sampled trajectories ``(T+1, 2n, k)`` under ``inputs`` (T, m, k), N."""

    def period_map(self, z: np.ndarray, u: np.ndarray | None = None) -> np.ndarray:
        """One period on the internal state vector ``z`` ((n_internal,) or (n_internal, k)),
        exactly linear in ``(z, u)``; ``u = None`` is the zero input."""

    def output_rows(self) -> tuple[sp.csr_matrix, sp.csr_matrix] | None:
        """``(C_m, C_t)`` on ``q`` when the plant carries them, else None."""

    def impulse_prefix(self, markov: np.ndarray, energy: np.ndarray,
                       state: State) -> ImpulsePrefix | None:
        """The impulse response a caller computed on this plant, as a prefix that stage
        ``simulate`` can continue (:class:`~softtrack_cli.model.plant.ImpulsePrefix`), or
        None when this plant's response is not continued.

        Parameters
        ----------
        markov : (J, p, m) float
            Outputs ``[C_m q; C_t q; W_rᵀ x]`` ``j = 1 … J`` periods after a unit pulse.
        energy : (J, m) float, J
        state : State
            ``m`` columns, the state after ``J`` periods.
        """
