"""One home for each default: the config's default *is* the library's, so that a benchmark or a
test calling the library directly gets the η, the order and the design ``softtrack run`` gets
(softtrack_cli/defaults.py)."""

from __future__ import annotations

import inspect
import subprocess
import sys

import pytest

from softtrack_cli import config, defaults
from softtrack_cli.bound import residual, sampling
from softtrack_cli.lmi import certificate, controller, fullorder, observer, reference, scaling
from softtrack_cli.mesh.trunk import TrunkParams
from softtrack_cli.reduction import bt, irka, norms, order, prereduce
from softtrack_cli.model import plant
from softtrack_cli.simulate import closed_loop, loop_plants, scenarios

#: (config model, key, the library function, its parameter): the config key's default must be
#: the keyword default of that parameter, one object.
SHARED = [
    (config.ReduceSection, "h2_rtol", order.select_order, "h2_tol"),
    (config.ReduceSection, "dc_gain_rtol", order.select_order, "dc_rtol"),
    (config.ReduceSection, "light_damping", order.select_order, "damping_threshold"),
    (config.ReduceSection, "nyquist_factor", order.select_order, "nyquist_factor"),
    (config.ReduceSection, "mode_rtol", order.select_order, "pole_rtol"),
    (config.ReduceSection, "irka_tol", irka.irka, "tol"),
    (config.ReduceSection, "irka_max_iter", irka.irka, "max_iter"),
    (config.ReduceSection, "bt_adi_tol", bt.bt_reducer, "tol"),
    (config.ReduceSection, "bt_adi_max_steps", bt.bt_reducer, "max_steps"),
    (config.ReduceSection, "hinf_points", norms.hinf_errors, "n_points"),
    (config.ReduceSection, "prereduce_rtol", prereduce.prereduce, "rtol"),
    (config.ReduceSection, "prereduce_max_basis", prereduce.prereduce, "max_basis"),
    (config.PlantSection, "substeps", plant.AccuratePlant.from_mechanical, "substeps"),
    (config.PlantSection, "substeps", plant.AccuratePlant, "substeps"),
    (config.PlantSection, "rho_inf", plant.AccuratePlant.from_mechanical, "rho_inf"),
    (config.BoundSection, "max_corners", sampling.workspace_inputs, "max_corners"),
    (config.BoundSection, "n_random", sampling.workspace_inputs, "n_random"),
    (config.BoundSection, "hold_time", sampling.workspace_inputs, "hold_time"),
    (config.BoundSection, "n_chirp", sampling.workspace_inputs, "n_chirp"),
    (config.BoundSection, "f_min", sampling.workspace_inputs, "f_min"),
    (config.BoundSection, "level_margin", residual.modelling_error_bound, "level_margin"),
    (config.ObserverSection, "decay_rate", observer.design_observer, "alpha_o"),
    (config.ObserverSection, "gain_bound", observer.design_observer, "kappa"),
    (config.ObserverSection, "gain_tie_break", observer.design_observer, "gain_weight"),
    (config.ObserverSection, "dc_gain_rcond_tol", observer.design_observer, "dc_gain_rcond_tol"),
    (config.ObserverSection, "margin", observer.design_observer, "margin"),
    (config.ControllerSection, "decay_rate", controller.design_controller, "alpha_c"),
    (config.ControllerSection, "gain_bound", controller.design_controller, "kappa_c"),
    (config.ControllerSection, "condition_bound", controller.design_controller, "condition_bound"),
    (config.ControllerSection, "margin", controller.design_controller, "margin"),
    (config.ControllerSection, "reference_pole_factor", scaling.design_controller_physical, "pole_factor"),
    (config.ControllerSection, "reference_pole_factor", reference.decoupled_reference, "factor"),
    (config.CertifySection, "alpha_tol", certificate.certify_iss, "alpha_tol"),
    (config.CertifySection, "margin", certificate.certify_iss, "margin"),
    (config.CertifySection, "arpack_tol", fullorder.loop_spectral_radius, "tol"),
    (config.BeyondSpec, "factor", scenarios.beyond_workspace, "factor"),
    (config.PointToPointSpec, "lead", scenarios.point_to_point, "lead"),
    (config.PushSpec, "settle", scenarios.push_on_target, "settle"),
    (config.PushSpec, "after", scenarios.push_on_target, "after"),
    (config.SinusoidSpec, "lead", scenarios.sinusoid, "lead"),
    (config.SineTrajectory, "lead", scenarios.trajectory_scenario, "lead"),
    (config.SimulateSection, "anti_windup", closed_loop.simulate_closed_loop, "anti_windup"),
    (config.SimulateSection, "back_calculation_gain", closed_loop.simulate_closed_loop, "back_calculation_gain"),
]


@pytest.mark.parametrize("model, key, function, parameter", SHARED,
                         ids=[f"{m.__name__}.{k}-{f.__qualname__}.{p}" for m, k, f, p in SHARED])
def test_the_config_default_is_the_library_default(model, key, function, parameter):
    library = inspect.signature(function).parameters[parameter].default
    assert model.model_fields[key].default is library


def test_the_drifted_defaults_are_the_cli_values():
    """Those that had drifted apart take the value the CLI and the README's figures ran on."""
    assert order.DAMPING_THRESHOLD == config.ReduceSection().light_damping == 0.2
    assert plant.DEFAULT_SUBSTEPS == config.PlantSection().substeps == 20
    assert defaults.PUSH_SETTLE == defaults.PUSH_AFTER == 4.0  # push_on_target had 3 s
    assert defaults.SCENARIO_LEAD == 0.2  # sinusoid had no rest lead


def test_impulse_tol_is_the_impulse_plant_default():
    # ImpulseResponsePlant.from_plant(tol=None) reads the constant at call time
    assert config.SimulateSection.model_fields["impulse_tol"].default is loop_plants.IMPULSE_TOL is defaults.IMPULSE_TOL


def test_the_trunk_geometry_defaults_are_the_generator_defaults():
    names = {"cable_end_fraction": "cable_length_fraction"}
    for key in ("length", "base_diameter", "tip_diameter", "cable_radius_fraction", "cable_end_fraction",
                "n_radial", "n_sectors", "n_axial", "axial_grading"):
        assert config.TrunkGeometry.model_fields[key].default is getattr(TrunkParams, names.get(key, key)), key
    assert len(TrunkParams().cable_angles_deg) == config.TrunkGeometry().n_cables


def test_every_shared_default_is_a_config_default():
    """No constant of defaults.py is left without the config key it exists for."""
    used = {id(field.default) for model in vars(config).values()
            if isinstance(model, type) and issubclass(model, config.BaseModel)
            for field in model.model_fields.values()}
    orphans = [name for name, value in vars(defaults).items() if name.isupper() and id(value) not in used]
    assert orphans == []


def test_the_config_reads_the_defaults_without_the_numerics():
    """defaults.py imports nothing, so the config loads without SciPy (``softtrack config-doc``,
    the Makefile's tune_free probe)."""
    code = ("import sys, softtrack_cli.config\n"
            "print(sorted(m for m in sys.modules if m.startswith(('scipy', 'cvxpy', 'h5py'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60).stdout
    assert out.strip() == "[]", out
