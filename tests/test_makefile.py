"""The Makefile runs the pipeline as file targets, and re-runs only what changed (issue: Make)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="GNU make not installed")


def make(config: Path, out: Path, *args: str) -> subprocess.CompletedProcess:
    softtrack = f"{sys.executable} -m softtrack_cli"
    return subprocess.run(
        ["make", "-C", str(REPO), f"CONFIG={config}", f"OUT={out}", f"SOFTTRACK={softtrack}", *args],
        capture_output=True, text=True, timeout=900,
    )


def content_hashes(out: Path) -> dict[str, str]:
    import h5py

    hashes = {}
    for path in sorted(out.glob("*.h5")):
        with h5py.File(path, "r") as f:
            hashes[path.name] = str(f.attrs["content_hash"])
    return hashes


@pytest.mark.slow
def test_make_runs_the_pipeline_then_reruns_nothing(tmp_path):
    config = tmp_path / "beam.yaml"
    shutil.copy(REPO / "configs" / "beam.yaml", config)
    out = tmp_path / "build"
    first = make(config, out, "-j2")
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    for name in ("mesh.h5", "model.h5", "reduced.h5", "bound.h5", "observer.h5", "controller.h5",
                 "gains.yaml", "certificate.h5", "certificate.yaml", "simulation.h5", "metrics.yaml"):
        assert (out / name).stat().st_size > 0, name
    hashes = content_hashes(out)

    # nothing changed: make runs no command at all
    second = make(config, out)
    assert second.returncode == 0
    assert "softtrack_cli" not in second.stdout, second.stdout

    # the config's file time changed but not its content: make calls the stages, and each
    # one skips by provenance hash without rewriting its artifact
    config.write_text(config.read_text())
    third = make(config, out)
    assert third.returncode == 0, third.stderr[-3000:]
    assert third.stdout.count("is up to date") >= 7, third.stdout
    assert content_hashes(out) == hashes


def makefile_stage_rules() -> dict[str, tuple[set[str], set[str]]]:
    """The Makefile's stage rules: stage -> (targets, prerequisites), each rule found by its
    recipe ``$(SOFTTRACK) <stage> $(CONFIG) --out $(OUT)`` (``$(DESIGN)`` is the design search's
    artifact when the config leaves the design free, nothing otherwise)."""
    import re

    lines = (REPO / "Makefile").read_text().splitlines()
    rules = {}
    for head, recipe in zip(lines, lines[1:]):
        match = re.fullmatch(r"\t\$\(SOFTTRACK\) (\S+) \$\(CONFIG\) --out \$\(OUT\)", recipe)
        if match is None:
            continue
        targets, _, prerequisites = head.partition(":")
        rules[match[1]] = (set(targets.replace("&", "").split()), set(prerequisites.split()))
    return rules


def registry_mismatches(rules: dict[str, tuple[set[str], set[str]]]) -> list[str]:
    """What the Makefile's stage rules get wrong against the stage registry: a stage of ``run``
    (softtrack_cli/stage_list.py) without its rule or its artifact, or a rule that does not wait
    for an artifact the stage may read under a bundled config (directly or through the rules
    before it)."""
    from softtrack_cli.config import load_config
    from softtrack_cli.stage_list import ARTIFACT_FILES, PIPELINE
    from softtrack_cli.stages import STAGES
    from softtrack_cli.stages.design_choice import uses_tune

    wrong = []
    if set(rules) != set(PIPELINE):
        wrong.append(f"the Makefile's stage rules are for {sorted(rules)}, the registry's run has {sorted(PIPELINE)}")
    made_by = {}
    for stage, (targets, _) in rules.items():
        if f"$(OUT)/{ARTIFACT_FILES.get(stage)}" not in targets:
            wrong.append(f"the rule of {stage} does not make {ARTIFACT_FILES.get(stage)}")
        made_by.update({t: stage for t in targets})

    def before(stage: str, design: str) -> set[str]:
        out: set[str] = set()
        for p in rules.get(stage, (set(), set()))[1]:
            p = design if p == "$(DESIGN)" else p
            if p in made_by and made_by[p] not in out:
                out |= {made_by[p]} | before(made_by[p], design)
        return out

    for path in sorted((REPO / "configs").glob("*.yaml")):
        config, _ = load_config(path)
        design = f"$(OUT)/{ARTIFACT_FILES['tune']}" if uses_tune(config) else ""
        for stage in PIPELINE:
            missing = set(STAGES[stage].upstream(config)) - before(stage, design)
            if missing:
                wrong.append(f"{path.name}: the rule of {stage} does not wait for {sorted(missing)}")
    return wrong


def test_the_makefile_rules_follow_the_stage_registry():
    assert sorted((REPO / "configs").glob("*.yaml"))
    assert registry_mismatches(makefile_stage_rules()) == []


def test_a_makefile_rule_that_misses_an_upstream_artifact_is_found():
    """The check can fail: a simulate rule without bound.h5, or no export rule."""
    rules = makefile_stage_rules()
    targets, prerequisites = rules["simulate"]
    broken = {**rules, "simulate": (targets, prerequisites - {"$(OUT)/bound.h5"})}
    assert any("rule of simulate does not wait for ['bound']" in w for w in registry_mismatches(broken))
    assert any("registry's run has" in w for w in registry_mismatches({k: v for k, v in rules.items() if k != "export"}))
