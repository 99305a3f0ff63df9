"""Scene units: a robot written in a SOFA scene's units (mm, kg, s) is the same robot.

SoftRobots scenes are in mm, kg and s: the force unit is 1 mN, the pressure unit 1 kPa
(``youngModulus=450`` is 450 kPa), the density unit 1 kg/mm³ = 10⁹ kg/m³. A config that
says ``units: {length: mm}`` must give the same M, K, D, H, C as the SI config, to rounding.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from softtrack_cli.artifacts import open_artifact
from softtrack_cli.config import PipelineConfig, load_config
from softtrack_cli.errors import ConfigError
from softtrack_cli.units import factor

from test_cli import run_cli

ROOT = Path(__file__).resolve().parents[1]


def _scaled(points, f):
    return (np.asarray(points, dtype=float) * f).tolist()


def beam_si() -> dict:
    return yaml.safe_load((ROOT / "configs" / "beam.yaml").read_text())


def beam_mm() -> dict:
    """configs/beam.yaml written as a SoftRobots scene would be: mm, kg, s."""
    c = beam_si()
    c["units"] = {"length": "mm", "mass": "kg"}
    c["mesh"]["box"].update(length=100.0, width=10.0, height=10.0)
    c["material"]["young_modulus"] = 450.0  # kPa = mN/mm²
    c["material"]["density"] = 1.07e-6  # kg/mm³
    c["assemble"]["actuation"] = {"pretension": 50.0, "tension_min": 0.0, "tension_max": 500.0}  # mN
    sim = c["simulate"]
    sim["point_to_point"]["targets"] = _scaled(sim["point_to_point"]["targets"], 1e3)
    sim["push"]["target"] = _scaled(sim["push"]["target"], 1e3)
    sim["push"]["force"] = _scaled(sim["push"]["force"], 1e3)  # mN
    sim["sinusoid"]["amplitude"] = 2.0
    return c


def _write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _assemble(tmp_path: Path, name: str, data: dict, capsys) -> dict:
    config = _write(tmp_path / f"{name}.yaml", data)
    out = tmp_path / name
    for stage in ("mesh", "assemble"):
        code, _, err = run_cli(capsys, stage, str(config), "--out", str(out), "-q")
        assert code == 0, err
    art = open_artifact(out / "model.h5", "assemble")
    return {k: art.read(k) for k in ("M", "K", "D", "H", "C_m", "C_t", "pretension", "tension_max")}


def _same(a, b, rtol=1e-12):
    import scipy.sparse as sp

    if sp.issparse(a):
        a, b = a.toarray(), b.toarray()
    scale = np.abs(a).max()
    assert np.abs(a - b).max() <= rtol * scale


def test_beam_in_mm_gives_the_same_matrices_as_in_si(tmp_path, capsys):
    si = _assemble(tmp_path, "si", beam_si(), capsys)
    mm = _assemble(tmp_path, "mm", beam_mm(), capsys)
    for key in ("M", "K", "D", "H", "C_m", "C_t", "pretension", "tension_max"):
        _same(si[key], mm[key])


def test_imported_mesh_in_mm_without_scale_and_total_mass(tmp_path, capsys):
    """The finger's mesh is in mm: an SI config scales it by 0.001, a mm config takes it as
    is (scale 1 = the config's unit). A total mass (SOFA UniformMass totalMass) gives the
    same M as the density with ρ · volume = totalMass."""
    from softtrack_cli.mesh.importers import read_tet_mesh
    from softtrack_cli.fem.elasticity import shape_gradients

    si = yaml.safe_load((ROOT / "configs" / "finger.yaml").read_text())
    si["mesh"]["import"]["path"] = str(ROOT / "meshes" / "finger.msh")
    nodes, tets = read_tet_mesh(ROOT / "meshes" / "finger.msh", scale=1e-3)
    total = si["material"]["density"] * float(shape_gradients(nodes, tets)[1].sum())  # kg
    mm = yaml.safe_load(yaml.safe_dump(si))
    mm["units"] = {"length": "mm"}
    del mm["mesh"]["import"]["scale"]
    mm["mesh"]["fixed"] = [{"plane": [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]], "tolerance": 1e-3}]
    for cable in mm["mesh"]["cables"]:
        cable["points"] = _scaled(cable["points"], 1e3)
    mm["mesh"]["markers"][0]["point"] = _scaled(mm["mesh"]["markers"][0]["point"], 1e3)
    mm["material"]["young_modulus"] = 450.0
    del mm["material"]["density"]
    mm["material"]["total_mass"] = total
    mm["assemble"]["actuation"] = {k: 1e3 * v for k, v in si["assemble"]["actuation"].items()}
    a = _assemble(tmp_path, "finger_si", si, capsys)
    b = _assemble(tmp_path, "finger_mm", mm, capsys)
    for key in ("M", "K", "D", "H", "C_m", "C_t", "tension_max"):
        _same(a[key], b[key])


@pytest.mark.parametrize("dimension, length, mass, expected", [
    ("length", "mm", "kg", 1e-3),
    ("pressure", "mm", "kg", 1e3),  # mN/mm² = kPa
    ("density", "mm", "kg", 1e9),
    ("force", "mm", "kg", 1e-3),  # mN
    ("mass", "mm", "g", 1e-3),
    ("pressure", "mm", "g", 1.0),  # µN/mm² = Pa
    ("force", "cm", "g", 1e-5),  # dyn
])
def test_unit_factors(dimension, length, mass, expected):
    assert float(factor(dimension, length, mass)) == pytest.approx(expected, rel=1e-15)


def test_conversion_touches_dimensioned_keys_only_and_not_defaults():
    raw = beam_mm()
    raw["mesh"]["fixed"] = [{"plane": [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], "tolerance": 0.001}]
    raw["mesh"]["attach_tolerance"] = 2.0
    raw["mesh"]["cables"] = [{"name": "c1", "points": [[0.0, 5.0, 5.0], [50.0, 5.0, 5.0]], "has_pull_point": False}]
    c = PipelineConfig.model_validate(raw)
    assert c.mesh.box.length == pytest.approx(0.1, rel=1e-15)
    assert c.mesh.fixed[0].plane == ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))  # the normal is a direction
    assert c.mesh.fixed[0].tolerance == pytest.approx(1e-6)
    assert c.mesh.attach_tolerance == pytest.approx(2e-3)
    assert c.mesh.cables[0].points[1] == pytest.approx((0.05, 0.005, 0.005))
    assert c.mesh.cables[0].has_pull_point is False
    assert c.material.young_modulus == pytest.approx(450e3)
    assert c.material.density == pytest.approx(1070.0)
    assert c.material.poisson_ratio == 0.45 and c.assemble.h == 0.04  # no dimension / time: as written
    assert c.assemble.actuation.tension_max == pytest.approx(0.5)
    assert c.simulate.push.force == pytest.approx((0.0, 0.0, 0.002))
    assert c.bound.f_min == 0.2 and c.certify.s_bar is None  # untouched and defaults
    assert PipelineConfig.model_validate(beam_si()).mesh.fixed is None  # SI config: nothing converted
    # once loaded the config is SI and says so: validating its dump again converts nothing
    assert c.units.length == "m"
    again = PipelineConfig.model_validate(c.model_dump(mode="json", by_alias=True))
    assert again == c


def test_bad_units_and_values_are_located(tmp_path):
    raw = beam_mm()
    raw["units"]["length"] = "inch"
    with pytest.raises(ConfigError, match=r"\[units -> length\] Input should be 'm', 'cm' or 'mm'"):
        load_config(_write(tmp_path / "c.yaml", raw))
    raw = beam_mm()
    raw["material"]["young_modulus"] = -450.0
    with pytest.raises(ConfigError, match=r"(?s)\[material -> young_modulus\].*-450000.*converted from the config's units"):
        load_config(_write(tmp_path / "c.yaml", raw))


def test_null_means_not_given_and_mass_is_a_density_or_a_total(tmp_path):
    raw = beam_si()
    raw["material"] = {"young_modulus": 450e3, "rayleigh_mass": 0.1, "rayleigh_stiffness": 0.1,
                       "damping_ratio": None, "damping_frequencies": None, "total_mass": 0.01, "density": None}
    mat = load_config(_write(tmp_path / "c.yaml", raw))[0].material
    assert mat.uses_coefficients and mat.total_mass == 0.01
    raw["material"].update(density=1000.0)
    with pytest.raises(ConfigError, match=r"\[material\] .*give either 'density' or 'total_mass', not both"):
        load_config(_write(tmp_path / "c.yaml", raw))
    raw["material"].update(density=None, damping_ratio=0.05)
    with pytest.raises(ConfigError, match=r"give either the Rayleigh coefficients or a damping ratio"):
        load_config(_write(tmp_path / "c.yaml", raw))


def test_matrix_files_need_kg(tmp_path):
    raw = beam_si()
    raw["units"] = {"mass": "g"}
    raw["assemble"]["source"] = "files"
    raw["assemble"]["files"] = {"cables": "H.mtx", "outputs": "C.mtx", "mass": "M.mtx", "stiffness": "K.mtx"}
    with pytest.raises(ConfigError, match=r"matrix files .* are read in kg and N/m"):
        load_config(_write(tmp_path / "c.yaml", raw))
