"""The material box (material.uncertainty, method.md §4b): vertices, the vertex models, the verdict.

The physics: the assembled stiffness is linear in E, so scaling E by (1 + δ) scales every natural
frequency by √(1 + δ); the damping vertex meets (1 + δ) ζ at the Rayleigh anchors. The verdict:
on the beam with a large damping box, exactly the vertex where the loop is unstable is named,
with its spectral radius, and the command fails as a not-certified design does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from softtrack_cli.artifacts import open_artifact
from softtrack_cli.config import load_config
from softtrack_cli.fem.mass import rayleigh_damping_ratio
from softtrack_cli.fem.modal import EIGSH_TOL, natural_frequencies
from softtrack_cli.model.uncertainty import MaterialBox, box_verdict
from softtrack_cli.stages.material_box import material_box, vertex_models
from softtrack_cli.ui import Reporter

from test_cli import beam_config, run_cli


# ------------------------------------------------------------------ the box, pure


def test_vertices_are_every_sign_combination_named_in_order():
    box = MaterialBox.from_bounds({"damping_ratio": 0.5, "young_modulus": 0.2})
    assert box.bounds == (("young_modulus", 0.2), ("damping_ratio", 0.5))
    names = [v.name for v in box.vertices]
    assert names == ["E-20_zeta-50", "E-20_zeta+50", "E+20_zeta-50", "E+20_zeta+50"]
    assert len(set(names)) == 4
    factors = {(v.factor("young_modulus"), v.factor("damping_ratio"), v.factor("density")) for v in box.vertices}
    assert factors == {(0.8, 0.5, 1.0), (0.8, 1.5, 1.0), (1.2, 0.5, 1.0), (1.2, 1.5, 1.0)}
    assert box.vertices[1].label == "E −20 %, ζ +50 %"
    assert box.describe() == "E ±20 %, ζ ±50 % (4 vertices)"
    three = MaterialBox.from_bounds({"young_modulus": 0.1, "damping_ratio": 0.1, "density": 0.05})
    assert len(three.vertices) == 8 and three.vertices[0].name == "E-10_zeta-10_rho-5"


@pytest.mark.parametrize("bounds", [{"young_modulus": -0.1}, {"young_modulus": 1.0}, {"damping_ratio": 0.0},
                                    {"poisson_ratio": 0.1}, {}])
def test_box_refuses_bounds_outside_zero_one(bounds):
    with pytest.raises(ValueError):
        MaterialBox.from_bounds(bounds)


def test_box_verdict_names_exactly_the_failing_vertices():
    box = MaterialBox.from_bounds({"young_modulus": 0.2, "damping_ratio": 0.5})
    radii = {"E-20_zeta-50": 1.0123, "E-20_zeta+50": 0.97, "E+20_zeta-50": 0.99, "E+20_zeta+50": 0.95}
    verdict = box_verdict(box, radii)
    assert not verdict.holds
    assert [(v.name, rho) for v, rho in verdict.failing] == [("E-20_zeta-50", 1.0123)]
    assert verdict.worst.name == "E-20_zeta-50" and verdict.worst_radius == 1.0123
    (reason,) = verdict.reasons
    assert "'E-20_zeta-50'" in reason and "E −20 %, ζ −50 %" in reason and "1.012300" in reason
    assert "-0.0123" in reason  # the margin 1 − ρ
    radii["E-20_zeta-50"] = 0.98
    assert box_verdict(box, radii).holds and box_verdict(box, radii).reasons == ()
    with pytest.raises(ValueError, match="E\\+20_zeta\\+50"):
        box_verdict(box, {k: v for k, v in radii.items() if k != "E+20_zeta+50"})


# ------------------------------------------------------------------ config validation


@pytest.mark.parametrize("value", [-0.2, 1.0, 1.5, 0.0])
def test_config_refuses_bounds_outside_zero_one_with_a_located_message(tmp_path, capsys, value):
    config = beam_config(tmp_path, **{"material.uncertainty": {"young_modulus": value}})
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(tmp_path / "out"))
    assert code == 2, err
    assert "Traceback" not in err
    assert "material -> uncertainty -> young_modulus" in err, err
    assert not (tmp_path / "out" / "mesh.h5").exists()


def test_config_refuses_an_empty_box_and_an_unknown_parameter(tmp_path, capsys):
    for box, where in (({}, "material -> uncertainty"), ({"poisson_ratio": 0.1}, "poisson_ratio")):
        config = beam_config(tmp_path, **{"material.uncertainty": box})
        code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(tmp_path / "out"))
        assert code == 2 and "Traceback" not in err and where in err, err


def test_the_box_does_not_change_the_nominal_model(tmp_path):
    """material.uncertainty is not part of what mesh and assemble hash: adding it rebuilds nothing."""
    plain, _ = load_config(beam_config(tmp_path))
    boxed, _ = load_config(beam_config(tmp_path, **{"material.uncertainty": {"young_modulus": 0.2}}))
    assert plain.section("mesh", "material", "assemble") == boxed.section("mesh", "material", "assemble")
    assert boxed.section("material.uncertainty")["material.uncertainty"]["young_modulus"] == 0.2
    assert plain.section("material.uncertainty")["material.uncertainty"] is None


# ------------------------------------------------------------------ the vertex models, physics


def _small_beam(tmp_path: Path, box: dict):
    path = beam_config(tmp_path, **{"mesh.box.divisions": [8, 1, 1], "material.uncertainty": box})
    config, base = load_config(path)
    from softtrack_cli.stages import run_stage_for
    from softtrack_cli.codecs.model import sampled_from_artifact

    out = tmp_path / "out"
    quiet = Reporter(quiet=True)
    run_stage_for("mesh", config, base, out, reporter=quiet)
    nominal = sampled_from_artifact(open_artifact(run_stage_for("assemble", config, base, out, reporter=quiet),
                                                  "assemble")).mech
    return config, nominal, vertex_models(config, base, out, quiet, nominal)


def test_scaling_e_scales_every_natural_frequency_by_its_square_root(tmp_path):
    delta = 0.2
    config, nominal, vertices = _small_beam(tmp_path, {"young_modulus": delta})
    assert [vm["vertex"].name for vm in vertices] == ["E-20", "E+20"]
    f0 = natural_frequencies(nominal.K, nominal.M, 8).frequencies_hz
    for vm in vertices:
        factor = vm["vertex"].factor("young_modulus")
        f = natural_frequencies(vm["sampled"].mech.K, vm["sampled"].mech.M, 8).frequencies_hz
        # K is linear in E and M does not depend on it: ω² scales by the factor exactly
        np.testing.assert_allclose(f / f0, np.sqrt(factor), rtol=100 * EIGSH_TOL)
        assert abs(f[0] / f0[0] - 1) > 0.05  # the vertex is another material indeed
        np.testing.assert_allclose(vm["sampled"].mech.M.toarray(), nominal.M.toarray(), rtol=1e-14, atol=0)


def test_the_damping_vertex_meets_the_scaled_ratio_at_the_rayleigh_anchors(tmp_path):
    delta = 0.5
    config, nominal, vertices = _small_beam(tmp_path, {"damping_ratio": delta})
    zeta = config.material.damping_ratio
    i, j = config.material.damping_modes
    for vm in vertices:
        mech = vm["sampled"].mech
        f = natural_frequencies(mech.K, mech.M, max(i, j)).frequencies_hz
        at_anchors = rayleigh_damping_ratio(f[[i - 1, j - 1]], mech.rayleigh_mass, mech.rayleigh_stiffness)
        np.testing.assert_allclose(at_anchors, zeta * vm["vertex"].factor("damping_ratio"), rtol=1e-8)
        np.testing.assert_allclose(mech.K.toarray(), nominal.K.toarray(), rtol=1e-14, atol=0)


def test_a_vertex_on_a_model_from_files_is_refused(tmp_path):
    from softtrack_cli.errors import ConfigError

    config, _ = load_config(beam_config(tmp_path, **{"material.uncertainty": {"young_modulus": 0.2}}))
    files = config.model_copy(update={"assemble": config.assemble.model_copy(update={"source": "files"})})
    with pytest.raises(ConfigError, match=r"\[material -> uncertainty\] needs a model assembled from a mesh"):
        material_box(files)


# ------------------------------------------------------------------ the verdict, end to end


def test_the_vertex_that_fails_is_the_one_reported(tmp_path, capsys):
    """A damping box of ±90 % on the beam: at ζ −90 % the design's loop is unstable (its ρ above
    1), at ζ +90 % stable. The verdict names exactly that vertex, its ρ and margin, and the
    command exits as a not-certified design does (1). The design search is given the same two
    vertex plants, and this design is unstable on the first there too."""
    config = beam_config(tmp_path, **{"material.uncertainty": {"damping_ratio": 0.9}, "reduce.order": 8,
                                      "reduce.candidate_orders": None, "reduce.table_orders": [8],
                                      "reduce.table_methods": ["irka"]})  # the order `auto` picks, no table
    out = tmp_path / "out"
    for stage in ("mesh", "assemble", "reduce", "bound", "synth-observer", "synth-controller"):
        code, _, err = run_cli(capsys, stage, str(config), "--out", str(out), "--quiet")
        assert code == 0, err
    code, _, err = run_cli(capsys, "certify", str(config), "--out", str(out))
    assert code == 1, err
    assert "Traceback" not in err
    record = yaml.safe_load((out / "certificate.yaml").read_text())
    box = record["material_box"]
    assert box["box"] == "ζ ±90 % (2 vertices)"
    assert not box["holds"] and not record["certified_for_robot"]
    assert [f["vertex"] for f in box["failing"]] == ["zeta-90"]
    rho = box["vertices"]["zeta-90"]["spectral_radius"]
    assert rho > 1 and box["failing"][0]["spectral_radius"] == rho
    assert box["vertices"]["zeta+90"]["spectral_radius"] < 1
    assert any("'zeta-90'" in why and f"{rho:.6f}" in why for why in record["reasons"]), record["reasons"]
    assert not any("zeta+90" in why for why in record["reasons"])
    assert "zeta-90" in err and f"{rho:.6f}" in err
    # the radius cross-checked on the vertex's model by another plant and another eigensolver:
    # ARPACK on the generalised-α plant, which tends to the exact modal plant as its substeps
    # shrink (at 80 substeps the two agree to 2e-4 here; at 20 its numerical damping of the
    # weakly damped vertex still hides the instability)
    from softtrack_cli.lmi.fullorder import full_order_spectral_radius
    from softtrack_cli.model.plant import AccuratePlant
    from softtrack_cli.codecs.model import sampled_from_artifact
    from softtrack_cli.codecs.design import loop_from_artifacts

    sampled = sampled_from_artifact(open_artifact(out / "models" / "zeta-90" / "model.h5", "assemble"))
    mech, h = sampled.mech, sampled.h
    assert mech.rayleigh_mass > 0
    design = loop_from_artifacts(open_artifact(out / "reduced.h5", "reduce"),
                                 open_artifact(out / "observer.h5", "synth-observer"),
                                 open_artifact(out / "controller.h5", "synth-controller"))
    plant = AccuratePlant.from_mechanical(mech, h, substeps=80, rho_inf=0.8)
    try:
        other = full_order_spectral_radius(design, plant, mech.C_m, mech.C_t, k=6, tol=1e-8)
    finally:
        plant.close()
    assert other.spectral_radius > 1
    assert abs(other.spectral_radius - rho) < 2e-3
    # bound measured η at both vertices, and the certificate rests on the largest
    bound = yaml.safe_load((out / "bound.yaml").read_text())
    etas = [v["eta"] for v in bound["material_box"]["vertices"].values()]
    assert bound["eta"] == max(etas + [bound["material_box"]["nominal"]["eta"]])
    assert record["iss"]["eta"] == bound["eta"]
    # the design search judges its candidates on the same vertices: the plants it is given
    # include both, and on the unstable one this very design is unstable there too (the same
    # exact modal plant, so the same radius to rounding)
    from softtrack_cli.lmi.fullorder import modal_spectral_radius
    from softtrack_cli.stages.tune_stage import problem_for

    problem, _, _ = problem_for(config, out)
    others = dict(problem.others)
    assert {"zeta-90", "zeta+90"} <= set(others)
    searched = modal_spectral_radius(design, others["zeta-90"]).spectral_radius
    assert searched > 1
    assert abs(searched - rho) <= 1e-9 * rho
    assert modal_spectral_radius(design, others["zeta+90"]).spectral_radius < 1
