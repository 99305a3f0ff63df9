"""Bound's excitations on the nonlinear robot: the corotational plant's trajectories reduced (§4, §10).

The modelling error ε of (4)–(7) is measured along full-order trajectories. On the linear
plants the sampled state is ``x = (v, q)``, ``q`` the displacement from the equilibrium at the
pretension, and the reduced state is ``x_r = W_rᵀ x``. On the corotational plant
(:mod:`softtrack_cli.simulate.nonlinear_plant`) the sampled state is the same quantity of the
nonlinear body, ``x = (v, u − u0)``, ``u0`` its equilibrium under the pretension and gravity,
so that the reduced state along a nonlinear trajectory is defined the same way::

    x_{r,k} = W_rᵀ (v_k, u_k − u0),     ρ_k = x_{r,k+1} − A_r x_{r,k} − B_r u_k        (7)

and ε, η and c follow from :func:`~softtrack_cli.bound.residual.modelling_error_bound`
unchanged: they then include what the linear model misses of the nonlinear body. For small
motions about ``u0`` the plant is the accurate linear plant of the tangent at ``u0`` (with
the filtered input jump), and η is the linear plant's. The outputs kept beside ``x_r`` are
those of the deformed body, measured from the equilibrium
(:meth:`~softtrack_cli.simulate.nonlinear_plant.CorotationalPlant.outputs_batch`), as the
robot's sensors would see them; ``‖x‖`` is the norm of the sampled state.

Parallel work. The trajectories are cut into fixed batches of :data:`BATCH_TRAJECTORIES`
columns (integrated together, one vectorised element pass); the cut depends on the number
of trajectories only, so the result does not depend on how many workers ran it. Batches run
in worker processes (``spawn``) that die with their parent
(:func:`softtrack_cli.processes.die_with_parent`); each worker builds the plant once, from
the body, the model and the equilibrium solved here. ``workers=0`` runs them in this process.

A batch whose Newton iteration fails stops the run: :class:`NonlinearBoundFailure` (exit 3)
names the trajectory, the time and the worst element.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import InputError, NumericalError
from ..reduction.types import ReducedModel
from .residual import ProjectedTrajectories

#: Trajectories integrated together in one task. Two: on the trunk each corner step soon
#: needs a matrix of its own (its refactorisations), so larger batches share little, and a
#: batch's memory (element states, the matrices of its columns and of their subdivided
#: substeps) grows with it: 8 corner steps together took 1.66 GB (method.md §10).
BATCH_TRAJECTORIES: int = 2

#: Default worker processes: the machine's cores, at most two (the shared two-core machines
#: this runs on; each worker holds its own plant and factorisations).
MAX_DEFAULT_WORKERS: int = 2

__all__ = ["NonlinearPlantSpec", "NonlinearBoundFailure", "default_workers", "batches",
           "simulate_projected_nonlinear", "BATCH_TRAJECTORIES"]


def default_workers() -> int:
    """``min(MAX_DEFAULT_WORKERS, os.cpu_count())``."""
    return max(1, min(MAX_DEFAULT_WORKERS, os.cpu_count() or 1))


class NonlinearBoundFailure(NumericalError):
    """The corotational plant failed on one of bound's trajectories (exit 3).

    Attributes
    ----------
    trajectory : int
        Index of the trajectory (column of the excitation).
    """

    def __init__(self, trajectory: int, message: str) -> None:
        super().__init__(f"trajectory {trajectory}: {message}")
        self.trajectory = int(trajectory)

    def __reduce__(self):
        return (_rebuild_failure, (self.trajectory, str(self)))


def _rebuild_failure(trajectory: int, text: str) -> NonlinearBoundFailure:
    exc = NonlinearBoundFailure.__new__(NonlinearBoundFailure)
    NumericalError.__init__(exc, text)
    exc.trajectory = int(trajectory)
    return exc


@dataclass(frozen=True, eq=False)
class NonlinearPlantSpec:
    """What a worker needs to build the corotational plant (all picklable).

    Attributes
    ----------
    body : CorotationalBody
    mech : MechanicalModel
        The linear model of the same mesh (mass, Rayleigh coefficients, pretension, output rows).
    h : float, s
    substeps : int
    rho_inf : float
    equilibrium : Equilibrium
        ``u0``, solved once by the caller.
    """

    body: object
    mech: object
    h: float
    substeps: int
    rho_inf: float
    equilibrium: object

    def build(self):
        """The :class:`~softtrack_cli.simulate.nonlinear_plant.CorotationalPlant`."""
        from ..simulate.nonlinear_plant import CorotationalPlant

        return CorotationalPlant.build(self.body, self.mech, self.h, substeps=self.substeps,
                                       rho_inf=self.rho_inf, equilibrium=self.equilibrium)


def batches(k: int, size: int = BATCH_TRAJECTORIES) -> list[slice]:
    """The fixed cut of ``k`` trajectories into batches of ``size`` (the last may be shorter)."""
    return [slice(j, min(k, j + size)) for j in range(0, k, size)]


#: The plant of this worker process (built once by :func:`_init_worker`).
_WORKER_PLANT = None


def _init_worker(parent_pid: int, spec: NonlinearPlantSpec) -> None:
    import signal

    from ..processes import die_with_parent
    from ..threads import thread_limits

    die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and ends the workers
    limits = thread_limits()
    limits.__enter__()  # one BLAS thread for the worker's life, as the command line
    global _WORKER_PLANT
    _WORKER_PLANT = spec.build()


def _run_batch(plant, U: np.ndarray, Wt: np.ndarray, first: int) -> dict:
    """Integrate the columns of ``U`` (T, m, kb) and reduce them (plain arrays back)."""
    from ..simulate.nonlinear_plant import NewtonFailure

    T, _, kb = U.shape
    r = Wt.shape[0]
    xr = np.empty((T + 1, r, kb))
    norm = np.empty((T + 1, kb))
    ym = np.empty((T + 1, plant.p_m, kb))
    yt = np.empty((T + 1, plant.p_t, kb))
    before = plant.stepper.stats.as_dict()
    cpu0 = time.process_time()
    try:
        for t, (x, y_m, y_t) in enumerate(plant.iterate(U)):
            xr[t] = Wt @ x
            norm[t] = np.linalg.norm(x, axis=0)
            ym[t], yt[t] = y_m, y_t
    except NewtonFailure as exc:  # its column is the batch's: name the sweep's trajectory instead
        raise NonlinearBoundFailure(first + exc.column, (
            f"Newton's iteration did not converge at t = {exc.time:.4f} s (relative residual {exc.residual:.3e}); "
            f"worst element {exc.element}: {exc.detail}")) from None
    after = plant.stepper.stats.as_dict()
    stats = {key: after[key] - before[key] for key in ("substeps", "iterations", "refactorisations",
                                                       "line_searches", "subdivisions")}
    stats["max_iterations"] = after["max_iterations"]
    return {"xr": xr, "norm": norm, "ym": ym, "yt": yt, "stats": stats, "cpu_s": time.process_time() - cpu0}


def _worker_batch(U: np.ndarray, Wt: np.ndarray, first: int) -> dict:
    return _run_batch(_WORKER_PLANT, U, Wt, first)


def simulate_projected_nonlinear(
    spec: NonlinearPlantSpec,
    inputs: np.ndarray,
    reduced: ReducedModel,
    *,
    workers: int | None = None,
    batch_size: int = BATCH_TRAJECTORIES,
    progress: Callable[[str, float], None] | None = None,
) -> tuple[ProjectedTrajectories, dict]:
    """Bound's trajectories on the corotational plant, reduced as on the linear plant (module notes).

    Parameters
    ----------
    spec : NonlinearPlantSpec
    inputs : (T, m, k) float, N
        Cable inputs ``λ − λ0`` from rest (the equilibrium ``u0``).
    reduced : ReducedModel
        ``W_r`` (2n, r): ``x_r = W_rᵀ (v, u − u0)``.
    workers : int ≥ 0 or None
        Worker processes; 0 runs every batch in this process; None: :func:`default_workers`.
    batch_size : int ≥ 1
        Trajectories per batch (the cut, and so the result, does not depend on ``workers``).
    progress : callable(str, float) or None

    Returns
    -------
    projected : ProjectedTrajectories
        ``reduced_states``, ``state_norm``, and the deformed body's ``measured`` and
        ``tracked`` outputs; ``impulse`` None.
    stats : dict
        Work summed over the batches (column-substeps, Newton iterations, refactorisations,
        line searches, subdivided substeps; the most iterations of one substep),
        ``workers``, ``batches``, ``batch_size``, and ``batch_cpu_s`` (the CPU seconds of
        each batch in its process: a timing, which varies from run to run).

    Raises
    ------
    NonlinearBoundFailure
        Newton's iteration failed on a trajectory (exit 3).
    InputError
        ``inputs`` or ``W_r`` do not fit the plant.
    """
    U = np.asarray(inputs, dtype=float)
    if U.ndim == 2:
        U = U[:, :, None]
    m = int(spec.mech.m)
    if U.ndim != 3 or U.shape[1] != m or U.shape[0] < 1 or U.shape[2] < 1:
        raise InputError(f"bound: inputs must have shape (T, m={m}, k) with T, k ≥ 1, got {np.shape(inputs)}")
    Wt = np.ascontiguousarray(np.asarray(reduced.W, dtype=float).T)
    if Wt.shape[1] != 2 * int(spec.mech.n):
        raise InputError(f"bound: the reduced model's W has {Wt.shape[1]} rows, the plant has 2n = {2 * spec.mech.n}")
    if isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 1:
        raise InputError(f"bound: batch_size must be an integer ≥ 1, got {batch_size!r}")
    T, _, k = U.shape
    cuts = batches(k, int(batch_size))
    workers = default_workers() if workers is None else int(workers)
    workers = min(workers, len(cuts))
    results: list[dict | None] = [None] * len(cuts)
    done = 0

    def report(i: int) -> None:
        nonlocal done
        done += cuts[i].stop - cuts[i].start
        if progress is not None:
            progress("bound: nonlinear plant", done / k)

    if workers <= 0:
        plant = spec.build()
        for i, cut in enumerate(cuts):
            results[i] = _run_batch(plant, U[:, :, cut], Wt, cut.start)
            report(i)
    else:
        _in_pool(spec, U, Wt, cuts, workers, results, report)
    r = Wt.shape[0]
    p_m = results[0]["ym"].shape[1]
    p_t = results[0]["yt"].shape[1]
    xr = np.empty((T + 1, r, k))
    norm = np.empty((T + 1, k))
    ym = np.empty((T + 1, p_m, k))
    yt = np.empty((T + 1, p_t, k))
    stats = {"substeps": 0, "iterations": 0, "refactorisations": 0, "line_searches": 0, "subdivisions": 0,
             "max_iterations": 0}
    for cut, res in zip(cuts, results):
        xr[:, :, cut], norm[:, cut], ym[:, :, cut], yt[:, :, cut] = res["xr"], res["norm"], res["ym"], res["yt"]
        for key, value in res["stats"].items():
            stats[key] = max(stats[key], value) if key == "max_iterations" else stats[key] + value
    stats.update(workers=int(workers), batches=len(cuts), batch_size=int(batch_size))
    stats["batch_cpu_s"] = [float(res["cpu_s"]) for res in results]  # timing, not a result
    return ProjectedTrajectories(xr, U, norm, ym, yt, float(reduced.h)), stats


def _in_pool(spec, U, Wt, cuts, workers, results, report) -> None:
    """Run the batches on ``workers`` spawned processes that die with this one."""
    import multiprocessing
    import signal
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    from ..errors import ResourceError
    from ..processes import signal_processes, worker_processes

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_init_worker, initargs=(os.getpid(), spec))
    clean = False
    try:
        pending = {pool.submit(_worker_batch, U[:, :, cut], Wt, cut.start): i for i, cut in enumerate(cuts)}
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                i = pending.pop(future)
                try:
                    results[i] = future.result()
                except BrokenProcessPool:
                    raise ResourceError(
                        "bound: a worker process of the nonlinear plant ended abruptly (killed by a signal, or "
                        "by the system for want of memory); nothing was written") from None
                report(i)
        clean = True
    finally:
        if clean:
            pool.shutdown(wait=True)
        else:  # a failure, Ctrl-C or SIGTERM: end the workers now rather than wait for their batches
            processes = worker_processes(pool)
            pool.shutdown(wait=False, cancel_futures=True)
            signal_processes(processes, signal.SIGKILL)
