"""Benchmark of stage ``reduce`` on a 100k-node trunk (method.md §2, §3): IRKA at r = 6.

Run: ``PYTHONPATH=. /work/venv/bin/python bench/bench_reduce_large.py`` (BLAS and OpenMP on one thread, as the CLI)
(options: ``--refine`` (default 4.4: about 99k nodes, 590k states), ``--order``,
``--budget`` (s, wall), ``--max-memory`` (GB), ``--irka-max-iter``, ``--prereduce``,
``--shifted-lu``; ``--help``).

Target: IRKA at r = 6 with the full-order H2 norm in under 5 minutes.

Default (``--prereduce on``): the two-step scheme of ``reduction/prereduce.py``. The impulse
response that gives the full H2 norm also keeps its displacement snapshots; their mass-POD
basis ``Φ`` pre-reduces the model (Galerkin, second-order structure kept), IRKA runs on the
small model with the H2 errors taken against the *full* impulse response, and the bases are
lifted (``V = V_0V_1``, ``W = W_0W_1``) to build the design model (ZOH, balanced) from the full
model. Printed per phase: wall time, peak RSS, and at the end the relative H2 error of the
final (backward-Euler projected) model against the full model and the pre-reduction's own.

``--prereduce off`` runs IRKA on the full model (one complex sparse LU per shift), as
described next; at 590k states its first shifted factorisation exceeded 14 GB.

The work runs in a child process that the parent ends after ``--budget`` seconds of wall
time (a sparse factorisation cannot be interrupted from Python), with an address-space
limit of ``--max-memory`` GB so that a factorisation that fills too much fails cleanly instead
of exhausting the shared machine. The child prints every figure as soon as it has it: the
build, the CHOLMOD factorisation of ``S`` (inside ``DiscreteSystem``), the full H2 norm by
impulse response (one solve with ``S`` per step), the modal start of IRKA (lowest modes of
``Kφ = ω²Mφ`` by CHOLMOD shift-invert, ``fem.modal.lowest_modes``), then each
shifted factorisation ``Z(σ) = σS − M + σh²/(σ−1) K`` (SuperLU, complex, see
``model/descriptor.py``) and each IRKA iteration. The parent prints the peak memory of the
child (``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss``) at the end, finished or not.

``--shifted-lu cholmod-ordering`` measures a proposed change to ``model/descriptor.py``
(not made there): ``Z(σ)`` has the symmetric sparsity pattern of ``S``, so CHOLMOD's
fill-reducing permutation of ``S`` (computed once) is applied to ``Z(σ)`` and SuperLU
factorises it in symmetric mode with that ordering (``permc_spec="NATURAL"``,
diagonal pivoting preferred), instead of COLAMD on the unsymmetric pattern. The default,
``library``, measures the code as it is.

The bench computes IRKA's modal start itself (the ``r/2`` modes of largest modal H2 norm among
the lowest ``2r``, as ``irka._initial_model``, with the same eigensolver
``fem.modal.lowest_modes``) and passes it as ``init``, so that its time is printed apart from
the iterations'.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time

from softtrack_cli.threads import thread_limits

#: Seconds between the parent's checks of the child.
POLL_S: float = 1.0

#: SuperLU diagonal pivot threshold of the ``cholmod-ordering`` variant: prefer the
#: diagonal (keeps the symmetric ordering) unless it is below this fraction of its column.
DIAG_PIVOT_THRESH: float = 0.1


def rss_gb() -> float:
    """Peak resident memory of this process so far (``ru_maxrss`` is KiB on Linux), GB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def say(t_start: float, msg: str) -> None:
    """Print one timestamped line (wall time since start, peak RSS), flushed at once."""
    print(f"[{time.perf_counter() - t_start:7.1f} s | peak {rss_gb():5.2f} GB] {msg}", flush=True)


# ---------------------------------------------------------------------------------------
# child: the work
# ---------------------------------------------------------------------------------------
def worker(args: argparse.Namespace) -> None:
    import numpy as np

    import softtrack_cli.model.descriptor as descriptor
    from softtrack_cli.fem.modal import lowest_modes
    from softtrack_cli.errors import NumericalError
    from softtrack_cli.linsolve import HAVE_CHOLMOD
    from softtrack_cli.reduction.irka import irka, modal_basis
    from softtrack_cli.reduction.norms import dense_h2_norm, impulse_response
    from softtrack_cli.reduction.projection import project_backward_euler, reduced_outputs

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

    t0 = time.perf_counter()
    say(t0, f"CHOLMOD available: {HAVE_CHOLMOD}; OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")
    if args.prereduce == "on":
        prereduced_run(args, t0)
        return

    # instrumentation only: time every shifted factorisation (descriptor.py is not changed)
    fact_times: list[float] = []
    original = descriptor._factorize_shifted

    def timed_factorize(Z):
        a = time.perf_counter()
        out = original(Z)
        fact_times.append(time.perf_counter() - a)
        say(t0, f"  shifted factorisation #{len(fact_times)} ({Z.dtype}, n = {Z.shape[0]}, nnz = {Z.nnz}): "
                f"{fact_times[-1]:.1f} s")
        return out

    descriptor._factorize_shifted = timed_factorize

    system, t_S = build_system(args, t0)
    model = system.model
    if args.shifted_lu == "cholmod-ordering":
        original = cholmod_ordered_lu(model.S(), t0)
    t_build = time.perf_counter() - t0

    a, c = time.perf_counter(), time.process_time()
    full = impulse_response(system)
    t_h2 = time.perf_counter() - a
    say(t0, f"full H2 norm {full.h2_norm:.6g}: {full.steps} steps, {t_h2:.1f} s wall "
            f"({time.process_time() - c:.1f} s CPU; {1e3 * t_h2 / full.steps:.0f} ms per step), "
            f"converged {full.converged}")

    r = args.order
    a = time.perf_counter()
    omega_sq, Phi = lowest_modes(model.K, model.M, max(2 * r, r // 2 + 2))
    frequencies_hz = np.sqrt(np.clip(omega_sq, 0.0, None)) / (2 * np.pi)
    scores = []
    for j in range(Phi.shape[1]):
        Vj = modal_basis(Phi[:, j : j + 1])
        Aj, Bj, _ = project_backward_euler(model, Vj, Vj)
        scores.append(dense_h2_norm(Aj, Bj, reduced_outputs(model, Vj, "all")))
    chosen = np.sort(np.argsort(scores)[::-1][: r // 2])
    V0 = modal_basis(Phi[:, chosen])
    A0, B0, _ = project_backward_euler(model, V0, V0)
    C0 = reduced_outputs(model, V0, "all")
    if r % 2:
        raise SystemExit("bench_reduce_large: use an even order (the modal start has r/2 mode pairs)")
    say(t0, f"modal start: modes {np.round(frequencies_hz[chosen], 2).tolist()} Hz "
            f"({time.perf_counter() - a:.1f} s)")

    it_marks = [time.perf_counter()]

    def progress(msg: str, frac: float) -> None:
        it_marks.append(time.perf_counter())
        say(t0, f"  {msg} (iteration {it_marks[-1] - it_marks[-2]:.1f} s)")

    a, c = time.perf_counter(), time.process_time()
    try:
        res = irka(system, r, init=(A0, B0, C0), full=full, max_iter=args.irka_max_iter, progress=progress)
    except (MemoryError, SystemError, RuntimeError, NumericalError) as exc:
        # SuperLU reports an exhausted address space as "Can't expand MemType" then SystemError
        say(t0, f"IRKA failed after {time.perf_counter() - a:.1f} s, in shifted factorisation "
                f"#{len(fact_times) + 1} (limit {args.max_memory:g} GB of address space): "
                f"{type(exc).__name__}: {exc}")
        say(t0, f"SUMMARY states {model.nx}; build {t_build:.1f} s (S factorisation {t_S:.1f} s); full H2 "
                f"{t_h2:.1f} s; IRKA failed; {len(fact_times)} shifted factorisations completed"
                + (f", mean {np.mean(fact_times):.1f} s" if fact_times else ""))
        raise SystemExit(3)
    t_irka = time.perf_counter() - a
    per_it = np.diff(it_marks)
    say(t0, f"IRKA r = {r}: {t_irka:.1f} s wall ({time.process_time() - c:.1f} s CPU), {res.iterations} "
            f"iterations ({res.stop_reason}), best at {res.best_iteration}, relative H2 error "
            f"{100 * res.h2_error:.3f} %")
    say(t0, f"SUMMARY states {model.nx}; build {t_build:.1f} s (S factorisation {t_S:.1f} s); full H2 "
            f"{t_h2:.1f} s; IRKA {t_irka:.1f} s; IRKA + full H2 {t_irka + t_h2:.1f} s (target 300 s); "
            f"per iteration {per_it.mean():.1f} s; {len(fact_times)} shifted factorisations, "
            f"mean {np.mean(fact_times):.1f} s")


def build_system(args: argparse.Namespace, t0: float):
    """Mesh, assemble, damping, outputs and the factorised descriptor model (timed)."""
    from softtrack_cli.fem.build import assemble_structure, model_from_structure
    from softtrack_cli.fem.modal import rayleigh_for_modes
    from softtrack_cli.mesh.trunk import TrunkParams, trunk_mesh
    from softtrack_cli.model.descriptor import DescriptorModel, DiscreteSystem

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from bench_reduce import MEASURED, TRACKED

    params = TrunkParams().refined(args.refine)
    a = time.perf_counter()
    mesh = trunk_mesh(params)
    say(t0, f"mesh: {len(mesh.nodes)} nodes, {len(mesh.tets)} tets ({time.perf_counter() - a:.1f} s)")
    a = time.perf_counter()
    st = assemble_structure(mesh, young_modulus=450e3, poisson_ratio=0.45, density=1070.0)
    say(t0, f"assemble K, M: n = {st.K.shape[0]} DOFs, nnz(K) = {st.K.nnz} ({time.perf_counter() - a:.1f} s)")
    a = time.perf_counter()
    a_m, a_k, _ = rayleigh_for_modes(st.K, st.M, 0.07)
    mech = model_from_structure(st, mesh, rayleigh_mass=a_m, rayleigh_stiffness=a_k, measured=MEASURED,
                                tracked=TRACKED, pretension=0.1, tension_min=0.0, tension_max=1.5)
    del st, mesh
    say(t0, f"Rayleigh damping (CHOLMOD shift-invert) and H, C: aM = {a_m:.3g}, aK = {a_k:.3g} "
            f"({time.perf_counter() - a:.1f} s)")
    a = time.perf_counter()
    model = DescriptorModel.from_mechanical(mech, 0.04)
    system = DiscreteSystem(model)
    t_S = time.perf_counter() - a
    say(t0, f"descriptor model, {model.nx} states; S factorised ({system._S_factor.backend}): {t_S:.1f} s")
    return system, t_S


def prereduced_run(args: argparse.Namespace, t0: float) -> None:
    """The default: full H2 norm with snapshots, pre-reduction, IRKA on the small model, lift."""
    import numpy as np

    from softtrack_cli.reduction.irka import irka
    from softtrack_cli.reduction.norms import h2_errors, impulse_response
    from softtrack_cli.reduction.prereduce import lift_irka, prereduce
    from softtrack_cli.reduction.projection import make_reduced_model, reduced_outputs

    system, t_S = build_system(args, t0)
    t_build = time.perf_counter() - t0

    a = time.perf_counter()
    snapshots: list = []
    full = impulse_response(system, "all", snapshots=snapshots)
    t_h2 = time.perf_counter() - a
    say(t0, f"full H2 norm {full.h2_norm:.6g}: {full.steps} steps, {t_h2:.1f} s wall "
            f"({1e3 * t_h2 / full.steps:.0f} ms per step), converged {full.converged}; kept "
            f"{sum(b.shape[1] for b in snapshots)} displacement snapshots")

    a = time.perf_counter()
    pre = prereduce(system, full, snapshots, rtol=args.prereduce_rtol)
    del snapshots
    t_pre = time.perf_counter() - a
    say(t0, f"pre-reduction: mass-POD basis {pre.k} of {pre.n_snapshots} directions ({2 * pre.k} states), "
            f"dropped snapshot energy {pre.dropped_energy:.1e}, ΦᵀMΦ − I {pre.orthonormality_error:.1e}, "
            f"its own relative H2 error {pre.h2_error.relative:.3e} ({t_pre:.1f} s)")

    r = args.order
    a = time.perf_counter()
    res = irka(pre.system, r, full=full, max_iter=args.irka_max_iter)
    t_irka = time.perf_counter() - a
    say(t0, f"IRKA r = {r} on the pre-reduced model: {t_irka:.2f} s, {res.iterations} iterations "
            f"({res.stop_reason}), best at {res.best_iteration}, H2 error vs the full model "
            f"{100 * res.h2_error:.4f} %")

    a = time.perf_counter()
    lifted = lift_irka(pre, res)
    be = make_reduced_model(system, lifted.V, lifted.W, "irka", design="backward-euler", coordinates="as-is")
    design = make_reduced_model(system, lifted.V, lifted.W, "irka", design="zoh", coordinates="balanced")
    # like with like: the backward-Euler projection against the backward-Euler full model
    err_be = h2_errors(system, [be], full=full, which="all")[0]
    t_lift = time.perf_counter() - a
    say(t0, f"lifted bases, design model (ZOH, balanced) from the full model: {t_lift:.1f} s; "
            f"max |A_r(full projection) − A_r(small)| {np.max(np.abs(be.A - res.A)):.1e}")
    C_all = reduced_outputs(system.model, lifted.V, "all")
    say(t0, f"FINAL relative H2 error vs the full model (backward-Euler projection, r = {r}): "
            f"{100 * err_be.relative:.4f} % (three-term check {100 * err_be.three_term_relative:.4f} %); "
            f"pre-reduction's own {pre.h2_error.relative:.2e}; design model spectral radius "
            f"{design.info['spectral_radius']:.4f}, ‖C V‖ {np.linalg.norm(C_all):.3g}")
    say(t0, f"SUMMARY states {system.nx}; build {t_build:.1f} s (S factorisation {t_S:.1f} s); full H2 "
            f"{t_h2:.1f} s; pre-reduction {t_pre:.1f} s; IRKA {t_irka:.2f} s; lift + design {t_lift:.1f} s; "
            f"full H2 + pre-reduction + IRKA + lift {t_h2 + t_pre + t_irka + t_lift:.1f} s (target 300 s); "
            f"H2 error {100 * err_be.relative:.4f} %")


def cholmod_ordered_lu(S, t0: float):
    """The proposed ``_factorize_shifted``: SuperLU of ``P Z Pᵀ`` in symmetric mode, with
    ``P`` CHOLMOD's fill-reducing permutation of ``S`` (``Z(σ)`` has the pattern of ``S``)."""
    import numpy as np
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla
    from sksparse.cholmod import analyze

    from softtrack_cli.errors import NumericalError
    from softtrack_cli.linsolve import Factor

    a = time.perf_counter()
    perm = analyze(sp.csc_matrix(S)).P()
    inv = np.empty_like(perm)
    inv[perm] = np.arange(perm.size)
    say(t0, f"CHOLMOD ordering of S for the shifted LUs: {time.perf_counter() - a:.1f} s")

    def factorize(Z):
        Zp = sp.csc_matrix(sp.csc_matrix(Z)[perm][:, perm])
        try:
            lu = spla.splu(Zp, permc_spec="NATURAL", diag_pivot_thresh=DIAG_PIVOT_THRESH,
                           options=dict(SymmetricMode=True))
        except RuntimeError as exc:
            raise NumericalError(f"shifted solve: sparse LU failed: {exc}") from exc
        dtype = np.dtype(np.complex128 if np.iscomplexobj(Zp.data) else np.float64)

        def solve(b):
            b = np.asarray(b, dtype=dtype if dtype == np.complex128 else np.result_type(b, float))
            return lu.solve(b[perm])[inv]

        return Factor(Z.shape, "splu", dtype, solve)

    return factorize


# ---------------------------------------------------------------------------------------
# parent: bounded run of the child
# ---------------------------------------------------------------------------------------
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--refine", type=float, default=4.4, help="TrunkParams().refined(factor)")
    parser.add_argument("--order", type=int, default=6)
    parser.add_argument("--irka-max-iter", type=int, default=60)
    parser.add_argument("--budget", type=float, default=900.0, help="wall-time limit of the run, s")
    parser.add_argument("--max-memory", type=float, default=14.0, help="address-space limit of the run, GB")
    parser.add_argument("--shifted-lu", choices=["library", "cholmod-ordering"], default="library",
                        help="with --prereduce off: shifted factorisations as descriptor.py does them, or "
                             "the proposed variant")
    parser.add_argument("--prereduce", choices=["on", "off"], default="on",
                        help="two-step scheme (default) or IRKA on the full model")
    parser.add_argument("--prereduce-rtol", type=float, default=1e-12, help="POD singular-value cut")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        limit = int(args.max_memory * 1024**3)
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        worker(args)
        return

    cmd = [sys.executable, os.path.abspath(__file__), "--worker", "--refine", str(args.refine), "--order",
           str(args.order), "--irka-max-iter", str(args.irka_max_iter), "--max-memory", str(args.max_memory), "--shifted-lu", args.shifted_lu,
           "--prereduce", args.prereduce, "--prereduce-rtol", str(args.prereduce_rtol)]
    t0 = time.perf_counter()
    child = subprocess.Popen(cmd)
    status = None
    while child.poll() is None:
        if time.perf_counter() - t0 > args.budget:
            child.kill()  # this process's own child, by its handle
            child.wait()
            status = f"stopped at the {args.budget:.0f} s budget"
            break
        time.sleep(POLL_S)
    if status is None:
        status = "finished" if child.returncode == 0 else "failed"
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024**2
    print(f"run {status} (exit code {child.returncode}) after {time.perf_counter() - t0:.1f} s wall; "
          f"peak memory of the run {peak:.2f} GB (ru_maxrss)", flush=True)


if __name__ == "__main__":
    with thread_limits():  # BLAS and OpenMP on one thread, as the command line runs
        main()
