"""The stages' names, in the orders that matter, and their one-line help.

The one list the command line, ``run`` and the stage registry share: the CLI builds its
commands from it without importing a stage (``softtrack --help`` stays fast), and every stage
module registers itself under a name found here, with the help text found here.
"""

from __future__ import annotations

#: One line per stage, in the order ``softtrack --help`` lists them.
STAGE_HELP: dict[str, str] = {
    "mesh": 'Tetrahedral mesh of the body, with fixed nodes, cables and output markers.',
    "assemble": 'Linear FEM model (M, K, D, cables H, outputs C) and its sparse implicit-Euler descriptor form.',
    "reduce": 'Model-order reduction of the large model, with the H2-error table (Table I analogue).',
    "bound": 'The modelling-error bound η, the workspace level c and the reachable tip workspace.',
    "tune": 'Automatic design search: the fastest certified observer and controller keys (tune.yaml, Pareto front).',
    "synth-observer": 'Unknown-input PI observer by LMI (29), re-verified in float64.',
    "synth-controller": "Tracking controller by LMI (33'), re-verified in float64; writes gains.yaml.",
    "certify": ("ISS certificate (35) with its manifold, proved again, and the full-order loop's spectral "
                'radius on the robot.'),
    "simulate": 'The designed controller on the full-order robot: scenarios, metrics.yaml and plots.',
    "convergence": ('Convergence report: P1 and P2 on refined meshes, observed orders, Richardson estimates '
                    "(not part of `run`; assemble states the model's error against it)."),
    "export": 'The controller bundle (controller_bundle.json) and, with --format, C, MATLAB, SOFA or ROS 2 files.',
}

#: The stages ``softtrack run`` runs, in order (``convergence`` is a report of its own; ``tune``
#: runs only when the config leaves the design free).
PIPELINE: tuple[str, ...] = ("mesh", "assemble", "reduce", "bound", "tune", "synth-observer", "synth-controller",
                             "simulate", "certify", "export")
