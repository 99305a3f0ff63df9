"""The SDP solver choice (softtrack_cli.lmi.sdp): "auto" by size, CVXOPT against Clarabel on
the designs of method.md §5–§6, and the strict reading of the solver status.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from softtrack_cli.errors import NumericalError, ParameterError
from softtrack_cli.lmi import sdp
from softtrack_cli.lmi.controller import CONDITION_BOUND, design_controller, verify_controller
from softtrack_cli.lmi.observer import design_observer, verify_observer
from softtrack_cli.lmi.reference import decoupled_reference

from chain_models import mass_chain

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.fixture(scope="module")
def model():
    return mass_chain(4, inputs=(1, 3), meas=(0, 2, 3), track=(1, 3), r=6)


def _psd_problem(n: int):
    """min t s.t. t I ⪰ A for a fixed symmetric A (n×n): the optimum is t = λ_max(A)."""
    import cvxpy as cp

    rng = np.random.default_rng(n)
    G = rng.standard_normal((n, n))
    A = (G + G.T) / 2
    t = cp.Variable()
    prob = cp.Problem(cp.Minimize(t), [sdp.positive_definite(t * np.eye(n) - A, 0.0)])
    return prob, float(np.linalg.eigvalsh(A)[-1])


# ---------------------------------------------------------------------------------------
# "auto"
# ---------------------------------------------------------------------------------------
def test_auto_picks_by_the_largest_psd_block():
    lim = sdp.CLARABEL_MAX_ROWS
    assert sdp.pick_solver(1)[0] == "clarabel"
    assert sdp.pick_solver(lim) == ("clarabel", "cvxopt")
    assert sdp.pick_solver(lim + 1) == ("cvxopt", "clarabel")
    prob, _ = _psd_problem(7)
    assert sdp.largest_psd_block(prob) == 7
    assert sdp.check_solver("auto") == "auto"
    assert sdp.check_solver("CVXOPT") == "CVXOPT"
    with pytest.raises(ParameterError, match="auto"):
        sdp.check_solver("mosek-ish")


@pytest.mark.parametrize("n", [5, sdp.CLARABEL_MAX_ROWS + 5])
def test_auto_solves_with_the_solver_it_picked(n):
    prob, lam_max = _psd_problem(n)
    rep = sdp.solve(prob, "auto", what="test SDP")
    assert rep.solver == sdp.pick_solver(n)[0]
    assert rep.status == "optimal" and not rep.fallbacks
    # the closed-form optimum, to the solver's relative gap (CVXOPT's is 1e-3 here)
    assert abs(rep.objective - lam_max) < 1e-3 * abs(lam_max)
    assert rep.compile_time_s is not None and rep.compile_time_s >= 0


class _ScriptedProblem:
    """Ends with the status scripted for each cvxpy solver name (no PSD constraint)."""

    constraints: list = []

    def __init__(self, statuses: dict[str, str]) -> None:
        self.statuses, self.calls, self.status, self.value = statuses, [], None, 1.0

    def solve(self, solver: str, **kwargs) -> None:
        self.calls.append(solver)
        self.status = self.statuses[solver]


def test_auto_falls_back_only_after_an_inaccurate_status():
    prob = _ScriptedProblem({"CLARABEL": "optimal_inaccurate", "CVXOPT": "optimal"})
    rep = sdp.solve(prob, "auto")
    assert prob.calls == ["CLARABEL", "CVXOPT"] and rep.solver == "cvxopt"
    assert rep.fallbacks == ("clarabel: optimal_inaccurate",)
    # a clean infeasibility certificate is final: no second solver
    prob = _ScriptedProblem({"CLARABEL": "infeasible", "CVXOPT": "optimal"})
    with pytest.raises(sdp.InfeasibleLMIError):
        sdp.solve(prob, "auto")
    assert prob.calls == ["CLARABEL"]


@pytest.mark.parametrize("solver", ["auto", "cvxopt", "clarabel"])
def test_optimal_inaccurate_is_a_failure_for_every_solver(solver):
    prob = _ScriptedProblem({"CLARABEL": "optimal_inaccurate", "CVXOPT": "optimal_inaccurate"})
    with pytest.raises(sdp.InaccurateSolveError) as info:
        sdp.solve(prob, solver, what="test LMI")
    assert info.value.status == "optimal_inaccurate"
    assert "optimal_inaccurate" in str(info.value)


def test_a_real_solver_stopped_early_is_refused(model):
    """SCS after 5 iterations ends "…_inaccurate" (or worse): the design refuses it."""
    ref = decoupled_reference(model)
    with pytest.raises(NumericalError, match="inaccurate|failed|status"):
        design_controller(model, ref, solver="scs", solver_options={"max_iters": 5})


# ---------------------------------------------------------------------------------------
# CVXOPT and Clarabel give designs that pass the re-check
# ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def controllers(model):
    ref = decoupled_reference(model)
    return {s: design_controller(model, ref, solver=s) for s in ("cvxopt", "clarabel", "structured")}


@pytest.fixture(scope="module")
def observers(model):
    return {s: design_observer(model, alpha_o=0.15, solver=s) for s in ("cvxopt", "clarabel")}


@pytest.mark.parametrize("solver", ["cvxopt", "clarabel", "structured"])
def test_controller_by_each_solver_is_reverified(controllers, solver):
    d = controllers[solver]
    assert d.solver == solver and d.status == "optimal" and d.verified
    lmi, gain = verify_controller(d)                       # from the stored matrices alone
    assert lmi.passed and gain.passed
    assert lmi.eigenvalue.lambda_max <= -d.verify_margin
    assert d.spectral_radius < np.sqrt(1 - d.alpha_c)
    assert len(d.info["solves"]) == 1                      # no rescaling re-solve


def test_controller_solvers_agree_on_the_squared_gains(controllers):
    """All three reach the same optimum of Σ μβ (CVXOPT through cvxpy stops at a relative gap
    of 1e-3, the structured solver at 1e-6)."""
    squared = {k: d.mu * (d.beta_t + d.gamma_t + d.omega_t) for k, d in controllers.items()}
    ref = squared["structured"]
    for key, value in squared.items():
        assert abs(value - ref) <= 1e-2 * ref, (key, value, ref)


def test_controller_margins_hold_at_the_stored_normalisation(controllers):
    """Margins posed at the level t give δ in every block after the rescaling to X_t ⪰ I,
    whatever level t the solver returned (a fixed margin became δ·min(t, 1/t))."""
    for d in controllers.values():
        lmi, gain = verify_controller(d)
        assert np.linalg.eigvalsh(d.X_t)[0] >= 1 - 1e-6
        assert lmi.eigenvalue.lambda_max <= -0.9 * d.margin        # to the solver's tolerance
        assert gain.eigenvalue.lambda_max <= -0.9 * d.margin
        assert min(d.beta_t, d.gamma_t, d.omega_t) > d.margin
        cond = np.linalg.cond(d.X_t)
        assert cond <= CONDITION_BOUND * (1 + 1e-6)


@pytest.mark.parametrize("solver", ["cvxopt", "clarabel"])
def test_observer_by_each_solver_is_reverified(observers, solver):
    d = observers[solver]
    assert d.solver == solver and d.verified
    assert all(c.passed for c in verify_observer(d))


def test_observer_solvers_agree(observers):
    a, b = observers["cvxopt"], observers["clarabel"]
    assert abs(a.gamma_o - b.gamma_o) <= 1e-2 * b.gamma_o


def test_same_inputs_same_gains_with_auto(model):
    ref = decoupled_reference(model)
    d1 = design_controller(model, ref)
    d2 = design_controller(model, ref)
    assert d1.solver == sdp.STRUCTURED                 # "auto" for (33'') at every size
    assert np.array_equal(d1.K_c, d2.K_c)


# ---------------------------------------------------------------------------------------
# The trunk at r = 6, end to end
# ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_trunk_at_r6_designs_or_is_refused_with_the_reason(tmp_path, capsys):
    """The trunk at r = 6 either designs and verifies both, or synth-observer refuses it
    (exit 3) because the DC gain lost the saddle cable pattern: not detectable."""
    from softtrack_cli.artifacts import open_artifact
    from softtrack_cli.cli import main

    data = yaml.safe_load((CONFIGS / "trunk.yaml").read_text())
    data["reduce"] = {"method": "irka", "order": 6, "table_orders": [6],
                      "table_methods": ["irka"]}
    cfg = tmp_path / "trunk6.yaml"
    cfg.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(SystemExit) as info:
        main(["run", str(cfg), "--out", str(tmp_path / "out"), "--until", "synth-controller"])
    code = int(info.value.code or 0)
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    if code == 0:
        for stage, name in (("synth-observer", "observer.h5"),
                            ("synth-controller", "controller.h5")):
            art = open_artifact(tmp_path / "out" / name, stage)
            assert art.read("status") == "optimal"
    else:
        assert code == 3
        assert "synth-observer" in out + err or "observer" in out + err
        assert "detectab" in (out + err)
        # the message names the lost actuation pattern: the saddle cable1 − cable2 + cable3 − cable4
        assert "[+0.5 -0.5 +0.5 -0.5]" in " ".join((out + err).split())


def test_a_looser_condition_bound_cannot_raise_the_optimum(model):
    """x̄ of I ⪯ X_t ⪯ x̄ I only enlarges the feasible set as it grows: the optimal weighted
    sum of squared gains Σ μβ can only fall (to CVXOPT's relative gap of 1e-3), and the
    stored X_t respects the bound it was designed with."""
    ref = decoupled_reference(model)
    gains = {}
    for bound in (1e2, 1e4):
        d = design_controller(model, ref, solver="cvxopt", condition_bound=bound)
        assert d.verified and np.linalg.cond(d.X_t) <= bound * (1 + 1e-6)
        gains[bound] = d.mu * (d.beta_t + d.gamma_t + d.omega_t)
    assert gains[1e4] <= gains[1e2] * (1 + 2e-3)
