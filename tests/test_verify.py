"""Rigorous re-checks (softtrack_cli.lmi.verify) and the solver wrapper (softtrack_cli.lmi.sdp).

Rump's criterion is checked against matrices whose spectrum is known by construction, against
exactly singular integer matrices (where any claim would be false), and the rounding-error
radii of :class:`Bounded` against exact rational arithmetic.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from softtrack_cli.errors import DesignImpossibleError, NumericalError, ParameterError
from softtrack_cli.lmi import sdp
from softtrack_cli.lmi.verify import (
    UNIT_ROUNDOFF,
    Bounded,
    bounded_block,
    check_lmi,
    eigenvalue_check,
    one_minus,
    prove_positive_definite,
    rump_check,
    rump_shift,
)


def _with_spectrum(eigs: np.ndarray, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((eigs.size, eigs.size)))
    A = (Q * eigs) @ Q.T
    return (A + A.T) / 2


# ---------------------------------------------------------------------------------------
# Rump's criterion
# ---------------------------------------------------------------------------------------
def test_shift_matches_the_closed_form_constants():
    d = np.array([1.0, 0.5, 2.0, 0.25, 1.5])
    n = d.size
    u = UNIT_ROUNDOFF
    t = np.arange(n)
    exact = sum(float((Fraction(int(k) + 2) * Fraction(u))
                      / (1 - 2 * (Fraction(int(k) + 2) * Fraction(u)))) * dj
                for k, dj in zip(t, d))
    c = rump_shift(d)
    assert c >= exact                       # an upper bound of Σ α_{t_j} A_jj (+ underflow)
    # and no looser than the documented simplification α_k ≤ (k+3)u, plus the safety factor
    simple = float(sum(Fraction(int(k) + 3) * Fraction(u) * Fraction(float(dj))
                       for k, dj in zip(t, d)))
    assert c <= simple * (1 + 1e-12)
    assert c <= 1.5 * exact
    assert rump_shift(2 * d) >= 2 * exact   # monotone in the diagonal


def test_positive_eigenvalue_of_1e10_relative_is_proved():
    n = 12
    eigs = np.linspace(1.0, 2.0, n)
    eigs[0] = 1e-10 * 2.0
    A = _with_spectrum(eigs)
    assert rump_shift(np.diag(A)) < 1e-12          # the bound allows it
    passed, c = prove_positive_definite(A)
    assert passed and c < 1e-10


def test_negative_eigenvalue_of_1e12_is_refused():
    eigs = np.linspace(1.0, 2.0, 12)
    eigs[0] = -1e-12
    A = _with_spectrum(eigs, seed=1)
    assert np.linalg.eigvalsh(A)[0] < 0            # the float matrix is indefinite
    passed, _ = prove_positive_definite(A)
    assert not passed


@pytest.mark.parametrize("n, cond, seed", [(3, 1e2, 0), (10, 1e4, 1), (30, 1e6, 2),
                                           (60, 1e8, 3), (45, 1e3, 4)])
def test_random_spd_matrices_pass(n, cond, seed):
    eigs = np.geomspace(1.0 / cond, 1.0, n)
    A = _with_spectrum(eigs, seed) * 10.0 ** seed
    passed, c = prove_positive_definite(A)
    assert passed
    # and the same matrix shifted past its smallest eigenvalue is refused
    lam = np.linalg.eigvalsh(A)
    assert not prove_positive_definite(A, shift=lam[0] + 0.5 * (lam[1] - lam[0]))[0]


def test_exactly_singular_integer_matrices_are_not_claimed():
    n = 9
    L = 2 * np.eye(n) - np.eye(n, k=1) - np.eye(n, k=-1)
    L[0, 0] = L[-1, -1] = 1.0                     # path Laplacian: L·1 = 0 exactly
    assert np.all(L @ np.ones(n) == 0)
    assert not prove_positive_definite(L)[0]
    G = np.arange(1.0, 13.0).reshape(4, 3)        # rank 2 integers, Gram 4×4 is singular
    S = G @ G.T
    assert not prove_positive_definite(S)[0]
    ones = np.ones((5, 5))
    assert not prove_positive_definite(ones)[0]


def test_nearly_singular_below_rounding_level_is_not_claimed():
    eigs = np.linspace(1.0, 2.0, 20)
    eigs[0] = 1e-17
    A = _with_spectrum(eigs, seed=5)
    passed, c = prove_positive_definite(A)
    assert not passed and c > 1e-17


def test_shift_and_badly_scaled_matrices():
    A = _with_spectrum(np.linspace(1.0, 3.0, 8), seed=6)
    assert prove_positive_definite(A, shift=0.99)[0]
    assert not prove_positive_definite(A, shift=1.01)[0]
    D = np.diag(np.geomspace(1e-6, 1e6, 8))
    B = D @ A @ D
    B = (B + B.T) / 2
    assert prove_positive_definite(B)[0]


def test_asymmetric_input_is_rejected():
    A = np.array([[2.0, 1.0], [1.0 + 1e-15, 2.0]])
    with pytest.raises(ValueError, match="symmetric"):
        prove_positive_definite(A)


def test_negative_definite_check_with_margin():
    M = -_with_spectrum(np.linspace(1e-3, 1.0, 15), seed=7)
    ok = rump_check(M, 1e-4)
    assert ok.passed and ok.margin_proved >= 1e-4 and ok.method == "rump-cholesky"
    bad = rump_check(M, 2e-3)                     # λ_max = −1e-3 > −2e-3
    assert not bad.passed and bad.margin_proved == 0.0
    eig = eigenvalue_check(M, 1e-4)
    assert eig.passed and eig.lambda_max == pytest.approx(-1e-3, rel=1e-9)
    assert not eigenvalue_check(M, 2e-3).passed


def test_radius_of_a_bounded_matrix_is_honoured():
    M = -_with_spectrum(np.linspace(1e-3, 1.0, 6), seed=8)
    small = Bounded(M, np.full_like(M, 1e-6))     # ‖rad‖_F = 6e-6 < 1e-3
    big = Bounded(M, np.full_like(M, 1e-3))       # ‖rad‖_F = 6e-3: could hide λ_max > 0
    assert rump_check(small, 0.0).passed
    assert not rump_check(big, 0.0).passed
    assert check_lmi("x", big, 0.0).assembly_error_bound >= 6e-3


# ---------------------------------------------------------------------------------------
# Bounded arithmetic against exact rationals
# ---------------------------------------------------------------------------------------
def _exact(a: np.ndarray) -> list[list[Fraction]]:
    return [[Fraction(float(x)) for x in row] for row in np.atleast_2d(a)]


def _exact_matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(len(b))) for j in range(len(b[0]))]
            for i in range(len(a))]


def _covers(bounded: Bounded, exact) -> bool:
    mid, rad = np.atleast_2d(bounded.mid), np.atleast_2d(bounded.rad)
    return all(abs(Fraction(float(mid[i, j])) - exact[i][j]) <= Fraction(float(rad[i, j]))
               for i in range(mid.shape[0]) for j in range(mid.shape[1]))


def test_bounded_product_and_sum_cover_exact_results():
    rng = np.random.default_rng(9)
    A = rng.standard_normal((4, 6)) * 1e3
    B = rng.standard_normal((6, 3))
    C = rng.standard_normal((4, 3))
    AB = Bounded.exact(A) @ Bounded.exact(B)
    eA, eB, eC = _exact(A), _exact(B), _exact(C)
    exact_AB = _exact_matmul(eA, eB)
    assert _covers(AB, exact_AB)
    assert np.any(AB.rad > 0)
    # a chain: (A B) − C, then scaled by (1 − α) with α a stored float
    D = AB - Bounded.exact(C)
    exact_D = [[exact_AB[i][j] - eC[i][j] for j in range(3)] for i in range(4)]
    assert _covers(D, exact_D)
    alpha = 0.15
    E = D * one_minus(alpha)
    k = 1 - Fraction(alpha)
    assert _covers(E, [[k * x for x in row] for row in exact_D])
    # and products of bounded matrices propagate the radii
    F = E @ Bounded.exact(B.T)
    exact_F = _exact_matmul([[k * x for x in row] for row in exact_D], _exact(B.T))
    assert _covers(F, exact_F)


def test_bounded_block_is_exactly_symmetric_and_checks_diagonal():
    P = _with_spectrum(np.array([1.0, 2.0, 3.0]))
    K = np.ones((3, 2))
    M = bounded_block([[Bounded.exact(-P)], [Bounded.exact(K.T), Bounded.exact(-np.eye(2))]],
                      [3, 2])
    assert np.array_equal(M.mid, M.mid.T) and np.array_equal(M.rad, M.rad.T)
    with pytest.raises(ValueError, match="symmetric"):
        bounded_block([[Bounded.exact(np.array([[1.0, 2.0], [0.0, 1.0]]))]], [2])


# ---------------------------------------------------------------------------------------
# sdp: statuses, exact symmetry, margins
# ---------------------------------------------------------------------------------------
class _FakeProblem:
    """Stands in for a cvxpy problem whose solver ends with a given status."""

    def __init__(self, status: str) -> None:
        self._status = status
        self.status = None
        self.value = 1.0

    def solve(self, **kwargs) -> None:
        self.status = self._status


@pytest.mark.parametrize("status", ["optimal_inaccurate", "infeasible_inaccurate",
                                    "unbounded", "unbounded_inaccurate", "user_limit"])
def test_anything_but_optimal_is_a_failure(status):
    with pytest.raises(NumericalError, match=status) as info:
        sdp.solve(_FakeProblem(status), "clarabel", what="test LMI")
    assert isinstance(info.value, sdp.InaccurateSolveError)
    assert info.value.status == status


def test_optimal_and_infeasible_statuses():
    rep = sdp.solve(_FakeProblem("optimal"), "clarabel")
    assert rep.status == "optimal" and rep.solver == "clarabel"
    with pytest.raises(DesignImpossibleError):
        sdp.solve(_FakeProblem("infeasible"), "clarabel")


def test_unknown_solver_is_a_parameter_error():
    with pytest.raises(ParameterError, match="unknown LMI solver"):
        sdp.solve(_FakeProblem("optimal"), "mosek-ish")


def test_real_infeasible_lmi_is_reported_infeasible():
    import cvxpy as cp

    X = cp.Variable((2, 2), symmetric=True)
    prob = cp.Problem(cp.Minimize(0), [sdp.positive_definite(X, 1.0),
                                       sdp.negative_definite(X, 1.0)])
    with pytest.raises(sdp.InfeasibleLMIError):
        sdp.solve(prob, "clarabel")


def test_symmetric_block_means_what_it_says():
    """cvxpy's PSD constrains the symmetric part only; symmetric_block is exact."""
    import cvxpy as cp

    t = cp.Variable()
    sloppy = cp.bmat([[t * np.eye(1), 2 * np.ones((1, 1))], [np.zeros((1, 1)), t * np.eye(1)]])
    p1 = cp.Problem(cp.Minimize(t), [cp.PSD(sloppy)])
    sdp.solve(p1, "clarabel")
    assert t.value == pytest.approx(1.0, abs=1e-6)   # only [[t, 1], [1, t]] ⪰ 0 was imposed
    exact = sdp.symmetric_block([[t * np.eye(1)], [2 * np.ones((1, 1)), t * np.eye(1)]], [1, 1])
    p2 = cp.Problem(cp.Minimize(t), [sdp.positive_definite(exact, 0.0)])
    sdp.solve(p2, "clarabel")
    assert t.value == pytest.approx(2.0, abs=1e-6)
    v = sdp.assert_symmetric_value(exact, "test")
    assert np.array_equal(v, v.T)


def test_negative_definite_margin_is_imposed():
    import cvxpy as cp

    X = cp.Variable((3, 3), symmetric=True)
    prob = cp.Problem(cp.Maximize(cp.trace(X)), [sdp.negative_definite(X, 1e-3),
                                                 cp.trace(X) <= 10])
    sdp.solve(prob, "clarabel")
    Xv = sdp.symmetric_value(X)
    assert np.linalg.eigvalsh(Xv)[-1] == pytest.approx(-1e-3, abs=1e-7)
    assert check_lmi("margin", Xv, 0.5e-3).passed
