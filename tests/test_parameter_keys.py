"""The numerics name their own parameters; the stages put the config key on them.

A :class:`ParameterError` from the library carries the parameter's name and no config path;
the stage that passed a config value maps it to that key (stages/parameters.py), so that the
user reads the key. The keys are checked here where the library's name and the config's differ
(``target_size`` is ``mesh -> surface -> element_size``, ``cable_length_fraction`` is
``mesh -> trunk -> cable_end_fraction``, ``factor`` is ``mesh -> trunk -> refinement``), and
end to end through the CLI in tests/test_pipeline_stages.py.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from softtrack_cli.config import MeshSection, SurfaceSource
from softtrack_cli.errors import ConfigError, InputError, ParameterError
from softtrack_cli.stages.mesh_stage import generate_body
from softtrack_cli.stages.parameters import parameter_keys

PACKAGE = Path(__file__).resolve().parents[1] / "softtrack_cli"


def test_a_mapped_parameter_is_raised_at_its_key():
    with pytest.raises(ConfigError) as err:
        with parameter_keys({"element_size": "mesh -> surface -> element_size"}):
            raise ParameterError("element_size", "must be > 0, got -1")
    assert str(err.value) == "[mesh -> surface -> element_size] must be > 0, got -1"
    assert err.value.exit_code == 2


def test_an_option_is_named_as_an_option():
    with pytest.raises(ConfigError) as err:
        with parameter_keys({"workers": "--workers"}):
            raise ParameterError("workers", "must be an integer ≥ 0, got 'two'")
    assert str(err.value) == "--workers must be an integer ≥ 0, got 'two'"


def test_an_unmapped_parameter_and_other_errors_pass_unchanged():
    """A parameter of a deeper call (the sparse backend) is never put under a key it did not come
    from, and other errors are not touched."""
    error = ParameterError("backend", "unknown sparse backend 'x'")
    with pytest.raises(ParameterError) as err:
        with parameter_keys({"solver": "observer -> solver"}):
            raise error
    assert err.value is error and str(error) == "backend: unknown sparse backend 'x'"
    with pytest.raises(InputError):
        with parameter_keys({"solver": "observer -> solver"}):
            raise InputError("x")


@pytest.mark.parametrize("change, key, message", [
    ({"n_sectors": 2}, "mesh -> trunk -> n_sectors", "must be an integer >= 3, got 2"),
    ({"cable_end_fraction": 0.0}, "mesh -> trunk -> cable_end_fraction", "must lie in (0, 1], got 0.0"),
    ({"refinement": -1.0}, "mesh -> trunk -> refinement", "must be > 0, got -1.0"),
])
def test_a_bad_trunk_value_names_its_config_key(change, key, message):
    # model_copy(update=...) skips the config's own validation, so the generator's check is reached
    section = MeshSection()
    section = section.model_copy(update={"trunk": section.trunk.model_copy(update=change)})
    with pytest.raises(ConfigError) as err:
        generate_body(section, Path("."))
    assert str(err.value) == f"[{key}] {message}"


def test_a_bad_element_size_names_element_size_not_the_mesher_argument(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    trimesh.creation.box(extents=(0.1, 0.02, 0.02)).export(tmp_path / "box.stl")
    surface = SurfaceSource(path="box.stl", element_size=0.01).model_copy(update={"element_size": -1.0})
    section = MeshSection().model_copy(update={"source": "surface", "surface": surface})
    with pytest.raises(ConfigError) as err:
        generate_body(section, tmp_path)
    assert str(err.value) == "[mesh -> surface -> element_size] must be a positive length in m, got -1.0"


NUMERICS = ["model", "lmi", "mesh", "tune", "simulate", "bound", "reduction", "fem"]


@pytest.mark.parametrize("package", NUMERICS)
def test_the_numerics_raise_no_config_error_and_name_no_config_key(package):
    """Pure numerics know nothing of the config: no ConfigError, no ``[section -> key]`` path."""
    for path in sorted((PACKAGE / package).glob("*.py")):
        tree = ast.parse(path.read_text())
        names = {alias.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) for alias in node.names}
        assert "ConfigError" not in names, path
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                assert "[mesh ->" not in node.value and "[bound ->" not in node.value, (path, node.value)
