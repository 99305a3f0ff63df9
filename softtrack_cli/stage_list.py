"""The stages: their names, modules, artifact files, one-line help, and the order ``run`` runs them.

The one registry the command line, ``run``, the stage adapters, the artifact files and the
Makefile share. The CLI builds its commands from it without importing a stage (``softtrack
--help`` stays fast); :mod:`softtrack_cli.stages` imports the modules named here, and each
registers itself under its name; :mod:`softtrack_cli.artifacts` names the files from it; the
Makefile's stage rules are checked against it (tests/test_makefile.py).
``python -m softtrack_cli.stage_list`` prints it.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass


@dataclass(frozen=True)
class StageSpec:
    """One stage of the registry.

    Attributes
    ----------
    name : str
        The command (``softtrack <name> CONFIG``) and the artifact's ``stage`` attribute.
    module : str
        Its adapter under ``softtrack_cli/stages/`` (one module may hold several stages).
    artifact : str
        The file it writes in the artifact folder (docs/artifacts.md).
    help : str
        Its line in ``softtrack --help``.
    """

    name: str
    module: str
    artifact: str
    help: str


#: Every stage, in the order ``softtrack --help`` lists them (and their modules are imported).
REGISTRY: tuple[StageSpec, ...] = (
    StageSpec("mesh", "mesh_stage", "mesh.h5",
              'Tetrahedral mesh of the body, with fixed nodes, cables and output markers.'),
    StageSpec("assemble", "assemble_stage", "model.h5",
              'Linear FEM model (M, K, D, cables H, outputs C) at the control period h; the sparse '
              'implicit-Euler descriptor form is built from it.'),
    StageSpec("reduce", "reduce_stage", "reduced.h5",
              'Model-order reduction of the large model, with the H2-error table (Table I analogue).'),
    StageSpec("bound", "bound_stage", "bound.h5",
              'The modelling-error bound η, the workspace level c and the reachable tip workspace.'),
    StageSpec("tune", "tune_stage", "tune.h5",
              'Automatic design search: the fastest certified observer and controller keys (tune.yaml, Pareto front).'),
    StageSpec("synth-observer", "synth_stages", "observer.h5",
              'Unknown-input PI observer by LMI (29), re-verified in float64.'),
    StageSpec("synth-controller", "synth_stages", "controller.h5",
              "Tracking controller by LMI (33'), re-verified in float64; writes gains.yaml."),
    StageSpec("certify", "certify_stage", "certificate.h5",
              "ISS certificate (35) with its manifold, proved again, and the full-order loop's spectral "
              'radius on the robot.'),
    StageSpec("simulate", "simulate_stage", "simulation.h5",
              'The designed controller on the full-order robot: scenarios, metrics.yaml and plots.'),
    StageSpec("convergence", "convergence_stage", "convergence.h5",
              'Convergence report: P1 and P2 on refined meshes, observed orders, Richardson estimates '
              "(not part of `run`; assemble states the model's error against it)."),
    StageSpec("export", "export_stage", "export.h5",
              'The controller bundle (controller_bundle.json) and, with --format, C, MATLAB, SOFA or ROS 2 files.'),
)

#: The stages ``softtrack run`` runs, in order (``convergence`` is a report of its own; ``tune``
#: runs only when the config leaves the design free). ``simulate`` comes before ``certify``, so
#: that a failed certificate stops the run with the plots already made.
PIPELINE: tuple[str, ...] = ("mesh", "assemble", "reduce", "bound", "tune", "synth-observer", "synth-controller",
                             "simulate", "certify", "export")

#: One line per stage, in the order ``softtrack --help`` lists them.
STAGE_HELP: dict[str, str] = {s.name: s.help for s in REGISTRY}

#: The stage modules under ``softtrack_cli/stages/``, each once, in :data:`REGISTRY` order.
STAGE_MODULES: tuple[str, ...] = tuple(dict.fromkeys(s.module for s in REGISTRY))

#: Which stage of ``run`` writes which artifact file.
ARTIFACT_FILES: dict[str, str] = {name: s.artifact for name in PIPELINE for s in REGISTRY if s.name == name}

#: Reports that are not pipeline stages (``softtrack run`` does not make them), same layout.
REPORT_FILES: dict[str, str] = {s.name: s.artifact for s in REGISTRY if s.name not in PIPELINE}


def _check() -> None:
    names = [s.name for s in REGISTRY]
    files = [s.artifact for s in REGISTRY]
    if len(set(names)) != len(names) or len(set(files)) != len(files):
        raise RuntimeError("softtrack_cli/stage_list.py: a stage name or artifact file is listed twice")
    unknown = [s for s in PIPELINE if s not in names]
    if unknown or len(set(PIPELINE)) != len(PIPELINE):
        raise RuntimeError(f"softtrack_cli/stage_list.py: PIPELINE lists unknown or repeated stages {unknown}")


_check()


def main(argv: list[str]) -> int:
    """Print the registry: ``run``'s stages in order, then the reports; one line each with the
    stage, its artifact file and its module (``--artifacts``: the files alone, for a script)."""
    if argv not in ([], ["--artifacts"]):
        print("usage: python -m softtrack_cli.stage_list [--artifacts]", file=sys.stderr)
        return 2
    rows = [(name, ARTIFACT_FILES[name]) for name in PIPELINE] + list(REPORT_FILES.items())
    modules = {s.name: s.module for s in REGISTRY}
    for name, artifact in rows:
        print(artifact if argv else f"{name:<17} {artifact:<15} softtrack_cli/stages/{modules[name]}.py"
              + ("" if name in PIPELINE else "   (report, not in run)"))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
