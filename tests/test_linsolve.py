"""Sparse factorisations: every backend solves to rounding and agrees with the others to the
conditioning; Cholesky refuses indefinite input; ``auto`` follows SOFTTRACK_SPARSE_BACKEND."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from softtrack_cli.errors import NumericalError, ParameterError
from softtrack_cli.fem.build import build_mechanical_model
from softtrack_cli.mesh.box import beam_body
from softtrack_cli import linsolve
from softtrack_cli.linsolve import BACKEND_VARIABLE, factorize, installed_backends, resolve_backend

BACKENDS = installed_backends()
CHOLESKY = [b for b in BACKENDS if b != "splu"]


def _spd(n: int = 60) -> sp.csc_matrix:
    rng = np.random.default_rng(3)
    B = sp.random(n, n, density=0.05, random_state=4)
    return (B @ B.T + sp.eye(n) * (1 + rng.random())).tocsc()


@pytest.fixture(scope="module")
def fem_matrix() -> sp.csc_matrix:
    """``S = M + hD + h²K`` of a clamped 3-D silicone beam (the matrix the pipeline solves with)."""
    mesh = beam_body(0.1, 0.01, 0.01, (12, 2, 2), n_cables=2, cable_points=4)
    mech = build_mechanical_model(mesh, young_modulus=450e3, poisson_ratio=0.45, density=1070.0,
                                  rayleigh_mass=2.8, rayleigh_stiffness=1.2e-3, lumped_mass=False,
                                  measured=["tip.x"], tracked=["tip.x"], pretension=0.1,
                                  tension_min=0.0, tension_max=1.0)
    h = 0.04
    return sp.csc_matrix(mech.M + h * mech.D + h * h * mech.K)


def test_the_default_install_has_a_sparse_cholesky():
    """cvxopt is a dependency, and its wheel carries CHOLMOD: no install is left with
    SuperLU alone for the SPD solves."""
    assert "cvxopt" in BACKENDS


@pytest.mark.parametrize("backend", BACKENDS)
def test_solves_to_rounding(backend):
    A = _spd()
    rng = np.random.default_rng(0)
    kappa = np.linalg.cond(A.toarray())
    f = factorize(A, spd=True, backend=backend)
    assert f.backend == backend and f.shape == A.shape
    for rhs in (rng.standard_normal(60), rng.standard_normal((60, 3)),
                np.asfortranarray(rng.standard_normal((60, 4)))):
        kept = rhs.copy()
        x = f.solve(rhs)
        assert x.shape == rhs.shape and x.dtype == np.float64
        np.testing.assert_array_equal(rhs, kept)  # the right-hand side is left alone
        assert np.linalg.norm(A @ x - rhs) <= 1e-12 * np.linalg.norm(rhs) * kappa
    z = factorize(A, spd=True, backend=backend).solve(rhs[:, 0] + 1j * rhs[:, 1])
    np.testing.assert_allclose(A @ z, rhs[:, 0] + 1j * rhs[:, 1], atol=1e-10)


@pytest.mark.parametrize("backend", CHOLESKY)
def test_cholesky_agrees_with_superlu_to_the_conditioning(backend, fem_matrix):
    """Two backward-stable factorisations of the same SPD matrix give solutions within
    ``c n ε κ(A) ‖x‖`` of each other: here n = 324, κ ≈ 5e5, so 10 n ε κ ≈ 3.5e-7 (measured
    5e-12). A wrong ordering, triangle or column layout would be O(1)."""
    A = fem_matrix
    n = A.shape[0]
    kappa = np.linalg.cond(A.toarray())
    B = np.asfortranarray(np.random.default_rng(1).standard_normal((n, 7)))
    ref = factorize(A, spd=True, backend="splu").solve(B)
    for k in (1, 4, 7):
        x = factorize(A, spd=True, backend=backend).solve(B[:, :k])
        gap = np.linalg.norm(x - ref[:, :k]) / np.linalg.norm(ref[:, :k])
        assert gap <= 10 * n * np.finfo(float).eps * kappa, (k, gap, kappa)
    # a single column is the same as that column of a multi-column solve, to rounding
    f = factorize(A, spd=True, backend=backend)
    np.testing.assert_allclose(f.solve(B[:, 3]), f.solve(B)[:, 3], rtol=0,
                               atol=10 * n * np.finfo(float).eps * kappa * np.abs(ref[:, 3]).max())


def test_complex_matrix_uses_lu():
    A = (_spd() * (1 + 0.5j)).tocsc()
    f = factorize(A)
    assert f.backend == "splu"
    b = np.arange(60.0)
    np.testing.assert_allclose(A @ f.solve(b), b, atol=1e-9)


@pytest.mark.parametrize("backend", CHOLESKY)
def test_cholesky_refuses_indefinite(backend):
    A = sp.diags([1.0, -1.0, 2.0]).tocsc()
    with pytest.raises(NumericalError, match="not positive definite"):
        factorize(A, spd=True, backend=backend)
    # singular positive semidefinite too
    with pytest.raises(NumericalError, match="not positive definite"):
        factorize(sp.diags([1.0, 0.0, 2.0]).tocsc(), spd=True, backend=backend)
    with pytest.raises(NumericalError, match="real symmetric positive definite"):
        factorize(_spd(), spd=False, backend=backend)
    with pytest.raises(NumericalError, match="real symmetric positive definite"):
        factorize((_spd() * 1j).tocsc(), spd=True, backend=backend)


def test_cvxopt_options_are_restored():
    """cvxopt keeps CHOLMOD's options in one module-wide dict; a factorisation leaves it as it
    found it, and a simplicial LDLᵀ set there cannot let an indefinite matrix through."""
    import cvxopt.cholmod

    cvxopt.cholmod.options["supernodal"] = 0
    try:
        with pytest.raises(NumericalError, match="not positive definite"):
            factorize(sp.diags([1.0, -1.0, 2.0]).tocsc(), spd=True, backend="cvxopt")
        factorize(_spd(), spd=True, backend="cvxopt")
        assert cvxopt.cholmod.options == {"supernodal": 0}
    finally:
        cvxopt.cholmod.options.clear()


def test_singular_lu_is_a_numerical_error():
    with pytest.raises(NumericalError):
        factorize(sp.csc_matrix((3, 3)), backend="splu")


def test_auto_prefers_the_first_installed_cholesky(monkeypatch):
    monkeypatch.delenv(BACKEND_VARIABLE, raising=False)
    first = next(b for b in linsolve.CHOLESKY_PREFERENCE if b in BACKENDS)
    assert resolve_backend("auto") == first
    assert factorize(_spd(), spd=True).backend == first
    assert factorize(_spd()).backend == "splu"  # not declared SPD
    monkeypatch.setitem(linsolve._INSTALLED, "cholmod", False)
    monkeypatch.setitem(linsolve._INSTALLED, "cvxopt", False)
    assert factorize(_spd(), spd=True).backend == "splu"  # the fallback
    with pytest.raises(ParameterError, match="unknown sparse backend"):
        factorize(_spd(), backend="umfpack")


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_environment_variable_chooses_what_auto_uses(monkeypatch, backend):
    monkeypatch.setenv(BACKEND_VARIABLE, backend)
    assert factorize(_spd(), spd=True).backend == backend
    # SuperLU wherever Cholesky cannot go, whatever the variable says
    assert factorize((_spd() * (1 + 0.5j)).tocsc(), spd=True).backend == "splu"
    assert factorize(_spd(), spd=False).backend == "splu"
    # an explicit backend is not overridden
    assert factorize(_spd(), spd=True, backend="splu").backend == "splu"


def test_a_wrong_environment_variable_is_a_parameter_error(monkeypatch):
    monkeypatch.setenv(BACKEND_VARIABLE, "pardiso")
    with pytest.raises(ParameterError, match=f"{BACKEND_VARIABLE}='pardiso'.*unknown"):
        factorize(_spd(), spd=True)
    monkeypatch.setenv(BACKEND_VARIABLE, "cholmod")
    monkeypatch.setitem(linsolve._INSTALLED, "cholmod", False)
    with pytest.raises(ParameterError, match=r"not installed.*softtrack\[fast\]"):
        factorize(_spd(), spd=True)
    monkeypatch.setenv(BACKEND_VARIABLE, "")
    assert factorize(_spd(), spd=True).backend == "cvxopt"  # empty: as if unset
