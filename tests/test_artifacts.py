"""Artifacts: round trip, provenance, atomic writes, kind/schema/staleness checks."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import scipy.sparse as sp

from softtrack_cli import artifacts
from softtrack_cli.artifacts import open_artifact, require_fresh, staleness, write_artifact
from softtrack_cli.errors import ArtifactError


def _payload():
    rng = np.random.default_rng(0)
    return {
        "matrix": sp.random(30, 20, density=0.2, random_state=1, format="csr"),
        "nested": {"values": rng.standard_normal((5, 3)), "names": ["a", "b"], "flag": True},
        "scalar": 3.5,
        "text": "hello",
    }


def test_round_trip_and_sparse_layout(tmp_path):
    path = tmp_path / "mesh.h5"
    payload = _payload()
    write_artifact(path, "mesh", payload, config_sections={"mesh": {"a": 1}})
    art = open_artifact(path, "mesh")
    got = art.read_all()
    assert (got["matrix"] != payload["matrix"]).nnz == 0
    np.testing.assert_array_equal(got["nested"]["values"], payload["nested"]["values"])
    assert got["nested"]["names"] == ["a", "b"]
    assert got["scalar"] == 3.5 and got["text"] == "hello"
    with h5py.File(path) as f:  # CSC layout readable without softtrack
        g = f["data/matrix"]
        assert g.attrs["sparse_format"] == "csc"
        rebuilt = sp.csc_matrix((g["data"][()], g["indices"][()], g["indptr"][()]), shape=tuple(g["shape"][()]))
        assert abs(rebuilt - payload["matrix"]).max() == 0
        assert f.attrs["stage"] == "mesh" and f.attrs["softtrack_schema"] == artifacts.SCHEMA_VERSION
        assert "tool_version" in f.attrs and "config_hash" in f.attrs


def test_content_hash_is_deterministic_and_sensitive(tmp_path):
    h1 = write_artifact(tmp_path / "a.h5", "mesh", _payload(), config_sections={"mesh": {"a": 1}})
    h2 = write_artifact(tmp_path / "b.h5", "mesh", _payload(), config_sections={"mesh": {"a": 1}})
    assert h1 == h2
    changed = _payload()
    changed["nested"]["values"][0, 0] += 1e-12
    assert write_artifact(tmp_path / "c.h5", "mesh", changed, config_sections={"mesh": {"a": 1}}) != h1
    assert write_artifact(tmp_path / "d.h5", "mesh", _payload(), config_sections={"mesh": {"a": 2}}) != h1


def test_wrong_stage_missing_truncated_and_foreign(tmp_path):
    path = tmp_path / "mesh.h5"
    write_artifact(path, "mesh", _payload(), config_sections={})
    with pytest.raises(ArtifactError, match="stage 'mesh', expected one of stage 'assemble'"):
        open_artifact(path, "assemble")
    with pytest.raises(ArtifactError, match="missing artifact"):
        open_artifact(tmp_path / "nope.h5", "mesh")
    truncated = tmp_path / "trunc.h5"
    truncated.write_bytes(path.read_bytes()[:600])
    with pytest.raises(ArtifactError, match="unreadable or truncated"):
        open_artifact(truncated, "mesh")
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = 1
    with pytest.raises(ArtifactError, match="not a softtrack artifact"):
        open_artifact(foreign, "mesh")


def test_staleness_by_config_and_upstream(tmp_path):
    up = tmp_path / "mesh.h5"
    write_artifact(up, "mesh", {"x": np.arange(3)}, config_sections={"mesh": {"a": 1}})
    mesh = open_artifact(up, "mesh")
    down = tmp_path / "model.h5"
    write_artifact(down, "assemble", {"y": 1.0}, config_sections={"assemble": {"h": 0.04}}, upstream={"mesh": mesh})
    model = open_artifact(down, "assemble")
    assert staleness(model, {"assemble": {"h": 0.04}}, {"mesh": mesh}) is None
    assert "config section" in staleness(model, {"assemble": {"h": 0.05}}, {"mesh": mesh})
    write_artifact(up, "mesh", {"x": np.arange(4)}, config_sections={"mesh": {"a": 1}})
    with pytest.raises(ArtifactError, match="'mesh' artifact .* changed.*softtrack assemble"):
        require_fresh(model, {"assemble": {"h": 0.04}}, {"mesh": open_artifact(up, "mesh")})


def test_an_artifact_written_by_other_code_is_stale(tmp_path, monkeypatch):
    """The build of the code that wrote an artifact is recorded; another build (an upgrade,
    an edited checkout) makes it stale, and a file that records none is stale too."""
    path = tmp_path / "mesh.h5"
    write_artifact(path, "mesh", {"x": np.arange(3)}, config_sections={"mesh": {"a": 1}})
    art = open_artifact(path, "mesh")
    assert art.tool_build == artifacts.tool_build() and len(art.tool_build) == 16
    assert staleness(art, {"mesh": {"a": 1}}, {}) is None
    monkeypatch.setattr(artifacts, "tool_build", lambda: "0123456789abcdef")
    why = staleness(art, {"mesh": {"a": 1}}, {})
    assert "other softtrack code" in why and art.tool_build in why and "0123456789abcdef" in why
    monkeypatch.undo()
    with h5py.File(path, "a") as f:
        del f.attrs["tool_build"]
    assert "not recorded" in staleness(open_artifact(path, "mesh"), {"mesh": {"a": 1}}, {})


def test_source_hash_follows_the_bytes_not_the_times(tmp_path):
    import os

    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "a.py").write_text("x = 1\n")
    (tmp_path / "pkg" / "b.py").write_text("y = 2\n")
    (tmp_path / "pkg" / "notes.txt").write_text("not code")
    first = artifacts.source_hash(tmp_path / "pkg")
    os.utime(tmp_path / "pkg" / "a.py", (0, 0))
    (tmp_path / "pkg" / "notes.txt").write_text("other")
    assert artifacts.source_hash(tmp_path / "pkg") == first
    (tmp_path / "pkg" / "b.py").write_text("y = 3\n")
    assert artifacts.source_hash(tmp_path / "pkg") != first
    (tmp_path / "pkg" / "b.py").write_text("y = 2\n")
    (tmp_path / "pkg" / "b.py").rename(tmp_path / "pkg" / "c.py")  # same bytes, other file
    assert artifacts.source_hash(tmp_path / "pkg") != first


def test_failed_write_leaves_nothing(tmp_path):
    path = tmp_path / "mesh.h5"
    with pytest.raises(TypeError):
        write_artifact(path, "mesh", {"bad": object()}, config_sections={})
    assert list(tmp_path.iterdir()) == []
