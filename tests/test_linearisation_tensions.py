"""The tangent at a bent equilibrium (``assemble.linearisation_tensions``, method.md §10).

The robot held bent by its cables is another linear model of it: the corotational body's
tangent at the static equilibrium under the given tensions. On the small beam of
``configs/beam.yaml``: with the tensions equal to the pretension it is the ordinary
equilibrium tangent; with one cable pulled by δ more, the equilibrium moves by the linear
static response ``K⁻¹ Hᵀ δ e₁`` up to a second-order remainder (the relative difference halves
when δ halves), and the tangent changes with the bend; malformed tensions are refused at
their key.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse.linalg as sla
from pydantic import ValidationError

from softtrack_cli.artifacts import open_artifact
from softtrack_cli.config import AssembleSection
from softtrack_cli.codecs.model import sampled_from_artifact

from test_cli import beam_config, run_cli

PRETENSION = 0.05  # N, the beam's


def assembled(tmp_path: Path, capsys, name: str, tensions: list[float] | None):
    """The beam's model linearised at the equilibrium under ``tensions`` (None: the pretension)."""
    config = beam_config(tmp_path, **{"assemble.linearisation": "equilibrium",
                                      "assemble.linearisation_tensions": tensions})
    out = tmp_path / name
    for stage in ("mesh", "assemble"):
        code, stdout, err = run_cli(capsys, stage, str(config), "--out", str(out))
        assert code == 0, err + stdout
    mech = sampled_from_artifact(open_artifact(out / "model.h5", "assemble")).mech
    return mech


def test_tensions_need_the_equilibrium_linearisation_and_must_pull():
    outputs = {"measured": ["tip.x", "cable1"], "tracked": ["tip.x"]}
    with pytest.raises(ValidationError, match="set linearisation: equilibrium"):
        AssembleSection.model_validate({**outputs, "linearisation_tensions": [0.1, 0.1]})
    with pytest.raises(ValidationError, match="cables only pull"):
        AssembleSection.model_validate({**outputs, "linearisation": "equilibrium",
                                        "linearisation_tensions": [0.1, -0.1]})
    AssembleSection.model_validate({**outputs, "linearisation": "equilibrium", "linearisation_tensions": [0.1, 0.2]})


def test_one_tension_per_cable_is_asked_at_its_key(tmp_path, capsys):
    config = beam_config(tmp_path, **{"assemble.linearisation": "equilibrium",
                                      "assemble.linearisation_tensions": [0.1, 0.1, 0.1]})
    out = tmp_path / "out"
    assert run_cli(capsys, "mesh", str(config), "--out", str(out))[0] == 0
    code, _, err = run_cli(capsys, "assemble", str(config), "--out", str(out))
    assert code == 2
    assert "[assemble -> linearisation_tensions]" in err and "3 tension(s) for 4 cables" in err
    assert not (out / "model.h5").exists()


def test_the_bent_tangent_is_the_pretension_s_at_the_pretension_and_moves_as_the_static_response(tmp_path, capsys):
    base = assembled(tmp_path, capsys, "base", None)
    same = assembled(tmp_path, capsys, "same", [PRETENSION] * 4)
    scale = abs(base.K).max()
    assert abs(same.K - base.K).max() <= 1e-12 * scale
    np.testing.assert_allclose(same.equilibrium, base.equilibrium, rtol=0, atol=1e-12 * np.abs(base.equilibrium).max())

    # pull cable 1 by δ more: u0(δ) − u0(0) = K⁻¹ Hᵀ e₁ δ + O(δ²)
    unit = sla.spsolve(base.K.tocsc(), base.H.T.toarray()[:, 0])
    gaps = []
    for delta in (0.02, 0.01):
        bent = assembled(tmp_path, capsys, f"bent{delta}", [PRETENSION + delta] + [PRETENSION] * 3)
        moved = bent.equilibrium - base.equilibrium
        gaps.append(np.linalg.norm(moved - delta * unit) / np.linalg.norm(delta * unit))
        # the bend changes the tangent (the rotated elements, the cables' geometric stiffness)
        assert abs(bent.K - base.K).max() > 1e-6 * scale
    assert gaps[0] < 0.05
    ratio = gaps[0] / gaps[1]
    assert 1.6 < ratio < 2.5, gaps  # first order in δ: the remainder is second order
