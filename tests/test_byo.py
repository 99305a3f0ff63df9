"""Bring-your-own model files (method.md §2): readers, recovery of M and K, validation."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import scipy.io
import scipy.sparse as sp

from softtrack_cli.errors import InputError
from softtrack_cli.fem.build import build_mechanical_model
from softtrack_cli.fem.byo import SystemDump, load_model, projected_dofs, read_matrix, write_model
from softtrack_cli.mesh.box import beam_body

DATA = Path(__file__).parent / "data" / "byo"

_spec = importlib.util.spec_from_file_location("make_byo_data", DATA / "make_byo_data.py")
gen = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gen)


@pytest.fixture(scope="module")
def reference():
    """The tiny beam the data files were written from, assembled again here."""
    b, M, K, H, C = gen.full_matrices()
    fixed = (3 * b.fixed_nodes[:, None] + np.arange(3)).ravel()
    free = np.setdiff1d(np.arange(M.shape[0]), fixed)
    sub = lambda A: A[free][:, free]  # noqa: E731
    return {"M": sub(M), "K": sub(K), "H": H[:, free], "C": C[:, free], "free": free, "fixed": fixed}


def rel(A, B):
    return abs(sp.csr_matrix(A) - sp.csr_matrix(B)).max() / abs(sp.csr_matrix(B)).max()


def small_model():
    body = beam_body(cells=(4, 2, 2), n_cables=4, cable_points=2)
    return build_mechanical_model(
        body, young_modulus=450e3, poisson_ratio=0.45, density=1070.0, rayleigh_mass=2.83,
        rayleigh_stiffness=1.17e-3, lumped_mass=False,
        measured=["tip", "cable1", "cable2", "cable3", "cable4"],
        tracked=["tip", "saddle = cable1 - cable2 + cable3 - cable4"],
        pretension=0.2, tension_min=0.0, tension_max=8.0,
    )


def test_matrix_market_round_trip_gives_the_same_model(tmp_path):
    model = small_model()
    files, output_names = write_model(model, tmp_path)
    assert output_names == model.measured_names + ("saddle",)
    kw = dict(
        cables=files["cables"], outputs=files["outputs"], output_names=output_names,
        measured=model.measured_names, tracked=model.tracked_names,
        cable_names=model.cable_names, pretension=0.2, tension_max=8.0,
        mass=files["mass"], stiffness=files["stiffness"],
    )
    for extra in [dict(damping=files["damping"]), dict(rayleigh_mass=2.83, rayleigh_stiffness=1.17e-3)]:
        back = load_model(**kw, **extra)
        for name in ["M", "K", "D", "H", "C_m", "C_t"]:
            A, B = getattr(back, name), getattr(model, name)
            assert A.shape == B.shape
            assert abs(A - B).max() <= 1e-15 * abs(B).max(), name
        assert back.cable_names == model.cable_names
        assert back.measured_names == model.measured_names and back.tracked_names == model.tracked_names
        assert np.array_equal(back.free_dofs, np.arange(model.n)) and back.n_nodes == model.n // 3
    assert np.isnan(load_model(**kw, damping=files["damping"]).rayleigh_mass)


def test_outputs_of_files_take_names_groups_and_combinations(tmp_path):
    model = small_model()
    files, output_names = write_model(model, tmp_path)
    back = load_model(
        cables=files["cables"], outputs=files["outputs"], output_names=output_names,
        mass=files["mass"], stiffness=files["stiffness"], damping_ratio=0.07, damping_modes=(1, 3),
        measured=["tip", "cable1"], tracked=["d = cable1 - cable3", "saddle"], tension_max=8.0,
    )
    assert back.measured_names == ("tip.x", "tip.y", "tip.z", "cable1")
    assert abs(back.C_t[0] - (model.H[0] - model.H[2])).max() <= 1e-15
    assert abs(back.C_t[1] - model.C_t[3]).max() <= 1e-15
    from softtrack_cli.fem.modal import natural_frequencies

    modal = natural_frequencies(back.K, back.M, 3, rayleigh_mass=back.rayleigh_mass,
                                rayleigh_stiffness=back.rayleigh_stiffness)
    assert modal.damping_ratios[[0, 2]] == pytest.approx([0.07, 0.07], rel=1e-9)
    from softtrack_cli.fem.outputs import UnknownOutputError

    with pytest.raises(UnknownOutputError, match="nope"):
        load_model(cables=files["cables"], outputs=files["outputs"], output_names=output_names,
                   mass=files["mass"], stiffness=files["stiffness"], rayleigh_mass=0.0,
                   rayleigh_stiffness=0.0, measured=["nope"], tracked=["tip"], tension_max=8.0)


def test_sofa_text_reader_reads_both_number_notations():
    A = read_matrix(DATA / "tiny_3x3.txt").toarray()
    assert np.array_equal(A, [[2.5, -1, 0], [-1, 4.25e-3, 1e5], [0, 1e5, -7]])


def test_sofa_dumps_txt_and_csv_agree_with_the_system_matrix(reference):
    S_txt = read_matrix(DATA / "S_h0.04.txt")
    S_csv = read_matrix(DATA / "S_h0.04.csv")
    assert S_txt.shape == S_csv.shape == (36, 36)
    assert rel(S_txt, S_csv) <= 1e-11
    assert np.array_equal(projected_dofs(S_txt), reference["fixed"])
    M, K = reference["M"], reference["K"]
    h = 0.04
    S = M + h * (gen.A_M * M + gen.A_K * K) + h * h * K  # (51)
    free = reference["free"]
    assert rel(S_txt[free][:, free], S) <= 1e-11


@pytest.mark.parametrize("case", ["S+M", "S+K", "S+S", "S+M+K"])
def test_mass_and_stiffness_recovered_from_sofa_dumps(case, reference):
    common = dict(cables=DATA / "H.mtx", outputs=DATA / "C.mtx", output_names=["tip.x", "tip.y", "tip.z"],
                  measured=["tip", "cable1", "cable2"], tracked=["tip"], tension_max=5.0)
    ray = dict(rayleigh_mass=gen.A_M, rayleigh_stiffness=gen.A_K)
    s04 = SystemDump(DATA / "S_h0.04.txt", 0.04)
    s01 = SystemDump(DATA / "S_h0.01.txt", 0.01)
    if case == "S+M":
        model = load_model(system=[s04], mass=DATA / "M.mtx", **ray, **common)
    elif case == "S+K":
        K_file = DATA / "K_tmp.mtx"
        b, M, K, H, C = gen.full_matrices()
        scipy.io.mmwrite(str(K_file), sp.coo_matrix(K), precision=17)
        try:
            model = load_model(system=[s04], stiffness=K_file, **ray, **common)
        finally:
            K_file.unlink()
    elif case == "S+S":
        model = load_model(system=[s04, s01], **ray, **common)
    else:
        b, M, K, H, C = gen.full_matrices()
        K_file = DATA / "K_tmp.mtx"
        scipy.io.mmwrite(str(K_file), sp.coo_matrix(K), precision=17)
        try:
            model = load_model(system=[s04], mass=DATA / "M.mtx", stiffness=K_file, **common)
        finally:
            K_file.unlink()
        D_ref = gen.A_M * reference["M"] + gen.A_K * reference["K"]
        assert rel(model.D, D_ref) <= 1e-6  # D = (S - M - h²K)/h loses digits to cancellation
    assert model.n == 24  # the unit rows of the dump (clamped nodes) are eliminated
    assert rel(model.M, reference["M"]) <= 1e-8
    assert rel(model.K, reference["K"]) <= 1e-8
    assert rel(model.H, reference["H"]) <= 1e-15 and rel(model.C_t, reference["C"]) <= 1e-15
    assert rel(model.C_m, sp.vstack([reference["C"], reference["H"]])) <= 1e-15
    assert model.cable_names == ("cable1", "cable2")
    assert model.measured_names == ("tip.x", "tip.y", "tip.z", "cable1", "cable2")
    np.linalg.cholesky(model.K.toarray())


def test_one_dump_alone_cannot_separate_mass_and_stiffness():
    with pytest.raises(InputError, match="cannot be separated"):
        load_model(system=[SystemDump(DATA / "S_h0.04.txt", 0.04)], rayleigh_mass=1.0, rayleigh_stiffness=1e-3,
                   cables=DATA / "H.mtx", outputs=DATA / "C.mtx", measured=["y1"], tracked=["y1"], tension_max=5.0)
    with pytest.raises(InputError, match="different time steps"):
        s = SystemDump(DATA / "S_h0.04.txt", 0.04)
        load_model(system=[s, s], rayleigh_mass=1.0, rayleigh_stiffness=1e-3,
                   cables=DATA / "H.mtx", outputs=DATA / "C.mtx", measured=["y1"], tracked=["y1"], tension_max=5.0)
    with pytest.raises(InputError, match="damping is missing"):
        load_model(mass=DATA / "M.mtx", stiffness=DATA / "M.mtx", cables=DATA / "H.mtx",
                   outputs=DATA / "C.mtx", measured=["y1"], tracked=["y1"], tension_max=5.0)


@pytest.mark.parametrize(
    "kwargs, file, message",
    [
        (dict(mass="M_nonsymmetric.mtx"), "M_nonsymmetric.mtx", "not symmetric"),
        (dict(mass="M_indefinite.mtx"), "M_indefinite.mtx", "not positive definite"),
        (dict(mass="missing.mtx"), "missing.mtx", "not found"),
        (dict(cables="H_wrong_columns.mtx"), "H_wrong_columns.mtx", "columns"),
        (dict(system=[SystemDump(DATA / "S_ragged.txt", 0.04)], mass="M.mtx"), "S_ragged.txt", "entries"),
        (dict(cables="C.mtx", outputs="tiny_3x3.txt"), "tiny_3x3.txt", "columns"),
    ],
)
def test_malformed_files_raise_input_error_naming_the_file(kwargs, file, message):
    args = dict(mass="M.mtx", stiffness="M.mtx", cables="H.mtx", outputs="C.mtx")
    args.update(kwargs)
    if "system" in kwargs:
        args.pop("stiffness")
    paths = {k: (DATA / v if isinstance(v, str) else v) for k, v in args.items()}
    with pytest.raises(InputError) as info:
        load_model(**paths, rayleigh_mass=1.0, rayleigh_stiffness=1e-3, tension_max=5.0,
                   measured=["y1"], tracked=["y1"])
    assert file in str(info.value) and message in str(info.value)


def test_transposed_cable_matrix_gets_a_hint(tmp_path):
    H = scipy.io.mmread(str(DATA / "H.mtx"))
    p = tmp_path / "Ht.mtx"
    scipy.io.mmwrite(str(p), sp.coo_matrix(H).T)
    with pytest.raises(InputError, match="transposed"):
        load_model(mass=DATA / "M.mtx", stiffness=DATA / "M.mtx", rayleigh_mass=0.0, rayleigh_stiffness=0.0,
                   cables=p, outputs=DATA / "C.mtx", measured=["y1"], tracked=["y1"], tension_max=5.0)


def test_dense_column_mass_is_a_lumped_diagonal(tmp_path, reference):
    M = reference["M"]
    lumped = np.asarray(M.sum(axis=1)).ravel()
    p = tmp_path / "m_diag.mtx"
    scipy.io.mmwrite(str(p), lumped[:, None])
    K = tmp_path / "K.mtx"
    scipy.io.mmwrite(str(K), sp.coo_matrix(reference["K"]), precision=17)
    H, C = tmp_path / "H.mtx", tmp_path / "C.mtx"
    scipy.io.mmwrite(str(H), sp.coo_matrix(reference["H"]))
    scipy.io.mmwrite(str(C), sp.coo_matrix(reference["C"]))
    model = load_model(mass=p, stiffness=K, rayleigh_mass=0.0, rayleigh_stiffness=0.0,
                       cables=H, outputs=C, measured=["y1"], tracked=["y1"], tension_max=5.0)
    assert np.allclose(model.M.diagonal(), lumped) and model.M.nnz == 24
    with pytest.raises(InputError, match="24 columns"):
        load_model(mass=p, stiffness=K, rayleigh_mass=0.0, rayleigh_stiffness=0.0,
                   cables=DATA / "H.mtx", outputs=C, measured=["y1"], tracked=["y1"], tension_max=5.0)


def test_positive_definiteness_check_without_a_sparse_cholesky(monkeypatch):
    import softtrack_cli.fem.byo as byo

    monkeypatch.setattr(byo, "_cholesky_backend", lambda: None)
    bad = byo._as_square(read_matrix(DATA / "M_indefinite.mtx"), "M_indefinite.mtx", "M")
    good = byo._as_square(read_matrix(DATA / "M.mtx"), "M.mtx", "M")
    with pytest.raises(InputError, match="not positive definite"):
        byo._check_positive_definite(bad, "M_indefinite.mtx", "M")
    byo._check_positive_definite(good, "M.mtx", "M")
    monkeypatch.setattr(byo, "DENSE_CHECK_MAX", 10)  # the Lanczos branch
    with pytest.raises(InputError, match="smallest eigenvalue"):
        byo._check_positive_definite(bad, "M_indefinite.mtx", "M")
    byo._check_positive_definite(good, "M.mtx", "M")


def test_cli_entry_point_reads_a_sofa_dump_with_its_step(reference):
    from softtrack_cli.fem.byo import read_model_files

    model = read_model_files(
        format="sofa", mass=DATA / "M.mtx", stiffness=None, system_matrix=DATA / "S_h0.04.csv", h=0.04,
        rayleigh_mass=gen.A_M, rayleigh_stiffness=gen.A_K, cables=DATA / "H.mtx", outputs=DATA / "C.mtx",
        output_names=["tip.x", "tip.y", "tip.z"], measured=["tip", "cable1", "cable2"],
        tracked=["tip", "bend = cable1 - cable2"], tension_max=4.0,
    )
    assert rel(model.K, reference["K"]) <= 1e-8
    assert model.tracked_names == ("tip.x", "tip.y", "tip.z", "bend")
    with pytest.raises(InputError, match="time step h"):
        read_model_files(mass=DATA / "M.mtx", stiffness=None, system_matrix=DATA / "S_h0.04.csv",
                         rayleigh_mass=1.0, rayleigh_stiffness=1e-3, cables=DATA / "H.mtx",
                         outputs=DATA / "C.mtx", measured=["y1"], tracked=["y1"], tension_max=4.0)
