"""Artifact codecs (softtrack_cli/codecs/): every stored domain object comes back exactly.

``from_payload(to_payload(x))`` must equal ``x`` field by field, bit for bit (no arithmetic is
done on the way), both from the payload in memory and from the artifact file written with it
(where tuples become lists, CSR becomes CSC and floats numpy scalars).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp

from softtrack_cli.artifacts import open_artifact, write_artifact
from softtrack_cli.codecs import entries
from softtrack_cli.codecs.design import (CONTROLLER_KEYS, OBSERVER_KEYS, controller_gains_from_payload,
                                         controller_gains_to_payload, loop_from_artifacts, loop_from_payloads,
                                         observer_gains_from_payload, observer_gains_to_payload)
from softtrack_cli.codecs.impulse import IMPULSE_GROUP, impulse_from_artifact, impulse_from_payload, impulse_to_payload
from softtrack_cli.codecs.mesh import body_from_payload, body_to_payload
from softtrack_cli.codecs.model import sampled_from_artifact, sampled_from_payload, sampled_to_payload
from softtrack_cli.codecs.plain import plain
from softtrack_cli.codecs.reduced import reduced_from_payload, reduced_to_payload
from softtrack_cli.codecs.sampled import SampledModel
from softtrack_cli.fem.types import MechanicalModel
from softtrack_cli.mesh.quadratic import MidEdgeNodes
from softtrack_cli.mesh.types import BodyMesh, Cable, Marker
from softtrack_cli.reduction.types import ReducedModel
from softtrack_cli.model.plant import ImpulsePrefix, PlantState
from softtrack_cli.tune.evaluate import ControllerGains, ObserverGains, loop_of

RNG = np.random.default_rng(7)


def assert_same(a, b, where: str = "value") -> None:
    """``a`` and ``b`` equal exactly: dataclasses field by field, arrays by dtype, shape and
    every entry, sparse matrices by format, shape and entries, and the rest by ``==``."""
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif sp.issparse(a):
        assert sp.issparse(b) and a.format == b.format and a.shape == b.shape and a.dtype == b.dtype, where
        assert (a != b).nnz == 0, where
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, where
        assert np.array_equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), where
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, (tuple, list)):
        assert type(a) is type(b) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    else:
        assert type(a) is type(b) and a == b, f"{where}: {a!r} != {b!r}"


def stored(tmp_path, stage: str, payload: dict):
    """The artifact ``payload`` is written to (and opened from) in ``tmp_path``."""
    path = tmp_path / f"{stage}.h5"
    write_artifact(path, stage, payload, config_sections={})
    return open_artifact(path, stage)


def test_assert_same_tells_a_last_bit_apart():
    x = RNG.standard_normal(5)
    y = x.copy()
    y[2] = np.nextafter(y[2], np.inf)
    with pytest.raises(AssertionError):
        assert_same(x, y)
    with pytest.raises(AssertionError):
        assert_same(sp.csr_matrix(x), sp.csc_matrix(x))
    with pytest.raises(AssertionError):
        assert_same((1.0,), [1.0])


def body(mid_edge: bool = True, cables: bool = True) -> BodyMesh:
    nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], float) * 0.01 + 1e-3 * RNG.random((5, 3))
    me = MidEdgeNodes(edges=np.array([[0, 1], [1, 2]], np.int64), points=RNG.random((2, 3)),
                      fixed=np.array([0], np.int64), curved_surface=True) if mid_edge else None
    return BodyMesh(
        nodes=nodes, tets=np.array([[0, 1, 2, 3], [1, 2, 3, 4]], np.int64), fixed_nodes=np.array([0, 1], np.int64),
        cables=(Cable("c1", RNG.random((3, 3)), True), Cable("c2", RNG.random((2, 3)), False)) if cables else (),
        markers=(Marker("tip", RNG.random(3)),) if cables else (),
        quality={"min_dihedral_deg": 31.5, "volume_m3": 1.7e-7}, source="box", attach_tolerance=2e-3 if cables else None,
        mid_edge=me,
    )


@pytest.mark.parametrize("mid_edge,cables", [(True, True), (False, False)])
def test_body_mesh_round_trip(tmp_path, mid_edge, cables):
    b = body(mid_edge, cables)
    attachment = {"cables": {}, "markers": {}}
    payload = body_to_payload(b, attachment)
    assert_same(body_from_payload(payload), b)
    assert_same(body_from_payload(stored(tmp_path, "mesh", payload)), b)


def mechanical(equilibrium: bool) -> MechanicalModel:
    n, m = 8, 2
    K = sp.random(n, n, density=0.4, random_state=1, format="csr") + sp.eye(n, format="csr")
    M = sp.diags(0.1 + RNG.random(n), format="csr")
    return MechanicalModel(
        M=M, K=K.tocsr(), D=(0.3 * M + 1e-3 * K).tocsr(), H=sp.random(m, n, density=0.5, random_state=2, format="csr"),
        C_m=sp.random(3, n, density=0.5, random_state=3, format="csr"),
        C_t=sp.random(2, n, density=0.5, random_state=4, format="csr"),
        measured_names=("tip.x", "tip.y", "cable1"), tracked_names=("tip.x", "tip.y"), cable_names=("cable1", "cable2"),
        free_dofs=np.arange(3, 3 + n, dtype=np.int64), n_nodes=4, pretension=RNG.random(m),
        tension_min=-RNG.random(m), tension_max=1 + RNG.random(m), rayleigh_mass=0.3, rayleigh_stiffness=1e-3,
        equilibrium=RNG.standard_normal(n) if equilibrium else None,
    )


@pytest.mark.parametrize("equilibrium", [False, True])
def test_sampled_model_round_trip(tmp_path, equilibrium):
    s = SampledModel(mechanical(equilibrium), 0.01, "paper-eq55")
    payload = sampled_to_payload(s, mass_kind="lumped")
    assert payload["mass_kind"] == "lumped"
    assert_same(sampled_from_payload(payload), s)
    assert_same(sampled_from_artifact(stored(tmp_path, "assemble", payload)), s)


def test_sampled_model_builds_the_descriptor_it_is_stored_for():
    """E x⁺ = F x + G u is not stored: SampledModel rebuilds it at its own h and scheme."""
    s = SampledModel(mechanical(False), 0.02, "exact")
    d = s.descriptor()
    assert d.h == s.h and d.scheme == s.scheme and d.E().shape == (2 * s.mech.n, 2 * s.mech.n)
    assert (d.M != s.mech.M).nnz == 0 and (d.K != s.mech.K).nnz == 0
    assert s.design_system().nx == 2 * s.mech.n


@pytest.mark.parametrize("zoh", [False, True])
def test_reduced_model_round_trip(tmp_path, zoh):
    r, m, n2 = 5, 2, 16
    red = ReducedModel(
        A=RNG.standard_normal((r, r)), B=RNG.standard_normal((r, m)), C_m=RNG.standard_normal((3, r)),
        C_t=RNG.standard_normal((2, r)), V=RNG.standard_normal((n2, r)), W=RNG.standard_normal((n2, r)), h=0.01,
        method="irka", design="zoh" if zoh else "backward-euler",
        A_cont=RNG.standard_normal((r, r)) if zoh else None, B_cont=RNG.standard_normal((r, m)) if zoh else None,
        info={"coordinates": "state", "iterations": 12, "history": [0.5, 0.25]},
    )
    payload = reduced_to_payload(red)
    assert payload["order"] == r
    assert_same(reduced_from_payload(payload), red)
    assert_same(reduced_from_payload(stored(tmp_path, "reduce", payload)), red)


def test_impulse_prefix_round_trip(tmp_path):
    J, p, m, n = 4, 5, 2, 6
    z = RNG.standard_normal((3 * n, m))
    prefix = ImpulsePrefix(markov=RNG.standard_normal((J, p, m)), energy=RNG.random((J, m)),
                           state=PlantState.from_vector(np.asfortranarray(z), n), substeps=20, rho_inf=0.8)
    payload = impulse_to_payload(prefix)
    assert_same(impulse_from_payload(payload), prefix)
    art = stored(tmp_path, "bound", {"eta": 1.0, IMPULSE_GROUP: payload})
    assert_same(impulse_from_artifact(art), prefix)
    assert impulse_from_artifact(stored(tmp_path, "bound", {"eta": 1.0})) is None


def gains(feedforward: bool) -> tuple[ObserverGains, ControllerGains]:
    r, m, N, p_m, p_t = 4, 2, 2, 3, 2
    obs = ObserverGains(A_o=RNG.standard_normal((r + N, r + N)), B_o=RNG.standard_normal((r + N, m)),
                        C_o=RNG.standard_normal((p_m, r + N)), K_o=RNG.standard_normal((r + N, p_m)), q_d=1,
                        alpha_o=0.125, gamma_o=3.5, spectral_radius=0.93)
    ctl = ControllerGains(A_s=RNG.standard_normal((r, r)), B_s=RNG.standard_normal((r, p_t)),
                          C_s=RNG.standard_normal((p_t, r)), kind="model-following" if feedforward else "decoupled",
                          L=RNG.standard_normal((m, r)), L_star=RNG.standard_normal((m, r)),
                          L_i=RNG.standard_normal((m, p_t)),
                          feedforward=RNG.standard_normal((m, p_t)) if feedforward else None, alpha_c=0.0625,
                          spectral_radius=0.97)
    return obs, ctl


@pytest.mark.parametrize("feedforward", [False, True])
def test_observer_and_controller_gains_round_trip(tmp_path, feedforward):
    obs, ctl = gains(feedforward)
    po, pc = observer_gains_to_payload(obs), controller_gains_to_payload(ctl)
    assert_same(observer_gains_from_payload(po), obs)
    assert_same(controller_gains_from_payload(pc), ctl)
    ao, ac = stored(tmp_path, "synth-observer", po), stored(tmp_path, "synth-controller", pc)
    assert_same(observer_gains_from_payload(entries(ao, OBSERVER_KEYS)), obs)
    assert_same(controller_gains_from_payload(entries(ac, CONTROLLER_KEYS)), ctl)


def test_the_loop_from_the_artifacts_is_the_loop_of_the_gains(tmp_path):
    obs, ctl = gains(True)
    red = ReducedModel(A=RNG.standard_normal((4, 4)), B=RNG.standard_normal((4, 2)), C_m=RNG.standard_normal((3, 4)),
                       C_t=RNG.standard_normal((2, 4)), V=RNG.standard_normal((10, 4)),
                       W=RNG.standard_normal((10, 4)), h=0.01, method="bt", design="backward-euler")
    want = loop_of(red, obs, ctl)
    assert_same(loop_from_payloads(red, observer_gains_to_payload(obs), controller_gains_to_payload(ctl)), want)
    arts = [stored(tmp_path, "reduce", reduced_to_payload(red)),
            stored(tmp_path, "synth-observer", {**observer_gains_to_payload(obs), "P_o": np.eye(6)}),
            stored(tmp_path, "synth-controller", {**controller_gains_to_payload(ctl), "structure": "full"})]
    assert_same(loop_from_artifacts(*arts), want)


def test_a_missing_entry_names_the_stage_to_run(tmp_path):
    from softtrack_cli.errors import ArtifactError

    obs, _ = gains(False)
    payload = observer_gains_to_payload(obs)
    del payload["K_o"]
    with pytest.raises(ArtifactError, match="'K_o' is missing.*softtrack synth-observer"):
        entries(stored(tmp_path, "synth-observer", payload), OBSERVER_KEYS)


def test_plain_values_for_yaml():
    value = {1: np.arange(3), "x": (np.float32(0.5), np.int64(2), np.bool_(True)), "y": [np.zeros((1, 2))]}
    out = plain(value)
    assert out == {"1": [0, 1, 2], "x": [0.5, 2, True], "y": [[[0.0, 0.0]]]}
    assert type(out["x"][0]) is float and type(out["x"][1]) is int and type(out["x"][2]) is bool
