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
