"""The plants the designed loop runs on (method.md §8).

Each satisfies :class:`LoopPlant`, what
:func:`~softtrack_cli.simulate.closed_loop.simulate_closed_loop` needs: a rest state, one
period under a held input and an external force, the outputs, and the reduced state when it
has a basis.

:class:`FullOrderPlant` is the robot: the accurate generalised-α integration of the
full M, D, K (default, :class:`~softtrack_cli.model.plant.AccuratePlant`) or the paper's
backward-Euler descriptor model (option); an external force enters exactly like ``Hᵀu``,
as extra input columns ``[H; (L_f B_F)ᵀ]`` (:mod:`softtrack_cli.model.loads`).
:class:`ImpulseResponsePlant` is the same full-order plant started at rest, run as the
convolution with its sampled impulse responses (computed once by the stepper, every mode
kept, truncated when their energy has decayed to ``IMPULSE_TOL²``): one period then costs a
small dense product instead of ``substeps`` sparse solves, which is what lets many scenarios
of 10 s run hundreds of times faster than real time. :class:`ReducedPlant` is the reduced
model itself (a check of the loop's wiring: the run must match the linear loop prediction
exactly).
"""

from __future__ import annotations

from typing import Callable, Protocol

import numpy as np
import scipy.sparse as sp

# defaults the config shares, each with its reason: softtrack_cli/defaults.py
from ..defaults import IMPULSE_TOL
from ..errors import InputError
from ..fem.types import MechanicalModel
from ..model.loads import FORCE_SPAN_RTOL, first_load_period, force_coordinates
from ..model.plant import ImpulsePrefix, PlantState, mechanical_energy
from ..model.simulator import Simulator
from ..reduction.types import ReducedModel

#: Sampling the impulse responses reports progress every this many periods.
IMPULSE_PROGRESS_EVERY = 25

#: Default longest impulse response, in periods (200 s at 25 Hz): a 1 % damped 1 Hz mode
#: decays to 1e-9 in 330 s, beyond this; such a plant is refused, not truncated.
IMPULSE_MAX_PERIODS = 5000


class LoopPlant(Protocol):
    """What :func:`~softtrack_cli.simulate.closed_loop.simulate_closed_loop` needs of a plant."""

    h: float
    m: int
    p_m: int
    p_t: int
    n_force: int
    force_basis: np.ndarray  # (3, n_force): the force directions it carries

    def initial(self):
        """The rest state."""

    def step(self, state, u: np.ndarray, force: np.ndarray | None):
        """One period ``h`` with ``u`` (m,) N held and the external force (3,) N."""

    def outputs(self, state) -> tuple[np.ndarray, np.ndarray]:
        """``(y_m, y_t)`` of a state, (p_m,), (p_t,)."""

    def reduced_state(self, state) -> np.ndarray | None:
        """``x_r = W_rᵀ x`` (r,), or None when the plant has no reduced basis."""


class FullOrderPlant:
    """The full-order robot: accurate (generalised-α, default) or backward Euler (option).

    Build it with :meth:`accurate` or :meth:`backward_euler`. The state is the internal state
    of the integrator; the outputs act on ``q``.

    Parameters
    ----------
    stepper : Simulator
        :class:`~softtrack_cli.model.plant.AccuratePlant` or
        :class:`~softtrack_cli.model.descriptor.DiscreteSystem`, built with the input matrix
        ``[H; (L_f B_F)ᵀ]`` (m + n_force rows).
    C_m : (p_m, n) sparse
    C_t : (p_t, n) sparse
    m : int
        Cables (the first ``m`` inputs of ``stepper``).
    W : (2n, r) float or None
        Effective left basis of the reduced model, for ``x_r = Wᵀ x`` (the manifold check).
    kind : {"accurate", "backward-euler"}
    force_basis : (3, n_force) float or None
        ``B_F``: the force directions of the load columns (None: the first ``n_force``
        coordinate axes, i.e. ``I_3`` for a 3-column load).
    """

    def __init__(self, stepper: Simulator, C_m, C_t, m: int, W: np.ndarray | None, kind: str,
                 M=None, K=None, force_basis: np.ndarray | None = None) -> None:
        self.stepper = stepper
        self.M = None if M is None else sp.csr_matrix(M)
        self.K = None if K is None else sp.csr_matrix(K)
        self.C_m = sp.csr_matrix(C_m)
        self.C_t = sp.csr_matrix(C_t)
        self.m = int(m)
        self.n = self.C_m.shape[1]
        self.h = float(stepper.h)
        self.n_force = int(stepper.m - m)
        if force_basis is None:
            force_basis = np.eye(3)[:, :self.n_force]
        self.force_basis = np.asarray(force_basis, float).reshape(3, -1)
        if self.force_basis.shape[1] != self.n_force:
            raise InputError(f"force_basis has {self.force_basis.shape[1]} columns, the plant "
                             f"{self.n_force} load inputs")
        self.kind = kind
        if W is not None:
            W = np.asarray(W, float)
            if W.shape[0] != 2 * self.n:
                raise InputError(f"reduced basis W has {W.shape[0]} rows, the plant has 2n = {2 * self.n}")
        self.W = W
        self.p_m, self.p_t = self.C_m.shape[0], self.C_t.shape[0]

    @staticmethod
    def _input_matrix(mech: MechanicalModel, load, force_basis) -> tuple[sp.csr_matrix, np.ndarray]:
        """``[H; (L_f B_F)ᵀ]`` and ``B_F`` (3, q)."""
        if load is None:
            if force_basis is not None and np.asarray(force_basis).size:
                raise InputError("force_basis needs a load matrix (load=)")
            return sp.csr_matrix(mech.H), np.zeros((3, 0))
        load = sp.csr_matrix(load)
        if load.shape != (mech.n, 3):
            raise InputError(f"push load matrix has shape {load.shape}, expected (n, 3) = ({mech.n}, 3)")
        if force_basis is None:
            basis = np.eye(3)
        else:
            basis = np.asarray(force_basis, float).reshape(3, -1)
            if not np.allclose(basis.T @ basis, np.eye(basis.shape[1]), rtol=0, atol=FORCE_SPAN_RTOL):
                raise InputError("force_basis must have orthonormal columns (force_directions)")
        if basis.shape[1] == 0:
            return sp.csr_matrix(mech.H), basis
        columns = load if basis.shape[1] == 3 and np.array_equal(basis, np.eye(3)) else load @ sp.csr_matrix(basis)
        return sp.vstack([sp.csr_matrix(mech.H), sp.csr_matrix(columns).T], format="csr"), basis

    @classmethod
    def accurate(cls, mech: MechanicalModel, h: float, *, substeps: int | None = None,
                 rho_inf: float | None = None, backend: str = "auto", load=None,
                 force_basis: np.ndarray | None = None, W: np.ndarray | None = None,
                 threads: int | None = None, input_jump: str | None = None) -> "FullOrderPlant":
        """The accurate plant (method.md §8): generalised-α, ``substeps`` per period, ZOH.

        Parameters
        ----------
        mech : MechanicalModel
        h : float, s
            Control period.
        substeps, rho_inf : optional
            Defaults of :mod:`softtrack_cli.model.plant`.
        backend : {"auto", "cholmod", "cvxopt", "splu"}
        load : (n, 3) sparse or None
            Load matrix of the external force (:func:`~softtrack_cli.model.loads.point_load`,
            :func:`~softtrack_cli.model.loads.region_load`).
        force_basis : (3, q) float or None
            ``B_F``, orthonormal: only the load directions ``L_f B_F`` become inputs
            (:func:`~softtrack_cli.model.loads.force_directions` of the run's forces). None: all three.
        W : (2n, r) float or None
            Reduced basis for ``x_r = Wᵀ x``.
        threads : int or None
            Threads of the stepper (:class:`~softtrack_cli.model.plant.AccuratePlant`).
        input_jump : {"exact", "filtered"} or None
            The acceleration jump at a period boundary (default
            :data:`~softtrack_cli.model.plant.DEFAULT_INPUT_JUMP`).
        """
        from ..model.plant import DEFAULT_INPUT_JUMP, DEFAULT_RHO_INF, DEFAULT_SUBSTEPS, AccuratePlant

        B_in, basis = cls._input_matrix(mech, load, force_basis)
        stepper = AccuratePlant(
            mech.M, mech.D, mech.K, B_in, h,
            substeps=DEFAULT_SUBSTEPS if substeps is None else substeps,
            rho_inf=DEFAULT_RHO_INF if rho_inf is None else rho_inf, backend=backend,
            rayleigh=(mech.rayleigh_mass, mech.rayleigh_stiffness), threads=threads,
            input_jump=DEFAULT_INPUT_JUMP if input_jump is None else input_jump)
        return cls(stepper, mech.C_m, mech.C_t, mech.m, W, "accurate", M=mech.M, K=mech.K,
                   force_basis=basis)

    @classmethod
    def backward_euler(cls, mech: MechanicalModel, h: float, *, scheme: str = "exact",
                       backend: str = "auto", load=None, force_basis: np.ndarray | None = None,
                       W: np.ndarray | None = None) -> "FullOrderPlant":
        """The design model as the plant: backward Euler at ``h`` (method.md §2; an option)."""
        from ..model.descriptor import DescriptorModel, DiscreteSystem

        B_in, basis = cls._input_matrix(mech, load, force_basis)
        model = DescriptorModel(M=mech.M, K=mech.K, D=mech.D, H=B_in,
                                C_m=mech.C_m, C_t=mech.C_t, h=h, scheme=scheme)
        return cls(DiscreteSystem(model, backend=backend), mech.C_m, mech.C_t, mech.m, W,
                   "backward-euler", M=mech.M, K=mech.K, force_basis=basis)

    def close(self) -> None:
        """Stop the stepper's worker threads, if it has any."""
        close = getattr(self.stepper, "close", None)
        if close is not None:
            close()

    def initial(self):
        """The rest state."""
        return self.stepper.zero_state(1)

    def _augmented(self, u: np.ndarray, force: np.ndarray | None) -> np.ndarray:
        u = np.asarray(u, float).reshape(-1)
        c = force_coordinates(self.force_basis, force, "plant step")
        return np.concatenate([u, c])[:, None]

    def step(self, state, u: np.ndarray, force: np.ndarray | None = None):
        """One control period: ``substeps`` solves with ``S_α`` (accurate) or one with ``S``."""
        U = self._augmented(u, force)
        return self.stepper.step(state, U)

    def _q(self, state) -> np.ndarray:
        return self.stepper.sample(state)[self.n:, 0]

    def outputs(self, state) -> tuple[np.ndarray, np.ndarray]:
        """``(C_m q, C_t q)``, m (and the units of the cable rows)."""
        q = self._q(state)
        return self.C_m @ q, self.C_t @ q

    def sampled(self, state) -> np.ndarray:
        """``x = (v, q)``, (2n,)."""
        return self.stepper.sample(state)[:, 0].copy()

    def reduced_state(self, state) -> np.ndarray | None:
        """``x_r = W_rᵀ x`` (r,) or None without a basis."""
        if self.W is None:
            return None
        return self.W.T @ self.sampled(state)


class ImpulseResponsePlant:
    """The full-order plant started at rest, through its sampled impulse response.

    The plant is linear and time invariant and every scenario starts at rest, so its outputs
    at the samples are exactly the discrete convolution ::

        y_k = Σ_{j=1}^{k} Y_j w_{k−j},     w = (u, B_Fᵀ F) ∈ R^{m + n_force},

    with the Markov parameters ``Y_j`` of the *full-order* stepper (accurate generalised-α
    with ZOH, or backward Euler): ``Y_j`` are the outputs ``[C_m; C_t; W_rᵀ]`` of the sampled
    state ``j`` periods after a unit input held over the first period. They are computed
    once (one simulation with ``m + n_force`` columns, which share every solve) until the
    energy ``½vᵀMv + ½qᵀKq`` of every column has fallen below ``tol²`` times its largest
    value: the responses are then truncated at ``J`` periods, an output error of the order of
    ``tol`` times the peak response per unit input (:attr:`tail`). This is not a reduction:
    every mode of the full model is in ``Y_j`` (nothing is projected), and one period costs a
    product with a (p, J (m + n_force)) matrix instead of ``substeps`` sparse solves.

    When the runs are known in advance, the responses are needed only over them: a run of
    ``T`` periods uses ``Y_1 … Y_T``, and a load that starts at period ``k₀`` uses its
    column's ``Y_j`` up to ``j = T − k₀`` only. :meth:`from_plant` then stops at those
    horizons (no truncation error inside them) and the plant refuses a run beyond them.

    Build it with :meth:`from_plant`. The state is the history of the inputs, most recent
    first, (J, m + n_force).
    """

    def __init__(self, markov: np.ndarray, C_m, C_t, m: int, n_force: int, h: float,
                 kind: str, tail: float, force_basis: np.ndarray | None = None,
                 horizon: int | None = None, load_horizon: int | None = None) -> None:
        self.C_m, self.C_t = sp.csr_matrix(C_m), sp.csr_matrix(C_t)
        p_m, p_t = self.C_m.shape[0], self.C_t.shape[0]
        self.markov = np.asarray(markov, float)  # (J, p, n_in)
        J, p, n_in = self.markov.shape
        self._flat = np.ascontiguousarray(self.markov.transpose(1, 0, 2).reshape(p, J * n_in))
        self.p_m, self.p_t, self.m, self.n_force = int(p_m), int(p_t), int(m), int(n_force)
        self.r = p - p_m - p_t
        self.h = float(h)
        self.kind = kind
        self.tail = float(tail)
        self.force_basis = (np.eye(3)[:, :self.n_force] if force_basis is None
                            else np.asarray(force_basis, float).reshape(3, -1))
        if self.force_basis.shape[1] != self.n_force:
            raise InputError(f"force_basis has {self.force_basis.shape[1]} columns, the impulse "
                             f"responses {self.n_force} load inputs")
        self.horizon = None if horizon is None else int(horizon)
        self.load_horizon = None if load_horizon is None else int(load_horizon)

    def check_run(self, T: int, forces: np.ndarray) -> None:
        """Refuse (InputError) a run the sampled responses do not cover (class notes).

        Parameters
        ----------
        T : int
            Periods of the run.
        forces : (T, 3) float, N
            The external force at each period.
        """
        if self.horizon is not None and T > self.horizon:
            raise InputError(f"impulse-response plant: a run of {T} periods is longer than the "
                             f"{self.horizon} its responses were sampled for")
        k0 = first_load_period(forces)
        if k0 is not None and self.load_horizon is not None and T - k0 > self.load_horizon:
            raise InputError(f"impulse-response plant: the load acts {T - k0} periods before "
                             f"the run ends, its responses were sampled for {self.load_horizon}")

    @property
    def periods(self) -> int:
        """``J``: periods of impulse response kept."""
        return self.markov.shape[0]

    @classmethod
    def from_plant(cls, plant: FullOrderPlant, *, tol: float = None, max_periods: int = None,
                   start: ImpulsePrefix | None = None, horizon: int | None = None,
                   load_horizon: int | None = None,
                   progress: Callable[[str, float], None] | None = None) -> "ImpulseResponsePlant":
        """Sample the impulse responses of a :class:`FullOrderPlant` (class notes).

        Parameters
        ----------
        plant : FullOrderPlant
        tol : float
            Truncation: stop when ``sqrt(E_J / max_j E_j) ≤ tol`` for every input column
            still sampled (default :data:`IMPULSE_TOL`).
        max_periods : int
            Refuse (NumericalError) a plant whose response has not decayed by then (default
            :data:`IMPULSE_MAX_PERIODS`).
        start : ImpulsePrefix or None
            The cable columns' response over their first ``J₀`` periods, as stage ``bound``
            computed it on the same accurate plant (same model, basis ``W_r``, ``substeps``
            and ``ρ∞``). Those periods are read from it, not recomputed: only the load
            columns are stepped until ``J₀``, then every column from the prefix's final
            state. The result is the same as without it, to rounding (the columns of a
            linear plant do not interact). None: every column from rest.
        horizon : int or None
            The longest run the plant will be used for, periods: no response is sampled
            beyond it (None: until the decay).
        load_horizon : int or None
            The most periods between a load's first nonzero sample and the end of its run:
            the load columns are sampled that far only (None: as the cables).
        progress : callable or None

        Returns
        -------
        ImpulseResponsePlant
        """
        from ..errors import NumericalError

        tol = IMPULSE_TOL if tol is None else float(tol)
        max_periods = IMPULSE_MAX_PERIODS if max_periods is None else int(max_periods)
        if not 0.0 < tol < 1.0:
            raise InputError(f"impulse-response tolerance must lie in (0, 1), got {tol}")
        for name, value in (("horizon", horizon), ("load_horizon", load_horizon)):
            if value is not None and (isinstance(value, bool) or int(value) != value or value < 0):
                raise InputError(f"impulse-response {name} must be an integer ≥ 0, got {value!r}")
        if plant.M is None or plant.K is None:
            raise InputError("the impulse-response plant needs the plant's M and K (energy)")
        n, m, n_in = plant.n, plant.m, plant.m + plant.n_force
        W = plant.W
        p = plant.p_m + plant.p_t + (0 if W is None else W.shape[1])
        accurate = plant.kind == "accurate"
        if start is not None:
            _check_prefix(start, plant, p)
        J0 = 0 if start is None else start.periods
        # the last period each column is sampled for
        last = np.full(n_in, max_periods if horizon is None else min(int(horizon), max_periods))
        if load_horizon is not None:
            last[m:] = np.minimum(last[m:], int(load_horizon))
        # the columns being stepped: all from rest, or the load columns until the prefix ends
        cols = np.arange(n_in) if start is None else np.arange(m, n_in)
        state = plant.stepper.zero_state(cols.size)
        markov = []
        e_max = np.zeros(n_in)
        eye = np.eye(n_in)
        ratio, decayed = 1.0, False
        for j in range(1, int(last.max(initial=0)) + 1):
            if j == J0 + 1 and start is not None:  # join the cable columns where bound left them
                state = _join_states(start.state, state)
                cols = np.concatenate([np.arange(m), cols])
            keep = last[cols] >= j
            if not keep.all():  # columns past their horizon are no longer needed
                state, cols = _select_columns(state, keep, accurate), cols[keep]
            y = np.zeros((p, n_in))
            energy = np.zeros(n_in)
            if cols.size:
                U = eye[:, cols] if j == 1 else np.zeros((n_in, cols.size))
                state = plant.stepper.step(state, U)
                v, q = (state.v, state.q) if accurate else (state[:n], state[n:])
                y[:, cols] = _impulse_rows(plant, v, q)
                energy[cols] = mechanical_energy(plant.M, plant.K, v, q)
            if j <= J0:
                y[:, :m] = start.markov[j - 1]
                energy[:m] = start.energy[j - 1]
            markov.append(y)
            e_max = np.maximum(e_max, energy)
            live = last >= j
            ratio = float(np.sqrt(np.max(energy[live] / np.maximum(e_max[live], np.finfo(float).tiny))))
            if progress is not None and j % IMPULSE_PROGRESS_EVERY == 0:
                progress(f"impulse response, energy ratio {ratio:.1e}", min(1.0, np.log(ratio) / np.log(tol)))
            if ratio <= tol:
                decayed = True
                break
        if not decayed and (horizon is None or int(horizon) > max_periods):
            raise NumericalError(
                f"impulse response of the {plant.kind} plant has not decayed to {tol:g} in "
                f"{max_periods} periods ({max_periods * plant.h:g} s; energy ratio {ratio:.2e}): "
                "is the plant undamped? Raise max_periods or simulate with the stepped plant")
        Y = np.stack(markov) if markov else np.zeros((0, p, n_in))
        # cut by the decay: the tail's output error; cut by the horizons: none within them
        tail = ratio * float(np.abs(Y).max()) if decayed and Y.size else 0.0
        return cls(Y, plant.C_m, plant.C_t, plant.m, plant.n_force, plant.h, plant.kind, tail,
                   force_basis=plant.force_basis, horizon=horizon, load_horizon=load_horizon)

    def initial(self) -> np.ndarray:
        """Rest: no past input."""
        return np.zeros(self.markov.shape[::2])

    def step(self, state: np.ndarray, u: np.ndarray, force: np.ndarray | None = None) -> np.ndarray:
        """Push ``(u, F)`` onto the input history."""
        new = np.empty_like(state)
        new[1:] = state[:-1]
        new[0, :self.m] = u
        new[0, self.m:] = force_coordinates(self.force_basis, force, "plant step")
        return new

    def _all(self, state: np.ndarray) -> np.ndarray:
        return self._flat @ state.reshape(-1)

    def outputs(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(y_m, y_t)`` by the convolution."""
        y = self._all(state)
        return y[:self.p_m], y[self.p_m:self.p_m + self.p_t]

    def reduced_state(self, state: np.ndarray) -> np.ndarray | None:
        """``W_rᵀ x`` by the convolution, or None when the plant had no basis."""
        if self.r == 0:
            return None
        return self._all(state)[self.p_m + self.p_t:]


def _check_prefix(start: ImpulsePrefix, plant: FullOrderPlant, p: int) -> None:
    """Refuse (InputError) a prefix that cannot be the cable columns of ``plant``."""
    if plant.kind != "accurate":
        raise InputError("an impulse-response prefix continues the accurate plant only, "
                         f"not the {plant.kind} plant")
    stepper = plant.stepper
    if (start.substeps, start.rho_inf) != (stepper.substeps, stepper.rho_inf):
        raise InputError(
            f"the impulse-response prefix was computed with {start.substeps} substeps and ρ∞ = "
            f"{start.rho_inf:g}, the plant has {stepper.substeps} and {stepper.rho_inf:g}")
    if start.m != plant.m or start.markov.shape[1] != p:
        raise InputError(
            f"the impulse-response prefix has {start.m} inputs and {start.markov.shape[1]} output rows, "
            f"the plant {plant.m} cables and {p} rows [C_m; C_t; W_rᵀ]")
    if start.state.v.shape[0] != plant.n:
        raise InputError(f"the impulse-response prefix's state has {start.state.v.shape[0]} DOFs, "
                         f"the plant {plant.n}")


def _impulse_rows(plant: FullOrderPlant, v: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``[C_m q; C_t q; W_rᵀ x]`` of sampled states (the rows of the Markov parameters)."""
    n = plant.n
    out = [np.asarray(plant.C_m @ q), np.asarray(plant.C_t @ q)]
    if plant.W is not None:
        out.append(plant.W[:n].T @ v + plant.W[n:].T @ q)
    return np.vstack(out)


def _select_columns(state, keep: np.ndarray, accurate: bool):
    """The columns ``keep`` (a boolean mask) of a plant state."""
    if accurate:
        return PlantState(*(np.asfortranarray(a[:, keep]) for a in (state.v, state.q, state.a_free)))
    return state[:, keep]


def _join_states(first: PlantState, second: PlantState) -> PlantState:
    """The columns of ``first`` then ``second``, Fortran-ordered as the plant keeps them."""
    return PlantState(*(np.asfortranarray(np.hstack([a, b]))
                        for a, b in ((first.v, second.v), (first.q, second.q), (first.a_free, second.a_free))))


class ReducedPlant:
    """The reduced model as the plant: ``x_r⁺ = A_r x_r + B_r u + B_f F``, ``y = C_r x_r``.

    Parameters
    ----------
    reduced : ReducedModel
    force_input : (r, 3) float or None
        ``B_f``, the reduced input matrix of the external force (None: no force).
    """

    def __init__(self, reduced: ReducedModel, force_input: np.ndarray | None = None) -> None:
        self.reduced = reduced
        self.A, self.B = np.asarray(reduced.A, float), np.asarray(reduced.B, float)
        self.Cm, self.Ct = np.asarray(reduced.C_m, float), np.asarray(reduced.C_t, float)
        self.C_m, self.C_t = self.Cm, self.Ct
        self.h = float(reduced.h)
        self.m = self.B.shape[1]
        self.p_m, self.p_t = self.Cm.shape[0], self.Ct.shape[0]
        self.B_f = None if force_input is None else np.asarray(force_input, float)
        if self.B_f is not None and self.B_f.shape[0] != reduced.r:
            raise InputError(f"force_input must have {reduced.r} rows, got {self.B_f.shape}")
        self.n_force = 0 if self.B_f is None else self.B_f.shape[1]
        self.force_basis = np.eye(3)[:, :self.n_force]

    def initial(self) -> np.ndarray:
        """Rest."""
        return np.zeros(self.A.shape[0])

    def step(self, state: np.ndarray, u: np.ndarray, force: np.ndarray | None = None) -> np.ndarray:
        """``A_r x_r + B_r u (+ B_f F)``."""
        out = self.A @ state + self.B @ u
        if force is not None and np.any(force):
            if self.B_f is None:
                raise InputError("this reduced plant has no force input: pass force_input=")
            out = out + self.B_f @ force
        return out

    def outputs(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(C_m x_r, C_t x_r)``."""
        return self.Cm @ state, self.Ct @ state

    def reduced_state(self, state: np.ndarray) -> np.ndarray:
        """The state itself."""
        return state.copy()

