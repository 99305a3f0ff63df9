"""Completion of the tracking for over-actuated robots (fem/completion.py, method.md §6).

The added rows ``c_jᵀ δ`` must have DC gains ``c_jᵀ G_H`` that are orthonormal and
orthogonal to the tracked outputs' DC gain ``G_t`` (checked against an independent sparse
solve), reach the lowest condition number any completion can have, and leave the least-norm
tensions at rest. On the trunk (four cables at 90°) the one added row is the saddle pattern.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import yaml

from softtrack_cli.artifacts import open_artifact
from softtrack_cli.errors import DesignImpossibleError
from softtrack_cli.fem.build import build_mechanical_model
from softtrack_cli.fem.completion import complete_model, complete_tracking
from softtrack_cli.mesh.trunk import TrunkParams, trunk_mesh

from test_cli import beam_config, run_cli

ROOT = Path(__file__).resolve().parents[1]


def trunk_model(n_cables: int):
    body = trunk_mesh(TrunkParams(cable_angles_deg=tuple(360.0 * k / n_cables for k in range(n_cables))))
    return build_mechanical_model(
        body, young_modulus=450e3, poisson_ratio=0.45, density=1070.0, rayleigh_mass=2.6, rayleigh_stiffness=1.25e-3,
        lumped_mass=False, measured=["tip"], tracked=["tip.x", "tip.y", "tip.z"],
        pretension=0.1, tension_min=0.0, tension_max=1.5,
    )


def independent_gains(mech):
    """G_t and G_H by SciPy's own sparse solve (not the project's factorisation)."""
    X = spla.spsolve(sp.csc_matrix(mech.K), mech.H.T.toarray())
    return mech.C_t[:3] @ X, mech.H @ X


@pytest.fixture(scope="module")
def trunk4():
    return trunk_model(4)


@pytest.fixture(scope="module")
def trunk8():
    return trunk_model(8)


def test_trunk_fourth_combination_is_the_saddle(trunk4):
    completed, c = complete_model(trunk4)
    assert completed.tracked_names == ("tip.x", "tip.y", "tip.z", "internal1")
    row = c.coefficients[0]
    saddle = np.array([1.0, -1.0, 1.0, -1.0])
    cosine = abs(row @ saddle) / (np.linalg.norm(row) * 2.0)
    # The mesh's rings carry 6j nodes, so the trunk is 4-fold symmetric only approximately:
    # measured cosine 0.999995 and coefficients within 0.7 % of ±1.
    assert cosine > 0.9999
    assert np.abs(np.abs(row) - 1.0).max() < 0.01
    assert np.all(np.sign(row) == np.sign(row[0]) * saddle)
    # the added row is c @ H, tracked with the others
    np.testing.assert_allclose(completed.C_t[3].toarray(), (sp.csr_matrix(row) @ trunk4.H).toarray(), atol=1e-15)


def test_eight_cables_five_combinations_orthogonal_to_the_tip_dc_gain(trunk8):
    completed, c = complete_model(trunk8)
    assert c.coefficients.shape == (5, 8) and completed.C_t.shape[0] == 8
    G_t, G_H = independent_gains(trunk8)
    dc_rows = c.coefficients @ G_H  # DC gains of the five combinations, (5, 8)
    # orthogonal to every row of the tip's DC gain, in tension space
    cross = (dc_rows / np.linalg.norm(dc_rows, axis=1)[:, None]) @ (G_t / np.linalg.norm(G_t, axis=1)[:, None]).T
    assert np.abs(cross).max() < 1e-9
    # and orthogonal to each other: the normalised square DC gain has the tip rows' condition
    unit = dc_rows / np.linalg.norm(dc_rows, axis=1)[:, None]
    np.testing.assert_allclose(unit @ unit.T, np.eye(5), atol=1e-9)
    tip_rows = G_t / np.linalg.norm(G_t, axis=1)[:, None]
    assert c.condition_square == pytest.approx(np.linalg.cond(tip_rows), rel=1e-9)
    assert c.orthogonality < 1e-12


def test_no_completion_is_better_conditioned():
    """Interlacing: any completion's (row-normalised) square DC gain is at least as badly
    conditioned as the tracked rows alone, which the chosen one attains."""
    rng = np.random.default_rng(4)
    m, p_t = 6, 2
    A = rng.standard_normal((m, m))
    G_H = A @ A.T + m * np.eye(m)
    G_t = rng.standard_normal((p_t, m))
    c = complete_tracking(G_t, G_H, [f"c{i}" for i in range(m)], ["y1", "y2"])
    G_n = G_t / np.linalg.norm(G_t, axis=1)[:, None]
    assert c.condition_square == pytest.approx(np.linalg.cond(G_n), rel=1e-12)
    for _ in range(200):
        N = rng.standard_normal((m - p_t, m))
        rows = N @ G_H
        square = np.vstack([G_n, rows / np.linalg.norm(rows, axis=1)[:, None]])
        assert np.linalg.cond(square) >= c.condition_square * (1 - 1e-12)


def test_combinations_at_zero_leave_the_least_norm_tensions():
    """With the added rows held at 0, the static tensions that put the tracked outputs at y
    are the minimum-norm ones, G_t⁺ y."""
    rng = np.random.default_rng(5)
    m, p_t = 5, 3
    A = rng.standard_normal((m, m))
    G_H = A @ A.T + np.eye(m)
    G_t = rng.standard_normal((p_t, m))
    c = complete_tracking(G_t, G_H, [f"c{i}" for i in range(m)], ["a", "b", "d"])
    y = rng.standard_normal(p_t)
    u = np.linalg.solve(np.vstack([G_t, c.coefficients @ G_H]), np.r_[y, np.zeros(m - p_t)])
    np.testing.assert_allclose(u, np.linalg.pinv(G_t) @ y, atol=1e-12)
    # each internal pattern is invisible to the tracked outputs and seen by its own row only
    np.testing.assert_allclose(G_t @ c.internal_patterns.T, 0.0, atol=1e-12)
    np.testing.assert_allclose(c.coefficients @ G_H @ c.internal_patterns.T, np.diag(c.dc_scale), atol=1e-12)
    assert np.all(np.diff(c.compliance) <= 0)  # ordered from the most compliant pattern
    assert np.all(c.coefficients.max(axis=1) == 1.0)


def test_dependent_tracked_outputs_are_refused():
    G_H = np.eye(3)
    G_t = np.array([[1.0, 2.0, 0.0], [2.0, 4.0, 0.0]])
    with pytest.raises(DesignImpossibleError, match=r"not independent at DC"):
        complete_tracking(G_t, G_H, ["a", "b", "c"], ["y1", "y2"])


def test_assemble_completes_records_and_can_be_turned_off(tmp_path, capsys):
    config = beam_config(tmp_path, **{"assemble.tracked": ["tip.y", "tip.z"]})
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(out), "-q")
    assert code == 0, err
    code, stdout, err = run_cli(capsys, "assemble", str(config), "--out", str(out))
    assert code == 0, err
    assert "added 2 internal combinations of the cable displacements, tracked at 0" in stdout
    assert "internal1 = " in stdout and "internal2 = " in stdout and "the lowest possible" in stdout
    art = open_artifact(out / "model.h5", "assemble")
    assert art.read("tracked_names") == ["tip.y", "tip.z", "internal1", "internal2"]
    coeff = art.read("completion/coefficients")
    assert coeff.shape == (2, 4) and art.read("completion/cable_names") == ["cable1", "cable2", "cable3", "cable4"]
    np.testing.assert_allclose(art.read("C_t")[2:].toarray(), (sp.csr_matrix(coeff) @ art.read("H")).toarray(), atol=1e-15)
    assert "null space" in art.read("completion/reason")

    config = beam_config(tmp_path, **{"assemble.tracked": ["tip.y", "tip.z"], "assemble.complete_tracking": "off"})
    code, _, err = run_cli(capsys, "assemble", str(config), "--out", str(out), "-q")  # same mesh
    assert code == 0, err
    off = open_artifact(out / "model.h5", "assemble")
    assert off.read("tracked_names") == ["tip.y", "tip.z"] and "completion" not in off.keys()


def test_named_combinations_still_make_the_tracking_square(tmp_path, capsys):
    """configs/beam.yaml tracks the tip and its own saddle row: nothing is added."""
    config = beam_config(tmp_path)
    out = tmp_path / "out"
    for stage in ("mesh", "assemble"):
        code, _, err = run_cli(capsys, stage, str(config), "--out", str(out), "-q")
        assert code == 0, err
    art = open_artifact(out / "model.h5", "assemble")
    assert art.read("tracked_names") == ["tip.x", "tip.y", "tip.z", "saddle"] and "completion" not in art.keys()


def _trunk8_config(tmp_path: Path, **sections) -> Path:
    data = yaml.safe_load((ROOT / "configs" / "trunk.yaml").read_text())
    data["mesh"]["trunk"]["n_cables"] = 8
    data["assemble"]["measured"] = ["tip.x", "tip.y", "tip.z"] + [f"cable{i}" for i in range(1, 9)]
    data["assemble"]["tracked"] = ["tip.x", "tip.y", "tip.z"]
    # the default design keys, on the robot alone (the bundled trunk's searched keys and its
    # refined model are for the four-cable trunk)
    for key in ("observer", "controller", "certify"):
        data.pop(key, None)
    data["tune"] = {"enabled": "off"}
    data.update(sections)
    config = tmp_path / "trunk8.yaml"
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    return config


@pytest.mark.slow
def test_eight_cable_trunk_tracking_the_tip_alone_is_certified_with_the_defaults(tmp_path, capsys):
    """The whole pipeline on the trunk with eight cables, tracking tip.x, tip.y, tip.z only
    (five internal rows added), with no design key: the model-following law has no condition on
    the order (the decoupled reference model needed r a multiple of 8), and the design is
    certified for the robot. Its order is 22: eight cables excite the 27 Hz pair more than
    four do, and at the four-cable trunk's r = 18 (or the automatic 20) η is 0.40–0.55 and the
    manifold 2.7–6.5 times c; at 22, η = 0.059 and the manifold 4.5 % of c."""
    config = _trunk8_config(tmp_path, reduce={"order": 22})
    code, stdout, err = run_cli(capsys, "run", str(config), "--out", str(tmp_path / "out"))
    assert code == 0, err + stdout
    assert "added 5 internal combinations" in stdout
    cert = open_artifact(tmp_path / "out" / "certificate.h5", "certify")
    assert cert.read("certified_for_robot")
