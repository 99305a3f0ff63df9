"""The ``softtrack`` command line: one thin command per stage.

Each command loads and validates the config, calls the stage's runner in
``softtrack_cli.stages`` and prints its summary. Errors become messages and exit codes in
one place, :func:`main`:

====  ==============================================================
0     success (or the artifact was already up to date)
1     a verdict that fails (``certify``: not certified), an internal error, or the machine
      failed the run: a full disk, no memory left, a worker process killed
2     bad input: config, mesh, matrix file, missing/stale/wrong artifact, usage,
      a missing or unreadable committed file of ``run --check DIR``, an artifact folder
      that cannot be written (a file, under a file, read-only)
3     no design or proof: undetectable, infeasible, unstable, or a numerical failure
      (an inaccurate solver status, a failed re-check, a broken factorisation)
4     ``run --check DIR``: the regenerated gains or certificate drifted from DIR's
      beyond the config's ``check`` tolerances (the loop is still certified)
130   interrupted (Ctrl-C); 143: terminated (SIGTERM). The running stages write nothing and
      remove their temporary files; finished stages keep their artifacts
====  ==============================================================

Set ``SOFTTRACK_DEBUG=1`` to see a traceback for internal errors.
"""

from __future__ import annotations

import errno
import os
import sys
from pathlib import Path
from typing import Callable, Optional

import typer

from . import __version__
from .threads import thread_limits
from .errors import SofttrackError

app = typer.Typer(
    name="softtrack",
    help="Design and verify trajectory-tracking controllers for soft robots from their FEM model.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

ConfigArg = typer.Argument(..., metavar="CONFIG", help="pipeline config (YAML)", show_default=False)
OutOpt = typer.Option(None, "--out", "-o", help="artifact folder (default: the config's output_dir, else build/<config name>)")
ForceOpt = typer.Option(False, "--force", "-f", help="recompute even if the artifact is up to date")
QuietOpt = typer.Option(False, "--quiet", "-q", help="print only errors")
VerboseOpt = typer.Option(False, "--verbose", "-v", help="print details")


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"softtrack {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version_callback, is_eager=True, help="print the version"
    ),
) -> None:
    """softtrack: mesh → assemble → reduce → bound → synth-observer → synth-controller →
    certify → simulate, each stage an HDF5 artifact."""


def _run_stage(stage: str, config: Path, out: Optional[Path], force: bool, quiet: bool, verbose: bool) -> None:
    from .stages import run_stage
    from .ui import Reporter

    reporter = Reporter(quiet=quiet, verbose=verbose)
    run_stage(stage, config, out_dir=out, force=force, reporter=reporter)


def _register(stage: str, help_text: str) -> Callable:
    def command(
        config: Path = ConfigArg,
        out: Optional[Path] = OutOpt,
        force: bool = ForceOpt,
        quiet: bool = QuietOpt,
        verbose: bool = VerboseOpt,
    ) -> None:
        _run_stage(stage, config, out, force, quiet, verbose)

    command.__doc__ = help_text
    app.command(stage, help=help_text)(command)
    return command


WorkersOpt = typer.Option(
    None, "--workers", min=0,
    help="design search: local Dask worker processes (default: one per core; 0: in this process)")
SchedulerOpt = typer.Option(
    None, "--scheduler", metavar="ADDRESS",
    help="design search: run the candidates on the Dask scheduler at ADDRESS (tcp://host:8786)")


def _search_options(workers: Optional[int], scheduler: Optional[str]) -> None:
    """Pass --workers/--scheduler to the tune stage (also in a process of run --jobs)."""
    from .tune.cluster import SCHEDULER_VARIABLE, WORKERS_VARIABLE

    if workers is not None:
        os.environ[WORKERS_VARIABLE] = str(workers)
    if scheduler is not None:
        os.environ[SCHEDULER_VARIABLE] = scheduler


def tune_command(
    config: Path = ConfigArg,
    out: Optional[Path] = OutOpt,
    force: bool = ForceOpt,
    quiet: bool = QuietOpt,
    verbose: bool = VerboseOpt,
    workers: Optional[int] = WorkersOpt,
    scheduler: Optional[str] = SchedulerOpt,
) -> None:
    """Automatic design search: the fastest certified observer and controller keys (tune.yaml, Pareto front)."""
    _search_options(workers, scheduler)
    _run_stage("tune", config, out, force, quiet, verbose)


def register_stages() -> None:
    """Register one command per implemented stage, in pipeline order (``tune`` has its own
    options: where the candidates run), from the stage list alone: a stage's module is imported
    when its command runs, so ``softtrack --help`` imports none."""
    from .stage_list import STAGE_HELP

    for stage, help_text in STAGE_HELP.items():
        if stage == "tune":
            app.command("tune", help=help_text)(tune_command)
        elif stage != "export":  # its own command below (formats, --allow-uncertified)
            _register(stage, help_text)


register_stages()


@app.command("export")
def export_command(
    config: Path = ConfigArg,
    out: Optional[Path] = OutOpt,
    force: bool = ForceOpt,
    quiet: bool = QuietOpt,
    verbose: bool = VerboseOpt,
    formats: Optional[list[str]] = typer.Option(
        None, "--format", metavar="FORMAT",
        help="c, matlab, sofa or ros2 (repeat, or comma-separate, for several; default: the config's "
        "export.formats); the files go beside controller_bundle.json"),
    allow_uncertified: bool = typer.Option(
        False, "--allow-uncertified",
        help="export a design that is not certified for the robot (every file then says so)"),
) -> None:
    """The controller bundle (controller_bundle.json) and, with --format, C, MATLAB, SOFA or ROS 2 files."""
    from .stages.export_stage import run_export
    from .ui import Reporter

    reporter = Reporter(quiet=quiet, verbose=verbose)
    run_export(config, out_dir=out, force=force, reporter=reporter, formats=formats,
               allow_uncertified=allow_uncertified)


@app.command("run")
def run_command(
    config: Path = ConfigArg,
    out: Optional[Path] = OutOpt,
    force: bool = ForceOpt,
    quiet: bool = QuietOpt,
    verbose: bool = VerboseOpt,
    from_stage: Optional[str] = typer.Option(None, "--from", help="first stage to run (default: mesh)"),
    until_stage: Optional[str] = typer.Option(None, "--until", help="last stage to run (default: export)"),
    check_dir: Optional[Path] = typer.Option(
        None, "--check", metavar="DIR",
        help="then compare gains.yaml and certificate.yaml with DIR's, within the config's check "
        "tolerances (exit 4 on drift, 1 if not certified; docs/ci.md)",
    ),
    update: bool = typer.Option(False, "--update", help="with --check: accept the regenerated files into DIR"),
    jobs: Optional[int] = typer.Option(
        None, "--jobs", "-j", min=1,
        help="stages run at once, each in its own process, as soon as their inputs are done "
        "(default: the number of cores; 1: one after the other in this process)"),
    workers: Optional[int] = WorkersOpt,
    scheduler: Optional[str] = SchedulerOpt,
) -> None:
    """Run the stages in order, skipping those whose artifacts are up to date (by hash)."""
    from .errors import ConfigError
    from .pipeline import check_pipeline, default_jobs, run_pipeline
    from .ui import Reporter

    _search_options(workers, scheduler)
    reporter = Reporter(quiet=quiet, verbose=verbose)
    jobs = default_jobs() if jobs is None else jobs
    if check_dir is None:
        if update:
            raise ConfigError("--update needs --check DIR (the folder of the committed gains and certificate)")
        run_pipeline(config, out_dir=out, force=force, reporter=reporter, first=from_stage, last=until_stage,
                     jobs=jobs)
        return
    if until_stage is not None:
        raise ConfigError("--check regenerates the gains and the certificate: it runs every stage; drop --until")
    check_pipeline(config, check_dir, out_dir=out, force=force, reporter=reporter, update=update, first=from_stage,
                   jobs=jobs)


#: Operating-system errors that only writing meets: one message each, not "a bug".
_WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS}


def _refuse_empty_out(argv: list[str]) -> None:
    """``--out ""`` is refused: an empty path would be the current folder."""
    from .errors import ConfigError

    for i, arg in enumerate(argv):
        if (arg in ("--out", "-o") and i + 1 < len(argv) and argv[i + 1].strip() == "") or arg == "--out=":
            raise ConfigError('--out "": an empty artifact folder; give a folder (e.g. --out build/robot), or '
                              "leave --out out for the config's output_dir or build/<config name>")


def main(argv: list[str] | None = None) -> None:
    """Console entry point: run the app and map errors to exit codes and messages."""
    from .errors import Terminated
    from .processes import terminate_like_interrupt
    from .ui import print_error

    args = list(sys.argv[1:] if argv is None else argv)
    try:
        with terminate_like_interrupt(), thread_limits():
            _refuse_empty_out(args)
            # outside standalone mode typer returns, not raises, the exit code of a typer.Exit
            # and of Ctrl-C (130)
            code = app(args=args, standalone_mode=False)
        if code == 130:
            raise KeyboardInterrupt
        if isinstance(code, int) and not isinstance(code, bool) and code != 0:
            sys.exit(code)
    except SofttrackError as exc:
        print_error(str(exc))
        sys.exit(exc.exit_code)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.Abort:
        print_error("aborted")
        sys.exit(130)
    except Terminated as exc:
        print_error(f"terminated (signal {exc.signum}): the running stage(s) wrote nothing, their temporary files "
                    "are removed (finished stages keep their artifacts)")
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        print_error("interrupted: the running stage(s) wrote nothing (finished stages keep their artifacts)")
        sys.exit(130)
    except MemoryError:
        print_error("out of memory: the model is too large for this machine (a coarser mesh, a lower reduce.order "
                    "or fewer bound trajectories need less)")
        sys.exit(1)
    except Exception as exc:  # click usage errors and anything unexpected
        if callable(getattr(exc, "show", None)) and isinstance(getattr(exc, "exit_code", None), int):
            exc.show()  # a usage error (unknown option, missing argument): exit code 2
            sys.exit(exc.exit_code)
        if isinstance(exc, OSError) and exc.filename is not None and exc.errno in _WRITE_ERRNOS:
            from .artifacts import os_error

            mapped = os_error(exc, Path(exc.filename))
            if isinstance(mapped, SofttrackError):
                print_error(str(mapped))
                sys.exit(mapped.exit_code)
        if os.environ.get("SOFTTRACK_DEBUG"):
            raise
        print_error(
            f"internal error: {exc.__class__.__name__}: {exc}\n"
            "  this is a bug in softtrack; rerun with SOFTTRACK_DEBUG=1 for a traceback"
        )
        sys.exit(1)
    sys.exit(0)


if __name__ == "__main__":  # pragma: no cover
    main()
