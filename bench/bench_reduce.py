"""Benchmark of stage ``reduce`` on the default trunk (method.md §3, Table I analogue).

Run: ``PYTHONPATH=. /work/venv/bin/python bench/bench_reduce.py`` (BLAS and OpenMP on one thread, as the CLI)
(options: ``--orders``, ``--modes``, ``--pymor auto|full|coarse|off``, ``--pymor-refine``,
``--pymor-budget``, ``--prereduce on|off``; ``--help``).

With ``--prereduce on`` (default) IRKA and BT run on the pre-reduced model of
``reduction/prereduce.py`` (its own H2 error is printed) and their bases are lifted to the full
model; every error is against the full impulse response.

Prints the size of the model, the full-order H2 norm (time, steps), IRKA at r = 6, the
Table I analogue for IRKA (backward-Euler design against the backward-Euler full model; and
the zero-order-hold design of the same bases against the same full model, the plateau
hypothesis of method.md §3) and for balanced truncation (``bt_reducer``, backward-Euler
design, square-root coordinates; its a-priori H2 bound beside the error), the order
criterion of ``reduction/order.py``, the H2 distance between the backward-Euler and
zero-order-hold discretisations of the full model (computed modally: with Rayleigh damping
both are block diagonal in the modes of ``Kφ = ω²Mφ``, so a growing number of modes
converges to the full-model distance), and a side-by-side run of pyMOR's balanced truncation
on the same discrete model.

pyMOR for discrete time (pyMOR 2026.1): ``BTReductor`` accepts ``sampling_time > 0`` but its
Gramians are dense: the low-rank ADI solver refuses discrete-time equations and the default
solver falls back to ``scipy.linalg.solve_discrete_lyapunov`` on ``A = E⁻¹F`` (then an SVD
of each dense Gramian for its factor). The dense ``A = E⁻¹F``, ``B = E⁻¹G``, ``C`` are built
here (one sparse solve with all columns) for pyMOR only; errors of every reduced model are
computed the same way, by ``h2_errors`` against the full impulse response. Each dense
Gramian costs O(N³) for N = 2n states, so ``--pymor auto`` times pyMOR on a coarser trunk
(both tools on the same coarse model), extrapolates to N = 2n of the default trunk from two
coarse sizes, and runs the default trunk only if that stays within ``--pymor-budget``.
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np
import scipy.linalg as sla

from softtrack_cli.errors import NumericalError
from softtrack_cli.fem.build import assemble_structure, model_from_structure
from softtrack_cli.fem.modal import rayleigh_for_modes
from softtrack_cli.mesh.trunk import TrunkParams, trunk_mesh
from softtrack_cli.model.descriptor import DescriptorModel, DiscreteSystem
from softtrack_cli.reduction.discretisation_gap import be_zoh_distance
from softtrack_cli.reduction.bt import balanced_bases, bt_reducer, gramian_factors
from softtrack_cli.reduction.irka import irka
from softtrack_cli.reduction.norms import h2_errors, impulse_response
from softtrack_cli.reduction.order import select_order
from softtrack_cli.reduction.prereduce import lift_irka, prereduce
from softtrack_cli.reduction.projection import make_reduced_model
from softtrack_cli.threads import thread_limits

MEASURED = ["tip.x", "tip.y", "tip.z", "cable1", "cable2", "cable3", "cable4"]
TRACKED = ["tip.x", "tip.y", "tip.z", "saddle = cable1 - cable2 + cable3 - cable4"]


#: Dense float64 (N, N) matrices alive at once at the peak of pyMOR's dense discrete
#: Gramian path (A; the bilinear transform's inverses and products inside
#: ``solve_discrete_lyapunov``; Schur factors; the SVD of the Gramian): an estimate used to
#: refuse a run that would not fit in the available memory.
PYMOR_DENSE_MATRICES: int = 12

#: Fraction of the available memory (``MemAvailable``) a dense pyMOR run may plan to use
#: (the machine is shared).
PYMOR_MEMORY_FRACTION: float = 0.5


#: Relative H2 distances below this are rounding (the trace of the difference's Gramian
#: cancels to about eps·‖G‖², so its square root to about 1e-8·‖G‖).
DISTANCE_FLOOR: float = 1e-8


class Clock:
    """Wall and CPU time of a block (the machine is shared: CPU time shows the load)."""

    def __enter__(self):
        self.w0, self.c0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.w0
        self.cpu = time.process_time() - self.c0

    def __str__(self) -> str:
        return f"{self.wall:.1f} s wall, {self.cpu:.1f} s CPU"


def peak_rss_gb() -> float:
    """Peak resident memory of this process so far (``ru_maxrss``, KiB on Linux), GB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def mem_available_gb() -> float:
    """``MemAvailable`` of /proc/meminfo, GB (inf where unknown)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) / 1024**2
    except OSError:
        pass
    return float("inf")


def trunk_system(h: float = 0.04, params: TrunkParams | None = None) -> tuple[DiscreteSystem, float]:
    """The trunk (configs/trunk.yaml values; ``params`` None: the default mesh), its
    factorised descriptor model and the build time (s, wall)."""
    t0 = time.perf_counter()
    mesh = trunk_mesh(params)
    st = assemble_structure(mesh, young_modulus=450e3, poisson_ratio=0.45, density=1070.0)
    a_m, a_k, _ = rayleigh_for_modes(st.K, st.M, 0.07)
    mech = model_from_structure(st, mesh, rayleigh_mass=a_m, rayleigh_stiffness=a_k, measured=MEASURED,
                                tracked=TRACKED, pretension=0.1, tension_min=0.0, tension_max=1.5)
    system = DiscreteSystem(DescriptorModel.from_mechanical(mech, h))
    return system, time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--orders", type=int, nargs="*", default=[2, 4, 6, 8, 10, 16, 26])
    parser.add_argument("--modes", type=int, nargs="*", default=[25, 50, 100, 200])
    parser.add_argument("--irka-tol", type=float, default=1e-6)
    parser.add_argument("--irka-max-iter", type=int, default=60)
    parser.add_argument("--pymor", choices=["auto", "full", "coarse", "off"], default="auto",
                        help="pyMOR comparison: auto (coarse trunks, the default trunk if the "
                             "extrapolated time fits the budget), full, coarse only, off")
    parser.add_argument("--pymor-refine", type=float, nargs="*", default=[0.4, 0.5],
                        help="refinement factors of the coarse trunks (the last one is compared in full)")
    parser.add_argument("--pymor-budget", type=float, default=600.0,
                        help="wall-time budget (s) of pyMOR on the default trunk")
    parser.add_argument("--skip-criterion", action="store_true", help="skip the order criterion")
    parser.add_argument("--prereduce", choices=["on", "off"], default="on",
                        help="IRKA and BT on the mass-POD pre-reduction of the impulse response (default) "
                             "or on the full model")
    args = parser.parse_args()

    system, t_build = trunk_system()
    model = system.model
    print(f"trunk: n = {model.n} DOFs, {model.nx} states, m = {model.m}, outputs fitted: "
          f"{model.output_rows('all').shape[0]} (measured + tracked, deduplicated); build {t_build:.1f} s")

    t0 = time.perf_counter()
    snapshots = [] if args.prereduce == "on" else None
    full = impulse_response(system, snapshots=snapshots)
    print(f"full H2 norm: {full.h2_norm:.6g} in {full.steps} steps ({time.perf_counter() - t0:.2f} s), "
          f"converged {full.converged}")
    pre = None
    if snapshots is not None:
        t0 = time.perf_counter()
        pre = prereduce(system, full, snapshots)
        print(f"pre-reduction (mass POD of the impulse response): {pre.k} of {pre.n_snapshots} directions, "
              f"{2 * pre.k} states, its own relative H2 error {pre.h2_error.relative:.2e} "
              f"({time.perf_counter() - t0:.2f} s); IRKA and BT below run on it, errors against the full model")
    args.irka = irka_runner(system, full, args, pre)

    t0 = time.perf_counter()
    res6 = args.irka(6)
    print(f"IRKA r = 6: {time.perf_counter() - t0:.1f} s, {res6.iterations} iterations ({res6.stop_reason}), "
          f"best at {res6.best_iteration}, relative H2 error {100 * res6.h2_error:.3f} %")

    print("\nTable I analogue (relative H2 error against the backward-Euler full model)")
    cache = {6: res6}
    irka_clock = Clock()
    irka_clock.wall = irka_clock.cpu = 0.0
    rows = {}
    for r in args.orders:
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            res = cache.get(r) or args.irka(r)
        except NumericalError as exc:
            rows[r] = dict(failed=str(exc), dt=time.perf_counter() - t0)
            irka_clock.wall += time.perf_counter() - t0
            irka_clock.cpu += time.process_time() - c0
            continue
        cache[r] = res
        dt = time.perf_counter() - t0
        irka_clock.wall += dt
        irka_clock.cpu += time.process_time() - c0
        zoh = make_reduced_model(system, res.V, res.W, "irka", design="zoh", coordinates="as-is")
        (e_zoh,) = h2_errors(system, [zoh], full)
        rows[r] = dict(res=res, zoh=e_zoh.relative, dt=dt)

    bt = bt_reducer(system, design="backward-euler", coordinates="as-is") if pre is None else prereduced_bt(system, pre)
    bt_models, bt_times = {}, {}
    with Clock() as bt_clock:
        for r in args.orders:
            t0 = time.perf_counter()
            try:
                bt_models[r] = bt(r)
            except Exception as exc:  # report and go on: the table is what is asked for
                bt_models[r] = exc
            bt_times[r] = time.perf_counter() - t0
        ok = [r for r in args.orders if not isinstance(bt_models[r], Exception)]
        bt_err = dict(zip(ok, h2_errors(system, [bt_models[r] for r in ok], full)))
    first = args.orders[0]
    info0 = bt_models[ok[0]].info if ok else {}
    print(f"{'r':>3} {'IRKA BE %':>10} {'ZOH design %':>13} {'iters':>6} {'stop':>10} {'IRKA s':>7} "
          f"{'BT BE %':>9} {'BT bound %':>10} {'BT s':>6}")
    for r in args.orders:
        row = rows[r]
        if "failed" in row:
            left = f"{r:>3} {'—':>10} {'—':>13} {'—':>6} {'failed':>10} {row['dt']:>7.1f}"
        else:
            res = row["res"]
            left = (f"{r:>3} {100 * res.h2_error:>10.4g} {100 * row['zoh']:>13.4g} {res.iterations:>6} "
                    f"{res.stop_reason:>10} {row['dt']:>7.1f}")
        if isinstance(bt_models[r], Exception):
            right = f" {'failed':>9} {'—':>10} {bt_times[r]:>6.1f}  {bt_models[r]}"
        else:
            bound = bt_models[r].info["error_bound_h2"] / full.h2_norm
            right = f" {100 * bt_err[r].relative:>9.4g} {100 * bound:>10.4g} {bt_times[r]:>6.1f}"
        print(left + right + (f"  IRKA: {row['failed']}" if "failed" in row else ""))
    print(f"table: IRKA {irka_clock} (r = 6 reused); BT {bt_clock} in all, of which the Gramians "
          f"{bt_times[first]:.1f} s (first order; ADI steps {info0.get('adi_steps')}, ranks "
          f"{info0.get('controllability_rank')}/{info0.get('observability_rank')}, residuals "
          f"{info0.get('controllability_residual', float('nan')):.1e}/"
          f"{info0.get('observability_residual', float('nan')):.1e})")

    if not args.skip_criterion:
        order_criterion(system, full, args, cache)
    modal_distance(system, full, args.modes)
    if args.pymor != "off":
        pymor_section(system, full, args, cache, bt_models, bt_err)


def irka_runner(system, full, args, pre):
    """``r ↦ IrkaResult`` on the full model, or on the pre-reduced one with lifted bases."""
    if pre is None:
        return lambda r: irka(system, r, full=full, tol=args.irka_tol, max_iter=args.irka_max_iter)
    return lambda r: lift_irka(pre, irka(pre.system, r, full=full, tol=args.irka_tol, max_iter=args.irka_max_iter))


def prereduced_bt(system, pre):
    """``r ↦`` backward-Euler BT model: exact (dense) Gramians of the pre-reduced model, lifted."""
    factors = gramian_factors(pre.system, gramians="dense")

    def reduce(r):
        bases = balanced_bases(pre.system, r, factors=factors)
        V, W = pre.lift(bases.V, bases.W)
        return make_reduced_model(system, V, W, "bt", design="backward-euler", coordinates="as-is",
                                  info=dict(bases.info))

    return reduce


def order_criterion(system, full, args, cache) -> None:
    """The order criterion of ``reduction/order.py`` over ``args.orders`` (IRKA reducer)."""
    t0 = time.perf_counter()

    def reducer(r):
        res = cache.get(r) or args.irka(r)
        cache[r] = res
        return make_reduced_model(system, res.V, res.W, "irka", design="backward-euler", coordinates="as-is")

    sel = select_order(system, args.orders, reducer, full=full)
    print(f"\norder criterion ({time.perf_counter() - t0:.1f} s): chosen r = {sel.order}; "
          f"required modes (Hz): {[round(md.frequency_hz, 2) for md in sel.required_modes]}")
    print("  full DC singular values:", np.array2string(sel.dc_singular_values, precision=4))
    for row in sel.table:
        print(f"  r = {row.r:>2}: H2 {100 * row.h2_error:.3f} %, DC max dev {100 * row.dc_max_rel_deviation:.3g} %, "
              f"missing {[round(f, 2) for f in row.missing_modes_hz]}, passes {row.passes}")


def modal_distance(system, full, modes) -> None:
    """H2 distance between the BE and ZOH discretisations of the n lowest modes
    (``softtrack_cli.reduction.discretisation_gap``)."""
    if not modes:
        return
    print("\nH2 distance between backward-Euler and ZOH discretisations of the full model (modal)")
    for k in modes:
        t0 = time.perf_counter()
        gap = be_zoh_distance(system, k)
        print(f"  {k:>4} modes: ‖G_BE‖ = {gap.h2_backward_euler:.6g} (full {full.h2_norm:.6g}), "
              f"‖G_ZOH‖ = {gap.h2_zoh:.6g}, ‖G_BE − G_ZOH‖ / ‖G_BE‖ = "
              f"{100 * gap.relative_to_backward_euler:.3f} % ({time.perf_counter() - t0:.1f} s)")


# ---------------------------------------------------------------------------------------
# pyMOR side by side (dense: pyMOR's only discrete-time BT path)
# ---------------------------------------------------------------------------------------
def dense_model(system: DiscreteSystem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dense ``A = E⁻¹F`` (N, N), ``B = E⁻¹G`` (N, m), ``C`` (p, N) of all outputs: for pyMOR only.

    ``A`` is built column by column through ``apply_A`` (one solve with ``S`` for all N
    columns), never by inverting ``E``.
    """
    A = system.apply_A(np.eye(system.nx))
    B = system.apply_B(np.eye(system.m))
    C = system.model.output_matrix("all").toarray()
    return A, B, C


def pymor_refusals(fom) -> list[str]:
    """What pyMOR refuses for this discrete-time model (each check raises before any work)."""
    from pymor.reductors import bt as pbt
    from pymor.reductors import h2 as ph2
    from pymor.solvers.matrix_equations.adi import ADILyapunovSolver
    from pymor.solvers.matrix_equations.equations import LyapunovEquation

    checks = [
        ("IRKAReductor", lambda: ph2.IRKAReductor(fom).reduce(6)),
        ("OneSidedIRKAReductor", lambda: ph2.OneSidedIRKAReductor(fom, "V").reduce(6)),
        ("TSIAReductor", lambda: ph2.TSIAReductor(fom).reduce(6)),
        ("FDBTReductor", lambda: pbt.FDBTReductor(fom)),
        ("LQGBTReductor", lambda: pbt.LQGBTReductor(fom)),
        ("BRBTReductor", lambda: pbt.BRBTReductor(fom)),
        ("PRBTReductor", lambda: pbt.PRBTReductor(fom)),
        ("low-rank ADI (discrete Lyapunov)",
         lambda: ADILyapunovSolver().solve(LyapunovEquation(fom.A, None, fom.B.as_range_array(), cont_time=False))),
    ]
    out = []
    for name, call in checks:
        try:
            call()
            out.append(f"{name}: accepted")
        except NotImplementedError:
            out.append(f"{name}: NotImplementedError")
        except Exception as exc:  # report what it said
            out.append(f"{name}: {type(exc).__name__}: {exc}")
    return out


def run_pymor_bt(system: DiscreteSystem, orders, refusals: bool = False) -> dict:
    """pyMOR's ``BTReductor`` on the dense backward-Euler model; times, HSVs, reduced models."""
    from pymor.core.logger import set_log_levels
    from pymor.models.iosys import LTIModel
    from pymor.reductors.bt import BTReductor

    set_log_levels({"pymor": "WARNING"})  # keeps pyMOR's "dense backend" warning, drops progress lines
    rss0 = peak_rss_gb()
    with Clock() as c_dense:
        A, B, C = dense_model(system)
    with Clock() as c_fom:
        fom = LTIModel.from_matrices(A, B, C, sampling_time=system.model.h)
    del A
    out = dict(dense=c_dense, fom=c_fom, roms={}, times={}, errors={})
    if refusals:
        out["refusals"] = pymor_refusals(fom)
    reductor = BTReductor(fom)
    with Clock() as c_all:
        for r in orders:
            t0 = time.perf_counter()
            try:
                rom = reductor.reduce(r, projection="sr")
            except Exception as exc:  # pyMOR's own refusal (e.g. r beyond the factor ranks)
                out["errors"][r] = f"{type(exc).__name__}: {exc}"
                out["times"][r] = time.perf_counter() - t0
                continue
            out["times"][r] = time.perf_counter() - t0
            Ar, Br, Cr, _, Er = rom.to_matrices()
            if Er is not None:
                Ar, Br = np.linalg.solve(Er, Ar), np.linalg.solve(Er, Br)
            out["roms"][r] = (Ar, Br, Cr)
    out["bt"] = c_all
    with Clock() as c_norm:
        out["hsv"] = np.asarray(fom.hsv())
        out["h2_norm"] = float(fom.h2_norm())  # from the cached controllability factor
    out["norm_clock"] = c_norm
    out["peak_rss_gb"] = peak_rss_gb()
    out["rss_before_gb"] = rss0
    return out


def compare_on(system, full, orders, args, irka_cache=None, bt_models=None, bt_err=None,
               refusals=False, label="") -> dict:
    """Our BT and IRKA and pyMOR's BT at the same orders, all errors by ``h2_errors``."""
    irka_cache = {} if irka_cache is None else irka_cache
    if bt_models is None:
        # the coarse models of the side-by-side run are small: our BT on the full model
        bt = bt_reducer(system, design="backward-euler", coordinates="as-is")
        bt_models = {}
        with Clock() as c_bt:
            for r in orders:
                try:
                    bt_models[r] = bt(r)
                except Exception as exc:
                    bt_models[r] = exc
        ok = [r for r in orders if not isinstance(bt_models[r], Exception)]
        bt_err = dict(zip(ok, h2_errors(system, [bt_models[r] for r in ok], full)))
    else:
        c_bt = None
    with Clock() as c_irka:
        for r in orders:
            if r not in irka_cache:
                try:
                    irka_cache[r] = irka(system, r, full=full, tol=args.irka_tol, max_iter=args.irka_max_iter)
                except NumericalError as exc:
                    irka_cache[r] = exc
    res = run_pymor_bt(system, orders, refusals=refusals)
    pm_err = dict(zip(res["roms"], h2_errors(system, list(res["roms"].values()), full)))
    print(f"\n{label}: {system.nx} states; pyMOR dense A/B/C {res['dense']}, LTIModel {res['fom'].wall:.1f} s, "
          f"BTReductor (Gramians + all orders) {res['bt']}, peak RSS {res['peak_rss_gb']:.2f} GB "
          f"(before: {res['rss_before_gb']:.2f} GB)")
    if c_bt is not None:
        print(f"  ours: BT (ADI Gramians + all orders) {c_bt}; IRKA (all orders) {c_irka}")
    print(f"  full H2 norm: ours (impulse response) {full.h2_norm:.8g}, pyMOR (dense Gramian) {res['h2_norm']:.8g}, "
          f"relative difference {abs(res['h2_norm'] - full.h2_norm) / full.h2_norm:.1e}")
    ours_hsv = None
    for r in orders:
        if not isinstance(bt_models.get(r), Exception) and bt_models.get(r) is not None:
            ours_hsv = np.asarray(bt_models[r].info["hsv"])
            break
    if ours_hsv is not None:
        k = min(10, ours_hsv.size, res["hsv"].size)
        rel = np.abs(ours_hsv[:k] - res["hsv"][:k]) / res["hsv"][:k]
        print(f"  HSVs 1..{k}: pyMOR {np.array2string(res['hsv'][:k], precision=3)}; "
              f"max relative difference to ours {rel.max():.1e}")
    print(f"  {'r':>3} {'pyMOR BT %':>11} {'our BT %':>10} {'our IRKA %':>11} {'pyMOR-ours BT':>14} {'pyMOR r s':>9}")
    for r in orders:
        pm = f"{100 * pm_err[r].relative:>11.4g}" if r in pm_err else f"{'failed':>11}"
        ob = bt_err.get(r)
        ob_s = f"{100 * ob.relative:>10.4g}" if ob is not None else f"{'failed':>10}"
        ir = irka_cache.get(r)
        ir_s = f"{100 * ir.h2_error:>11.4g}" if ir is not None and not isinstance(ir, Exception) else f"{'failed':>11}"
        if r in res["roms"] and ob is not None:
            d = _h2_distance(res["roms"][r], bt_models[r], system) / full.h2_norm
            diff_s = f"{d:>14.1e}" if d >= DISTANCE_FLOOR else f"{'<' + format(DISTANCE_FLOOR, '.0e'):>14}"
        else:
            diff_s = f"{'—':>14}"
        print(f"  {r:>3} {pm} {ob_s} {ir_s} {diff_s} {res['times'][r]:>9.1f}"
              + (f"  pyMOR: {res['errors'][r]}" if r in res["errors"] else ""))
    if refusals:
        print("  pyMOR refuses, for sampling_time > 0: " + "; ".join(res["refusals"]))
    return res


def _h2_distance(pm_rom, our_rom, system) -> float:
    """``‖G_r(pyMOR) − G_r(ours)‖_H2`` of two small reduced models (dense Stein solve)."""
    from softtrack_cli.reduction.norms import dense_h2_norm
    from softtrack_cli.reduction.projection import reduced_outputs

    A1, B1, C1 = pm_rom
    A2, B2 = our_rom.A, our_rom.B
    C2 = reduced_outputs(system.model, our_rom.V, "all")
    A = sla.block_diag(A1, A2)
    return dense_h2_norm(A, np.vstack([B1, B2]), np.hstack([C1, -C2]))


def pymor_section(system, full, args, irka_cache, bt_models, bt_err) -> None:
    """pyMOR's dense discrete BT beside ours: coarse trunks, then the default one if it fits."""
    print("\npyMOR BTReductor (dense discrete Gramians) beside our BT (LR-ADI) and IRKA, "
          "relative H2 errors by h2_errors;\n  'pyMOR-ours BT' = ‖G_r,pyMOR − G_r,ours‖_H2 / ‖G‖_H2 "
          "(dense Stein solve of the difference; rounding floor about 1e-8)")
    N_full = system.nx
    measured = []
    if args.pymor in ("auto", "coarse"):
        for i, f in enumerate(args.pymor_refine):
            csys, _ = trunk_system(params=TrunkParams().refined(f))
            cfull = impulse_response(csys)
            last = i == len(args.pymor_refine) - 1
            res = compare_on(csys, cfull, args.orders, args, refusals=last,
                             label=f"coarse trunk TrunkParams().refined({f})")
            measured.append((csys.nx, res["bt"].wall + res["dense"].wall, res["peak_rss_gb"] - res["rss_before_gb"]))
        if len(measured) >= 2:
            (n1, t1, _), (n2, t2, _) = measured[-2], measured[-1]
            expo = np.log(t2 / t1) / np.log(n2 / n1)
        else:
            n2, t2 = measured[-1][:2]
            expo = 3.0
        t_est = t2 * (N_full / n2) ** expo
        print(f"  extrapolated pyMOR time on the default trunk ({N_full} states): {t_est:.0f} s "
              f"(measured exponent {expo:.2f}; budget {args.pymor_budget:.0f} s)")
        if args.pymor == "coarse" or t_est > args.pymor_budget:
            print(f"  default trunk not run through pyMOR: extrapolated {t_est:.0f} s > budget; "
                  f"the comparison above is on the coarse trunk, for both tools")
            return
    need = PYMOR_DENSE_MATRICES * 8.0 * N_full**2 / 1024**3
    avail = mem_available_gb()
    if need > PYMOR_MEMORY_FRACTION * avail:
        print(f"  default trunk not run through pyMOR: about {need:.1f} GB of dense matrices needed, "
              f"{avail:.1f} GB available")
        return
    compare_on(system, full, args.orders, args, irka_cache=irka_cache, bt_models=bt_models, bt_err=bt_err,
               refusals=not measured, label="default trunk")


if __name__ == "__main__":
    with thread_limits():  # BLAS and OpenMP on one thread, as the command line runs
        main()
