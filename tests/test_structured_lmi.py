"""The structured LMI solver (softtrack_cli.lmi.structured): its operator, its Kronecker Schur
complement against the definition, and its optima against an independent solver."""

from __future__ import annotations

import numpy as np
import pytest

from softtrack_cli.errors import ParameterError
from softtrack_cli.lmi import sdp, structured as st


def _random_problem(seed: int = 0) -> st.StructuredLMI:
    """Two blocks sharing a symmetric, a full and two scalar variables, in different orders."""
    rng = np.random.default_rng(seed)
    pr = st.StructuredLMI()
    X = pr.variable("X", (4, 4), symmetric=True)
    Y = pr.variable("Y", (2, 4))
    t, s = pr.scalar("t"), pr.scalar("s")
    a = pr.block("a", 9)
    a.add(X, rng.standard_normal((9, 4)), rng.standard_normal((9, 4)))
    a.add(X, rng.standard_normal((9, 4)), rng.standard_normal((9, 4)))
    a.add(Y, rng.standard_normal((9, 2)), rng.standard_normal((9, 4)))
    F = rng.standard_normal((9, 9))
    a.add_scalar(t, F + F.T)
    a.add_scalar(s, np.eye(9))
    b = pr.block("b", 6)
    b.add(Y, rng.standard_normal((6, 2)), rng.standard_normal((6, 4)))   # Y before X here
    b.add(X, rng.standard_normal((6, 4)), rng.standard_normal((6, 4)))
    b.add_scalar(t, np.eye(6))
    return pr


def test_operator_matrix_reproduces_the_block_values():
    pr = _random_problem()
    x = np.random.default_rng(1).standard_normal(pr.n_params)
    values = pr.values(x)
    for blk in pr.blocks:
        A = blk.operator_matrix(pr.n_params)
        F = (A @ x).reshape(blk.size, blk.size, order="F")
        np.testing.assert_allclose(F, blk.value(values) - blk.constant, atol=1e-12)
        np.testing.assert_array_equal(F, F.T)


def test_symmetric_parameters_round_trip():
    pr = st.StructuredLMI()
    X = pr.variable("X", (5, 5), symmetric=True)
    V = np.random.default_rng(2).standard_normal((5, 5))
    V = V + V.T
    P = X.expansion()
    x = np.zeros(X.size)
    i, j = np.tril_indices(5)
    lookup = {(a, b): k for k, (a, b) in enumerate(zip(*st._lower_indices(5)))}
    for a, b in zip(i, j):
        x[lookup[(a, b)]] = V[a, b]
    np.testing.assert_array_equal(X.matrix(x), V)
    np.testing.assert_allclose(P @ x, V.reshape(-1, order="F"))


def test_schur_complement_matches_its_definition():
    """H_kl = Σ_blocks tr(A_k S A_l S), A_k the block's matrix of parameter k."""
    pr = _random_problem()
    rng = np.random.default_rng(3)
    congruences = []
    for blk in pr.blocks:
        R = rng.standard_normal((blk.size, blk.size))
        congruences.append(R @ R.T + np.eye(blk.size))
    H = pr.schur_complement(congruences)
    ref = np.zeros_like(H)
    for blk, S in zip(pr.blocks, congruences):
        A = blk.operator_matrix(pr.n_params).toarray()
        mats = [A[:, k].reshape(blk.size, blk.size, order="F") for k in range(pr.n_params)]
        SAS = [S @ M @ S for M in mats]
        for k in range(pr.n_params):
            for l in range(pr.n_params):
                ref[k, l] += np.sum(mats[k] * SAS[l])
    np.testing.assert_allclose(H, ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())
    np.testing.assert_array_equal(H, H.T)


def test_largest_eigenvalue_as_an_lmi():
    """min t s.t. t I − A ⪰ 0 is λ_max(A)."""
    rng = np.random.default_rng(4)
    G = rng.standard_normal((7, 7))
    A = 0.5 * (G + G.T)
    pr = st.StructuredLMI()
    t = pr.scalar("t")
    blk = pr.block("t I − A", 7)
    blk.add_constant(-A)
    blk.add_scalar(t, np.eye(7))
    pr.minimise({t: 1.0})
    sol = st.solve(pr)
    assert sol.status == "optimal"
    assert abs(float(sol.values["t"][0, 0]) - np.linalg.eigvalsh(A)[-1]) < 1e-6


def test_state_feedback_lmi_agrees_with_clarabel():
    """A stabilising state feedback with a bounded Lyapunov matrix, solved by both.

    min s  s.t.  [[X, (A X + B Y)ᵀ], [A X + B Y, X]] ⪰ 0.1 I,  I ⪯ X ⪯ s I (X symmetric 4×4,
    Y 2×4): the same problem through cvxpy and Clarabel gives the same optimal s.
    """
    import cvxpy as cp

    rng = np.random.default_rng(5)
    n, m = 4, 2
    A = 1.2 * np.linalg.qr(rng.standard_normal((n, n)))[0]       # unstable, |λ| = 1.2
    B = rng.standard_normal((n, m))
    pr = st.StructuredLMI()
    X = pr.variable("X", (n, n), symmetric=True)
    Y = pr.variable("Y", (m, n))
    s = pr.scalar("s")
    E1, E2 = np.eye(2 * n)[:, :n], np.eye(2 * n)[:, n:]
    main = pr.block("stein", 2 * n)
    main.add(X, 0.5 * E1, E1).add(X, 0.5 * E2, E2).add(X, E2 @ A, E1).add(Y, E2 @ B, E1)
    main.add_constant(-0.1 * np.eye(2 * n))
    low = pr.block("X ⪰ I", n).add(X, 0.5 * np.eye(n), np.eye(n)).add_constant(-np.eye(n))
    up = pr.block("X ⪯ s I", n).add(X, -0.5 * np.eye(n), np.eye(n))
    up.add_scalar(s, np.eye(n))
    pr.minimise({s: 1.0})
    sol = st.solve(pr)
    assert sol.status == "optimal"
    Xv, Yv = sol.values["X"], sol.values["Y"]
    K = Yv @ np.linalg.inv(Xv)
    assert np.max(np.abs(np.linalg.eigvals(A + B @ K))) < 1.0
    for blk in pr.blocks:                                          # the constraints hold
        assert np.linalg.eigvalsh(blk.value(sol.values))[0] > -1e-6

    Xc = cp.Variable((n, n), symmetric=True)
    Yc = cp.Variable((m, n))
    sc = cp.Variable()
    AXBY = A @ Xc + B @ Yc
    M = cp.bmat([[Xc, AXBY.T], [AXBY, Xc]])
    prob = cp.Problem(cp.Minimize(sc), [cp.PSD(M - 0.1 * np.eye(2 * n)), cp.PSD(Xc - np.eye(n)),
                                        cp.PSD(sc * np.eye(n) - Xc)])
    prob.solve(solver="CLARABEL")
    assert prob.status == "optimal"
    assert abs(float(sol.values["s"][0, 0]) - sc.value) <= 1e-5 * abs(sc.value)


def test_infeasible_lmi_is_reported_as_infeasible():
    """X ⪰ I and X ⪯ s I with s ≤ 1/2 has no solution: CVXOPT's certificate is read as such."""
    pr = st.StructuredLMI()
    X = pr.variable("X", (3, 3), symmetric=True)
    s = pr.scalar("s")
    pr.block("X ⪰ I", 3).add(X, 0.5 * np.eye(3), np.eye(3)).add_constant(-np.eye(3))
    pr.block("X ⪯ s I", 3).add(X, -0.5 * np.eye(3), np.eye(3)).add_scalar(s, np.eye(3))
    pr.block("s ≤ 1/2", 1).add_constant(np.array([[0.5]])).add_scalar(s, -np.eye(1))
    pr.minimise({s: 1.0})
    sol = st.solve(pr)
    assert sol.status == "primal infeasible"
    with pytest.raises(sdp.InfeasibleLMIError):
        sdp.structured_report(sol, "test LMI", {})


def test_a_stopped_solve_is_refused():
    """An iteration limit leaves status "unknown": refused, never read as a solution."""
    pr = _random_problem()
    pr.minimise({pr.variables[2]: 1.0})
    sol = st.solve(pr, {"maxiters": 1})
    assert sol.status != "optimal"
    with pytest.raises(sdp.InaccurateSolveError):
        sdp.structured_report(sol, "test LMI", {})


def test_bad_terms_are_refused_where_they_are_added():
    pr = st.StructuredLMI()
    X = pr.variable("X", (3, 3), symmetric=True)
    t = pr.scalar("t")
    blk = pr.block("b", 4)
    with pytest.raises(Exception, match="needs L"):
        blk.add(X, np.ones((3, 3)), np.ones((4, 3)))
    with pytest.raises(Exception, match="not a scalar"):
        blk.add_scalar(X, np.eye(4))
    with pytest.raises(Exception, match="symmetric"):
        blk.add_scalar(t, np.triu(np.ones((4, 4))))


def test_structured_is_for_the_controller_lmi_only():
    import cvxpy as cp

    x = cp.Variable()
    prob = cp.Problem(cp.Minimize(x), [x >= 1])
    with pytest.raises(ParameterError, match="controller") as err:
        sdp.solve(prob, "structured")
    assert err.value.name == "solver"
