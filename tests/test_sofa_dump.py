"""The SofaPython3 dump script (softtrack_cli/sofa/dump_scene.py) on stand-in SOFA scenes.

SOFA is not on PyPI: tests/sofa_standin/Sofa serves scenes through SofaPython3's API
shapes. The dump's output must run through ``softtrack mesh`` and ``softtrack assemble``.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from softtrack_cli.artifacts import open_artifact
from softtrack_cli.mesh.trunk import TrunkParams, trunk_mesh
from softtrack_cli.sofa.dump_scene import DumpError, dump_scene, length_unit_from_gravity, to_yaml

from test_cli import run_cli

HERE = Path(__file__).resolve().parent
STANDIN = HERE / "sofa_standin"
SCENE = STANDIN / "scenes" / "trunk8.py"


@pytest.fixture()
def sofa(monkeypatch):
    monkeypatch.syspath_prepend(str(STANDIN))
    for name in [m for m in sys.modules if m == "Sofa" or m.startswith("Sofa.")]:
        monkeypatch.delitem(sys.modules, name)
    import Sofa.Core
    import Sofa.Simulation

    return Sofa


def write_trunk_vtk(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The bundled trunk generator's mesh, in mm, as a legacy VTK file (what SOFA loads)."""
    import meshio

    body = trunk_mesh(TrunkParams())
    nodes = body.nodes * 1e3
    meshio.write(str(path), meshio.Mesh(nodes, [("tetra", body.tets)]), file_format="vtk", binary=False)
    return nodes, body.tets


def load_scene(sofa, mesh: Path):
    spec = importlib.util.spec_from_file_location("trunk8_scene", SCENE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.MESH = str(mesh)
    root = sofa.Core.Node("root")
    module.createScene(root)
    sofa.Simulation.init(root)
    return root


def test_dump_of_a_softrobots_trunk_runs_through_mesh_and_assemble(sofa, tmp_path, capsys):
    nodes, _ = write_trunk_vtk(tmp_path / "trunk.vtk")
    root = load_scene(sofa, tmp_path / "trunk.vtk")
    result = dump_scene(root, tmp_path / "robot", name="trunk8")
    config = result.config

    # what the scene says, in its units
    assert config["units"] == {"length": "mm", "mass": "kg", "time": "s"}  # from g = -9810
    assert config["material"] == {"young_modulus": 450.0, "poisson_ratio": 0.45, "total_mass": 0.042,
                                  "rayleigh_mass": 0.1, "rayleigh_stiffness": 0.01}
    assert config["mesh"]["fixed"][0]["box"] == [[-20.0, -20.0, -1.0], [20.0, 20.0, 1.0]]
    cables = config["mesh"]["cables"]
    assert [c["name"] for c in cables] == [f"cableL{i}" for i in range(4)] + [f"cableS{i}" for i in range(4)]
    assert all(c["has_pull_point"] is False for c in cables)
    assert [len(c["points"]) for c in cables] == [11] * 4 + [7] * 4
    assert config["mesh"]["markers"] == [{"name": "Effectors", "point": [0.0, 0.0, 180.0]}]
    assert config["assemble"]["tracked"] == ["Effectors.x", "Effectors.y", "Effectors.z"]
    assert config["bound"]["marker"] == config["simulate"]["marker"] == "Effectors"
    # the file is valid YAML that reads back as written, and the mesh keeps SOFA's points
    assert yaml.safe_load(result.config_path.read_text()) == config
    import meshio

    mesh = meshio.read(str(result.mesh_path))
    np.testing.assert_array_equal(mesh.points, nodes)

    out = tmp_path / "build"
    code, stdout, err = run_cli(capsys, "mesh", str(result.config_path), "--out", str(out))
    assert code == 0, err
    assert "8 cables, 1 markers" in stdout
    for i in range(4):  # the short cables run 1 mm outside the body and are attached there
        assert f"cable 'cableS{i}': 7 of 7 points outside the body" in stdout
    art = open_artifact(out / "mesh.h5", "mesh")
    boxroi = root.getChild("Simulation").getChild("Trunk").getObject("boxROI").findData("indices").value
    np.testing.assert_array_equal(art.read("fixed_nodes"), boxroi)  # BoxROI's selection, 0-based
    np.testing.assert_allclose(art.read("nodes"), nodes * 1e-3, rtol=1e-15)  # converted to m once
    code, stdout, err = run_cli(capsys, "assemble", str(result.config_path), "--out", str(out))
    assert code == 0, err
    assert "added 5 internal combinations" in stdout
    model = open_artifact(out / "model.h5", "assemble")
    assert model.read("rayleigh_mass") == 0.1 and model.read("rayleigh_stiffness") == 0.01
    assert model.read("tracked_names")[:3] == ["Effectors.x", "Effectors.y", "Effectors.z"]
    assert model.read("H").shape == (8, model.read("K").shape[0])


def test_dump_from_the_command_line(sofa, tmp_path):
    write_trunk_vtk(tmp_path / "trunk.vtk")
    scene = tmp_path / "trunk8.py"
    scene.write_text(SCENE.read_text())
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(STANDIN), str(HERE.parent)])}
    run = subprocess.run([sys.executable, "-m", "softtrack_cli.sofa.dump_scene", str(scene), "--out", "robot"],
                         cwd=tmp_path, env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "wrote robot/trunk8.yaml and robot/trunk8.vtk" in run.stdout
    text = (tmp_path / "robot" / "trunk8.yaml").read_text()
    assert text.startswith("# trunk8: a SOFA scene's robot") and "units:\n  length: mm\n" in text

    bad = tmp_path / "nocable.py"
    bad.write_text("def createScene(root):\n    root.findData('gravity').value = [0, 0, -9810]\n")
    run = subprocess.run([sys.executable, "-m", "softtrack_cli.sofa.dump_scene", str(bad)], cwd=tmp_path, env=env,
                         capture_output=True, text=True)
    assert run.returncode == 2 and "no tetrahedral FEM body" in run.stderr and "Traceback" not in run.stderr


def beam_scene(sofa, mesh: Path, fixed: list[int], *, gravity=(0.0, -9.81, 0.0)):
    """A scene in metres with FixedConstraint indices, MeshMatrixMass, a cable pulled from a
    fixed point (hasPullPoint true) and a PositionEffector."""
    root = sofa.Core.Node("root")
    root.findData("gravity").value = list(gravity)
    body = root.addChild("beam")
    body.addObject("EulerImplicitSolver", rayleighMass=0.5, rayleighStiffness=0.002)
    body.addObject("MeshGmshLoader", name="loader", filename=str(mesh))
    body.addObject("MeshTopology", src="@loader", name="topo")
    body.addObject("MechanicalObject", name="dofs")
    body.addObject("MeshMatrixMass", massDensity=1070.0)
    body.addObject("TetrahedronFEMForceField", youngModulus=[2.0e5], poissonRatio=0.3, method="small")
    body.addObject("FixedProjectiveConstraint", indices=fixed)
    cable = body.addChild("tendon")
    cable.addObject("MechanicalObject", position=[[0.02, 0.005, 0.005], [0.05, 0.005, 0.005], [0.09, 0.005, 0.005]])
    cable.addObject("CableConstraint", name="pull", indices=[0, 1, 2], pullPoint=[-0.01, 0.005, 0.005])
    cable.addObject("BarycentricMapping")
    tip = body.addChild("effector")
    tip.addObject("MechanicalObject", position=[[0.099, 0.005, 0.005]])
    tip.addObject("PositionEffector", indices=[0], effectorGoal=[[0.1, 0.01, 0.005]])
    tip.addObject("BarycentricMapping")
    sofa.Simulation.init(root)
    return root


def test_dump_of_indices_density_pull_point_and_effector(sofa, tmp_path, capsys):
    import meshio

    from softtrack_cli.mesh.box import box_mesh

    nodes, tets = box_mesh(0.1, 0.01, 0.01, 10, 2, 2)
    meshio.write(str(tmp_path / "beam.msh"), meshio.Mesh(nodes, [("tetra", tets)]), file_format="gmsh22", binary=False)
    clamped = np.flatnonzero(nodes[:, 0] == 0.0).tolist()  # the x = 0 face
    root = beam_scene(sofa, tmp_path / "beam.msh", clamped)
    result = dump_scene(root, tmp_path / "robot", name="beam")
    c = result.config
    assert c["units"]["length"] == "m"
    assert c["mesh"]["fixed"] == [{"nodes": clamped}]
    assert c["material"] == {"young_modulus": 2.0e5, "poisson_ratio": 0.3, "density": 1070.0,
                             "rayleigh_mass": 0.5, "rayleigh_stiffness": 0.002}
    (cable,) = c["mesh"]["cables"]
    assert cable["name"] == "tendon" and cable["has_pull_point"] is True
    assert cable["points"][0] == [-0.01, 0.005, 0.005] and len(cable["points"]) == 4  # the motor, then the body
    assert c["mesh"]["markers"] == [{"name": "effector", "point": [0.099, 0.005, 0.005]}]
    out = tmp_path / "build"
    for stage in ("mesh", "assemble"):
        code, _, err = run_cli(capsys, stage, str(result.config_path), "--out", str(out), "-q")
        assert code == 0, err
    art = open_artifact(out / "mesh.h5", "mesh")
    np.testing.assert_array_equal(art.read("nodes")[art.read("fixed_nodes")], nodes[clamped])


def test_scene_errors_are_explained(sofa, tmp_path):
    import meshio

    from softtrack_cli.mesh.box import box_mesh

    nodes, tets = box_mesh(0.1, 0.01, 0.01, 4, 1, 1)
    meshio.write(str(tmp_path / "b.msh"), meshio.Mesh(nodes, [("tetra", tets)]), file_format="gmsh22", binary=False)
    root = beam_scene(sofa, tmp_path / "b.msh", [0], gravity=(0.0, 0.0, 0.0))
    with pytest.raises(DumpError, match=r"cannot tell the scene's length unit from its gravity \|g\| = 0"):
        dump_scene(root, tmp_path / "x")
    result = dump_scene(root, tmp_path / "x", length_unit="m")  # given explicitly, it works
    assert result.config["units"]["length"] == "m"
    assert not any(p.name.startswith(".") for p in (tmp_path / "x").iterdir())  # no temporary left
    assert length_unit_from_gravity([0, 0, -9810]) == "mm" and length_unit_from_gravity([0, -981, 0]) == "cm"


def test_yaml_writer_round_trips_through_a_yaml_loader():
    data = {"a": 1.0e-06, "b": [1e-300, -2.5, 3], "c": {"d": [[0.1, 0.2, 0.3], [1.0, 2.0, 3.0]], "e": None},
            "f": [{"name": "x", "points": [[1e20, 0.0, -1e-5]], "flag": False}], "g": "tip.x", "h": True,
            "words": ["on", "no", "null", "3", "1e5", "a b", "mesh/trunk.vtk", "it's"]}
    assert yaml.safe_load("\n".join(to_yaml(data))) == data
