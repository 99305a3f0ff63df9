"""The stage adapters import no other stage: only the shared lower layer.

A stage module (softtrack_cli/stage_list.py's ``STAGE_MODULES``) may import the stage
machinery (``softtrack_cli.stages``), the setup modules beside it (scenarios, the nonlinear
plant, the mesh, the design's choice, the other models, the convergence report), the artifact
codecs (``softtrack_cli.codecs``) and the libraries; never another stage module, so that a
stage is read, changed and tested alone and no import circle can form between stages.
"""

from __future__ import annotations

import ast
from pathlib import Path

from softtrack_cli.stage_list import STAGE_MODULES

STAGES_DIR = Path(__file__).resolve().parents[1] / "softtrack_cli" / "stages"


def sibling_imports(source: str) -> set[str]:
    """The modules of ``softtrack_cli/stages/`` a module's source imports (``from .x import``,
    ``from . import x``, ``from softtrack_cli.stages.x import``), anywhere in it."""
    found = set()
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.ImportFrom):
            continue
        if node.level == 1 and node.module:
            found.add(node.module.split(".")[0])
        elif node.level == 1:
            found.update(alias.name for alias in node.names)
        elif node.level == 0 and (node.module or "").startswith("softtrack_cli.stages."):
            found.add(node.module.split(".")[2])
    return found


def test_sibling_imports_sees_every_form():
    source = ("from . import Stage, register\nfrom .scenario_setup import x\n"
              "def f():\n    from .bound_stage import y\n    from softtrack_cli.stages.tune_stage import z\n")
    assert sibling_imports(source) == {"Stage", "register", "scenario_setup", "bound_stage", "tune_stage"}


def test_no_stage_module_imports_another():
    assert len(STAGE_MODULES) >= 10
    lower = {p.stem for p in STAGES_DIR.glob("*.py")} - set(STAGE_MODULES) - {"__init__"}
    assert {"scenario_setup", "nonlinear_setup", "mesh_setup", "design_choice", "other_models",
            "convergence_report"} <= lower
    for module in sorted(set(STAGE_MODULES)) + sorted(lower):
        imported = sibling_imports((STAGES_DIR / f"{module}.py").read_text()) & set(STAGE_MODULES)
        assert imported <= {module}, f"stages/{module}.py imports the stage module(s) {sorted(imported - {module})}"
