"""``softtrack run``: every stage in order, each skipped when its artifact is up to date.

Up to date means: the same config sections, input files and upstream artifacts, by content
hash (not by file times), written by the same softtrack code. ``simulate`` runs before
``certify`` here, so a failed certificate stops the run with the plots already made. With
``jobs > 1`` stages that do not read each other run at once, each in a fresh process
(:func:`run_pipeline`).

``softtrack run CONFIG --check DIR`` (:func:`check_pipeline`) then compares the regenerated
gains and certificate with committed ones (:mod:`softtrack_cli.check`, docs/ci.md).
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .artifacts import artifact_path
from .errors import ConfigError, InputError, SofttrackError, Terminated
from .stage_list import PIPELINE
from .stages import STAGES, StageFailed, run_stage

ORDER = PIPELINE


def stage_range(first: str | None, last: str | None) -> list[str]:
    """The stages from ``first`` to ``last`` inclusive, in pipeline order."""
    for name, value in (("--from", first), ("--until", last)):
        if value is not None and value not in ORDER:
            raise ConfigError(f"{name} {value!r}: not a stage; stages are {', '.join(ORDER)}")
    i = ORDER.index(first) if first else 0
    j = ORDER.index(last) if last else len(ORDER) - 1
    if i > j:
        raise ConfigError(f"--from {first} comes after --until {last}")
    return [s for s in ORDER[i : j + 1] if s in STAGES]


def default_jobs() -> int:
    """Stages run at once by default: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def run_pipeline(config: Path, *, out_dir: Path | None, force: bool, reporter: Any,
                 first: str | None = None, last: str | None = None, jobs: int = 1) -> list[Path]:
    """Run a range of stages; returns the artifact paths.

    Parameters
    ----------
    jobs : int ≥ 1
        Stages run at once. With more than one, a stage starts, in a process of its own, as
        soon as the stages it reads are done (bound beside the two syntheses, certify beside
        simulate); each stage's messages are printed whole, in pipeline order, when it ends.
        The artifacts are the same as with one (every stage reads only artifacts, and BLAS
        runs on one thread in each process).

    Raises
    ------
    SofttrackError
        The first failing stage's error; a failed certificate (``StageFailed``) is raised
        after the remaining stages have run.
    """
    from .config import load_config
    from .stages import out_dir_for

    if isinstance(jobs, bool) or int(jobs) != jobs or jobs < 1:
        raise ConfigError(f"--jobs must be an integer ≥ 1, got {jobs!r}")
    from .preflight import check
    from .stages.design_choice import uses_tune

    cfg, _ = load_config(Path(config))
    check(cfg, str(config))  # what the config alone refuses, before the first stage runs
    out = out_dir_for(cfg, Path(config), out_dir)
    # the design search runs only when the config leaves the design to it (stages/design_choice.py)
    stages = [s for s in stage_range(first, last) if s != "tune" or uses_tune(cfg)]
    if jobs > 1 and len(stages) > 1:
        written, deferred = _run_parallel(stages, cfg, Path(config), out, force, reporter, int(jobs))
    else:
        written, deferred = [], None
        for stage in stages:
            try:
                written.append(run_stage(stage, config, out_dir=out, force=force, reporter=reporter))
            except StageFailed as exc:
                deferred = exc
                written.append(artifact_path(out, stage))
    summary(out, reporter)
    if deferred is not None:
        raise deferred
    return written


class StageError(SofttrackError):
    """A stage's error, carried back from the process it ran in (same message, same exit)."""

    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = int(exit_code)


@dataclass(frozen=True)
class _StageRun:
    """What a stage run in its own process sends back (plain values, always picklable)."""

    path: str | None
    stdout: str
    stderr: str
    error: str | None = None
    exit_code: int = 0
    failed_verdict: bool = False


def _stage_in_process(stage: str, config: str, out: str, force: bool, quiet: bool, verbose: bool,
                      width: int, terminal: bool) -> _StageRun:
    """Run one stage with its messages captured (the body of a worker process)."""
    from .processes import stage_running, stop_signal
    from .threads import thread_limits
    from .ui import Reporter

    stdout, stderr = io.StringIO(), io.StringIO()
    reporter = Reporter(quiet=quiet, verbose=verbose, file=stdout, error_file=stderr, width=width,
                        terminal=terminal)
    with thread_limits():
        try:
            with stage_running():  # Ctrl-C or SIGTERM stops the stage cleanly
                path = run_stage(stage, Path(config), out_dir=Path(out), force=force, reporter=reporter)
        except KeyboardInterrupt:
            return _StageRun(None, stdout.getvalue(), stderr.getvalue(), "interrupted", 128 + (stop_signal() or 2))
        except StageFailed as exc:
            return _StageRun(str(artifact_path(Path(out), stage)), stdout.getvalue(), stderr.getvalue(),
                             str(exc), exc.exit_code, failed_verdict=True)
        except SofttrackError as exc:
            return _StageRun(None, stdout.getvalue(), stderr.getvalue(), str(exc), exc.exit_code)
    return _StageRun(str(path), stdout.getvalue(), stderr.getvalue())


def _run_parallel(stages: list[str], cfg: Any, config: Path, out: Path, force: bool, reporter: Any,
                  jobs: int) -> tuple[list[Path], StageFailed | None]:
    """:func:`run_pipeline` with up to ``jobs`` stages at once (each in a fresh process).

    The workers die with this process (:mod:`softtrack_cli.processes`): killed by any
    signal, even SIGKILL, it leaves no worker running and nothing written after it. Stopped by
    Ctrl-C or SIGTERM, it stops the running stages first, and they write nothing.
    """
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    from .errors import ResourceError
    from .processes import init_worker, signal_processes, worker_processes

    jobs = min(jobs, len(stages))
    needs = {s: {u for u in STAGES[s].upstream(cfg) if u in stages} for s in stages}
    console = getattr(reporter, "console", None)
    options = (str(config), str(out), bool(force), bool(getattr(reporter, "quiet", False)),
               bool(getattr(reporter, "verbose", False)), int(getattr(console, "width", 100)),
               bool(getattr(console, "is_terminal", False)))
    results: dict[str, _StageRun] = {}
    printed = 0
    stop = False
    # spawn: fresh processes, so no solver thread state is inherited through a fork
    status = reporter.status("starting") if hasattr(reporter, "status") else contextlib.nullcontext(None)
    with (ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                              initializer=init_worker, initargs=(os.getpid(),)) as pool,
          status as show):
        running: dict[Any, str] = {}
        try:
            while True:
                if not stop:
                    started = set(results) | set(running.values())
                    for s in stages:
                        ok = all(u in results and (results[u].error is None or results[u].failed_verdict)
                                 for u in needs[s])
                        if s not in started and ok and len(running) < jobs:
                            running[pool.submit(_stage_in_process, s, *options)] = s
                if not running:
                    break
                if show is not None:
                    show(f"running {', '.join(s for s in stages if s in running.values())}")
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in finished:
                    stage = running.pop(future)
                    try:
                        results[stage] = future.result()
                    except BrokenProcessPool:
                        lost = [stage] + [s for s in running.values()]
                        raise ResourceError(
                            f"{', '.join(sorted(set(lost), key=stages.index))}: the worker process running it ended "
                            "abruptly (killed by a signal, or by the system for want of memory); it wrote nothing, "
                            "the finished stages keep their artifacts; run again (with --jobs 1 to use one process)"
                        ) from None
                    if results[stage].error is not None and not results[stage].failed_verdict:
                        stop = True
                while printed < len(stages) and stages[printed] in results:  # in pipeline order
                    run = results[stages[printed]]
                    sys.stdout.write(run.stdout)
                    sys.stderr.write(run.stderr)
                    printed += 1
                sys.stdout.flush()
        except BaseException:  # Ctrl-C, SIGTERM, a dead worker: stop the others before waiting for them
            # they unwind as on Ctrl-C: their temporary files are removed
            signal_processes(worker_processes(pool), signal.SIGTERM)
            raise
    for s in stages[printed:]:  # after a failure: the stages that did run, still in order
        if s in results:
            sys.stdout.write(results[s].stdout)
            sys.stderr.write(results[s].stderr)
    for s in stages:
        run = results.get(s)
        if run is not None and run.exit_code > 128 and run.path is None:
            if run.exit_code == 128 + signal.SIGINT:
                raise KeyboardInterrupt
            raise Terminated(run.exit_code - 128)
        if run is not None and run.error is not None and not run.failed_verdict:
            raise StageError(run.error, run.exit_code)
    missing = [s for s in stages if s not in results]
    if missing:  # cannot happen without an error above: every stage's inputs were run first
        raise StageError(f"stages not run: {', '.join(missing)}", 1)
    deferred = next((StageFailed(results[s].error) for s in stages if results[s].failed_verdict), None)
    return [Path(results[s].path) for s in stages], deferred


def check_pipeline(config: Path, check_dir: Path, *, out_dir: Path | None, force: bool, reporter: Any,
                   update: bool = False, first: str | None = None, jobs: int = 1) -> Any:
    """``softtrack run --check DIR``: regenerate, then compare with the committed files.

    Runs every stage (from ``first``) as :func:`run_pipeline` does, then compares the
    regenerated ``gains.yaml`` and ``certificate.yaml`` with ``check_dir``'s within the
    config's ``check`` tolerances (:mod:`softtrack_cli.check`) and prints the comparison.
    With ``update`` the regenerated files replace the committed ones (a certified design
    only), after the comparison is shown.

    Returns
    -------
    CheckResult or None
        The comparison (None when ``update`` created ``check_dir``'s files for the first time).

    Raises
    ------
    InputError
        ``check_dir`` or a committed file is missing or unreadable (found before any stage
        runs; with ``update`` a broken committed file is replaced instead).
    StageFailed
        The regenerated loop is not certified for the robot (exit 1), after the comparison;
        with ``update``, nothing is written then.
    CheckDrift
        An entry changed beyond tolerance (exit 4).
    SofttrackError
        Any stage's own failure (config, input, design, numerics), as for ``run``.
    """
    from . import check
    from .config import load_config
    from .stages import out_dir_for

    cfg, _ = load_config(Path(config))
    committed = Path(check_dir)
    have_committed = all((committed / name).is_file() for name in check.CHECKED_FILES)
    if not update:
        check.load_committed(committed)  # fail in a second, not after the whole pipeline
    out = out_dir_for(cfg, Path(config), out_dir)
    failed = None
    try:
        run_pipeline(config, out_dir=out, force=force, reporter=reporter, first=first, jobs=jobs)
    except StageFailed as exc:
        failed = exc
    result = None
    if have_committed and update:
        try:
            result = check.compare_dirs(committed, out, cfg.check)
        except InputError as exc:  # a broken committed file is what --update repairs
            reporter.warn(f"{exc}; --update replaces it")
    elif not update:
        result = check.compare_dirs(committed, out, cfg.check)
    if result is not None:
        check_tables(result, reporter)
        verdict = "all within tolerance" if result.passed else f"{len(result.failures)} FAILED"
        reporter.info(f"check: {len(result.entries)} entries compared, {verdict}")
    else:
        check.load_regenerated(out)  # the files to accept must belong to their artifacts
    if update:
        if failed is not None:
            raise StageFailed(f"{failed}; --update refused: {committed} keeps the committed files")
        written = check.accept(out, committed)
        reporter.info(f"check: accepted the regenerated files: {', '.join(str(p) for p in written)}; commit them")
        return result
    if failed is not None:
        drift = "" if result.passed else f"; also drifted: {result.describe_failures()}"
        raise StageFailed(f"{failed}{drift}")
    if not result.passed:
        raise check.CheckDrift(
            f"check: {len(result.failures)} of {len(result.entries)} entries differ from {committed} beyond "
            f"tolerance: {result.describe_failures()}\n"
            f"  if the change is intended, accept it: softtrack run {config}"
            f"{'' if out_dir is None else f' --out {out}'} --check {committed} --update"
        )
    return result


def check_tables(result: Any, reporter: Any) -> None:
    """The comparison of ``run --check``: one table per file, every entry with its verdict.

    Entries are grouped under their first key (``controller``, ``iss``, ...) so that the
    table fits 80 columns. Printed through the reporter's console (hidden by ``--quiet``)
    rather than ``Reporter.table``, so that a key never wraps or is cut: the key is what a
    user looks up in the file.
    """
    if reporter.quiet:
        return
    from rich import box
    from rich.markup import escape
    from rich.table import Table

    from .check import CHECKED_FILES

    order = {name: i for i, name in enumerate(CHECKED_FILES)}
    for name in sorted({e.file for e in result.entries}, key=lambda f: order.get(f, len(order))):
        table = Table(
            title=f"check {name}: old = {result.committed_dir}, new = {result.regenerated_dir}; "
            "a matrix by its ‖·‖_F, its relative change ‖new − old‖_F / ‖old‖_F",
            title_justify="left", box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False,
        )
        for i, col in enumerate(["entry", "old", "new", "change", "rtol", ""]):
            table.add_column(col, justify="left" if i == 0 else "right", no_wrap=i == 0)
        rows = [r for r in result.table_rows() if r[0] == name]
        rows.sort(key=lambda r: ("." in r[1], r[1]))  # top-level entries first, then by group
        group = None
        for _, key, old, new, change, tol, verdict in rows:
            head, _, rest = key.partition(".")
            if rest and head != group:
                table.add_row(f"[bold]{escape(head)}[/]", "", "", "", "", "")
                group = head
            status = verdict if verdict == "pass" else f"[bold red]{verdict}[/]"
            table.add_row(escape(f"  {rest}" if rest else key), escape(old), escape(new),
                          escape(change), escape(tol), status)
        reporter.console.print(table)


def summary(out: Path, reporter: Any) -> None:
    """One closing summary from whatever artifacts exist in ``out``."""
    from .artifacts import open_artifact
    from .errors import ArtifactError

    def read(stage: str, key: str):
        try:
            return open_artifact(artifact_path(out, stage), stage).read(key)
        except ArtifactError:
            return None

    rows = []
    n = read("assemble", "free_dofs")
    if n is not None:
        rows.append(["full model", f"{2 * len(n)} states, {len(read('assemble', 'cable_names'))} cables"])
    r = read("reduce", "order")
    if r is not None:
        rows.append(["reduced model", f"r = {r} ({read('reduce', 'method')}, {read('reduce', 'design')}), "
                     f"H2 error {100 * read('reduce', 'h2_error_relative'):.3g} %"])
    eta = read("bound", "eta")
    if eta is not None:
        rows.append(["modelling error", f"η = {eta:.4g}, c = {read('bound', 'workspace_level'):.4g} "
                     f"({read('bound', 'plant')} plant)"])
    tuned = read("tune", "record_json")
    if tuned is not None:
        import json

        rec = json.loads(tuned)
        rows.append(["design search", f"{rec['candidates']} candidates, {rec['certified']} certified; "
                     + (f"chosen {rec['chosen']['observer']}, {rec['chosen']['controller']}" if rec["found"]
                        else "none certified")])
    rho_o = read("synth-observer", "spectral_radius_physical")
    if rho_o is not None:
        rows.append(["observer", f"α_o = {read('synth-observer', 'alpha_o'):.3g}, ρ = {rho_o:.4f}"])
    rho_c = read("synth-controller", "spectral_radius_physical")
    if rho_c is not None:
        rows.append(["controller", f"α_c = {read('synth-controller', 'alpha_c'):.3g}, ρ = {rho_c:.4f}"])
    record = read("certify", "record_yaml")
    if record is not None:
        import yaml

        cert = yaml.safe_load(record)
        iss = cert["iss"]
        pct = iss.get("percent_of_workspace")
        rows.append(["ISS certificate", f"α = {iss['alpha']:.3g}, γ = {iss['gamma']:.3g}, ω = {iss['omega']:.3g}; "
                     f"manifold {'—' if pct is None else f'{pct:.3g} %'} of c"])
        fo = cert["full_order"]
        rows.append(["full-order loop", f"ρ = {fo['design_model']['spectral_radius']:.4f} (design model), "
                     f"{fo['accurate_plant']['spectral_radius']:.4f} (accurate plant)"])
        rows.append(["verdict", "certified for the robot" if cert["certified_for_robot"] else f"NOT certified ({cert['verdict']})"])
    if read("export", "bundle_json") is not None:
        import json

        doc = json.loads(read("export", "bundle_json"))
        online = doc["shaping"]["online"]
        rows.append(["controller bundle", f"{out / 'controller_bundle.json'}: s* "
                     + (f"shaped on line ({doc['shaping']['preview']} sample of preview)" if online == "exact-inverse"
                        else "= wanted" if online == "wanted-as-reference" else "offline only")
                     + ("" if doc["certificate"]["certified_for_robot"] else "; NOT certified")])
    metrics_path = out / "metrics.yaml"
    if metrics_path.exists():
        import yaml

        metrics = yaml.safe_load(metrics_path.read_text())
        for name, entry in metrics.items():
            cl = entry["closed_loop"]
            push = cl.get("push")
            worst = max(abs(a["steady_state_error"]) for a in cl["axes"].values() if a["steady_state_error"] is not None)
            text = f"steady-state error {1e3 * worst:.3g} mm, max |u| {cl['max_abs_u']:.3g} N"
            if push:
                text += f", push {'recovered in %.2f s' % push['recovery_time'] if push['recovered'] else 'NOT recovered'}"
            nl = entry.get("nonlinear")
            if nl is not None and nl.get("tip_rms_error") is not None:
                text += (f"; tip RMS {1e3 * cl['tip_rms_error']:.3g} mm, on the nonlinear robot "
                         f"{1e3 * nl['tip_rms_error']:.3g} mm")
            rows.append([f"simulate: {name}", text])
    if rows:
        reporter.table(f"summary ({out})", ["", ""], rows)
