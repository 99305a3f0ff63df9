"""A thin layer over cvxpy for the LMIs of method.md §5–§7.

Three things every LMI of this tool needs, and that cvxpy does not do by itself:

- **a strict reading of the solver status**: only ``"optimal"`` is a solution. cvxpy also
  returns ``"optimal_inaccurate"``, ``"infeasible_inaccurate"`` and friends; here they are
  failures (:class:`InaccurateSolveError`, a :class:`NumericalError` that carries the status).
  A clean ``"infeasible"`` is a :class:`InfeasibleLMIError` (a
  :class:`DesignImpossibleError`): the design asked for cannot exist (method.md §9);
- **exactly symmetric LMI blocks**: cvxpy's ``X >> 0`` constrains the symmetric part of ``X``
  only (facts.md), so a block matrix whose upper blocks are not the exact transposes of its
  lower blocks silently means something else. :func:`symmetric_block` builds the matrix from
  its lower triangle, and :func:`assert_symmetric_value` checks the solved value;
- **strict inequalities with explicit margins**: ``M ≺ 0`` is posed as ``M ⪯ −δ I``
  (:func:`negative_definite`), ``P ≻ 0`` as ``P ⪰ δ I`` (:func:`positive_definite`).

cvxpy is imported inside the functions that need it, so importing this module is cheap.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..errors import DesignImpossibleError, NumericalError, ParameterError

#: Solvers this tool knows, by the name a config uses, and cvxpy's name for them.
SOLVERS: dict[str, str] = {"clarabel": "CLARABEL", "scs": "SCS", "cvxopt": "CVXOPT"}

#: The config value that lets :func:`pick_solver` choose by the size of the LMI.
AUTO = "auto"

#: CVXOPT's interior-point method with softtrack's own Schur complement, formed from the
#: Kronecker structure of LMIs in matrix variables (:mod:`softtrack_cli.lmi.structured`);
#: offered for the controller LMI (33''), where "auto" takes it above
#: :data:`CLARABEL_MAX_ROWS` rows.
STRUCTURED = "structured"

#: Solver used when none is asked for: chosen by size (:func:`pick_solver`).
DEFAULT_SOLVER = AUTO

#: Largest PSD block (rows) up to which "auto" tries Clarabel first, CVXOPT beyond (the LMIs
#: that go through cvxpy: the observer's (29), and the controller's when the structured
#: solver fails or the literal (33) is asked for; "auto" solves (33'') with
#: :data:`STRUCTURED`). Measured (bench/bench_synth.py, 2 shared cores): at 22 rows (trunk
#: observer (29), r = 6) Clarabel 0.17 s, CVXOPT 0.10 s; at 36 rows (trunk controller (33''),
#: r = 6) Clarabel 4.8 s, CVXOPT 0.5 s; at 52 rows (trunk observer, r = 16) Clarabel 2.5 s,
#: CVXOPT 0.9 s; at 76 rows (trunk controller, r = 16) Clarabel 80–115 s, CVXOPT 12 s.
#: Clarabel's KKT system holds the n(n+1)/2-square scaling block of each PSD cone (2926² at
#: 76 rows); CVXOPT factors the Schur complement in the scalar variables (~800 at r = 16).
#: Up to 40 rows Clarabel is kept: it takes seconds at most there and is the more accurate.
CLARABEL_MAX_ROWS = 40

#: Options passed to each solver unless the caller overrides them. Clarabel's defaults
#: (1e-8 gaps) are already tight. SCS's default accuracy (1e-4) misses strict margins when
#: there is an objective (facts.md), so it is tightened here, with more iterations to match.
#: CVXOPT: on the trunk's controller LMI (33'') its Schur complement turns singular once the
#: relative gap is near 1e-4 (the optimum is nearly unattained, controller.py), so it stops at
#: a relative gap of 1e-3 (the ISS gains within 0.1 % of their optimum) with residuals of
#: 1e-6; the primal point is re-checked in float64 anyway (verify.py).
DEFAULT_SOLVER_OPTIONS: dict[str, dict[str, Any]] = {
    "clarabel": {},
    "scs": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 200_000},
    "cvxopt": {"feastol": 1e-6, "reltol": 1e-3, "abstol": 1e-7, "max_iters": 100},
}


class InfeasibleLMIError(DesignImpossibleError):
    """The solver proved the LMI infeasible (status ``"infeasible"``)."""

    def __init__(self, message: str, status: str = "infeasible") -> None:
        super().__init__(message)
        self.status = status


class InaccurateSolveError(NumericalError):
    """The solver ended with a status other than ``"optimal"`` or ``"infeasible"``."""

    def __init__(self, message: str, status: str) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class SolveReport:
    """How one LMI was solved.

    Attributes
    ----------
    solver : str
        The tool's name of the solver (``"clarabel"``, ``"scs"``, ``"cvxopt"``).
    status : str
        cvxpy's status; always ``"optimal"`` for a report that is returned.
    objective : float
        Optimal value (0 for a feasibility problem).
    wall_time_s : float, s
        Wall-clock time of ``problem.solve`` (including cvxpy's canonicalisation); with
        ``"auto"``, also the time of the solvers that failed before.
    options : dict
        The solver options used.
    compile_time_s, solver_time_s : float or None, s
        cvxpy's compile time and the solver's own time (``None`` when not reported).
    iterations : int or None
        Interior-point iterations, as the solver reports them.
    fallbacks : tuple of str
        With ``"auto"``: the solvers that failed first, with their status.
    """

    solver: str
    status: str
    objective: float
    wall_time_s: float
    options: dict = field(default_factory=dict)
    compile_time_s: float | None = None
    solver_time_s: float | None = None
    iterations: int | None = None
    fallbacks: tuple = ()


#: KKT solvers of CVXOPT tried in turn (unless options name one): "chol" (Cholesky of the
#: Schur complement GᵀW⁻¹W⁻ᵀG, cvxpy's default) is the fastest (12 s on the trunk's 76-row
#: controller LMI, 0.33 s per iteration) but ends "singular KKT matrix" near the optimum of
#: some LMIs (the 30-row test chain's (33'')); "qr" (QR of W⁻ᵀG, no squared condition
#: number) finished both (20 s on the trunk). "ldl"/"ldl2" were slower or failed.
CVXOPT_KKT_SOLVERS = ("chol", "qr")


def pick_solver(max_rows: int) -> tuple[str, ...]:
    """The solvers ``"auto"`` tries, in order, for an LMI whose largest PSD block has
    ``max_rows`` rows.

    Up to :data:`CLARABEL_MAX_ROWS` rows: Clarabel, then CVXOPT. Beyond: CVXOPT (with its
    KKT solvers :data:`CVXOPT_KKT_SOLVERS` in turn), then Clarabel. The second is tried only
    when the first ends with a status other than ``"optimal"`` or ``"infeasible"``
    (:func:`solve`); SCS is never picked (its accuracy misses the strict margins, facts.md;
    5000 iterations at r = 16 still ended "optimal_inaccurate").

    Parameters
    ----------
    max_rows : int
        Rows of the largest PSD constraint of the problem.

    Returns
    -------
    tuple of str
        Tool names of the solvers, first choice first.
    """
    if max_rows <= CLARABEL_MAX_ROWS:
        return ("clarabel", "cvxopt")
    return ("cvxopt", "clarabel")


def largest_psd_block(problem: Any) -> int:
    """Rows of the largest PSD constraint of a cvxpy problem (0 when there is none)."""
    import cvxpy as cp

    sizes = [int(c.args[0].shape[0]) for c in getattr(problem, "constraints", [])
             if isinstance(c, cp.constraints.PSD)]
    return max(sizes, default=0)


def check_solver(solver: str) -> str:
    """Return cvxpy's name of ``solver`` after checking it is known and installed.

    ``"auto"`` is accepted and checked as the solvers it may pick (both must be installed);
    its return value is ``"auto"``.

    Raises
    ------
    ParameterError
        ``solver``: an unknown name, or a known solver that is not installed.
    """
    import cvxpy as cp

    key = str(solver).lower()
    if key == AUTO:
        for name in ("clarabel", "cvxopt"):
            check_solver(name)
        return AUTO
    if key == STRUCTURED:
        check_solver("cvxopt")
        return STRUCTURED
    if key not in SOLVERS:
        raise ParameterError("solver", f"unknown LMI solver {solver!r}; use one of {sorted(SOLVERS) + [AUTO]}")
    name = SOLVERS[key]
    if name not in cp.installed_solvers():
        hint = " (pip install cvxopt)" if key == "cvxopt" else ""
        raise ParameterError("solver", f"LMI solver {solver!r} is not installed{hint}")
    return name


def solve(
    problem: Any,
    solver: str = DEFAULT_SOLVER,
    *,
    options: dict[str, Any] | None = None,
    what: str = "LMI",
) -> SolveReport:
    """Solve a cvxpy problem and accept only a clean optimum.

    Parameters
    ----------
    problem : cvxpy.Problem
        The problem (anything with ``solve(solver=..., **options)`` and ``status``).
    solver : {"auto", "clarabel", "scs", "cvxopt"}
        Which solver to use. ``"auto"``: the solvers of :func:`pick_solver` for the size of
        the largest PSD block, in turn, the next one only when the previous one ended with an
        :class:`InaccurateSolveError`.
    options : dict, optional
        Solver options; they update :data:`DEFAULT_SOLVER_OPTIONS` for that solver. With
        ``"auto"``, a dict keyed by solver name (``{"cvxopt": {...}}``) is accepted too;
        other options go to every solver tried.
    what : str
        What is being solved, for messages (e.g. ``"observer LMI (29) at α_o = 0.15"``).

    Returns
    -------
    SolveReport

    Raises
    ------
    ParameterError
        ``solver``: unknown, not installed, or 'structured' (which this function does not offer).
    InfeasibleLMIError
        Status ``"infeasible"``: the solver holds a certificate that no solution exists.
    InaccurateSolveError
        Any other status that is not ``"optimal"`` — ``"optimal_inaccurate"``,
        ``"infeasible_inaccurate"``, ``"unbounded"``, a solver error — with the status in
        the message and in ``.status``.
    """
    import cvxpy as cp

    name = check_solver(solver)
    if name == STRUCTURED:
        raise ParameterError("solver", f"{what}: 'structured' is offered for the controller LMI (33'') "
                             "with structure 'full' only; use 'auto', 'cvxopt' or 'clarabel'")
    if name == AUTO:
        return _solve_auto(problem, options=options, what=what)
    key = str(solver).lower()
    opts = dict(DEFAULT_SOLVER_OPTIONS.get(key, {}))
    opts.update(options or {})
    # CVXOPT: the fast Cholesky KKT solver first, then the QR one (CVXOPT_KKT_SOLVERS)
    kkts = (opts.pop("kktsolver"),) if "kktsolver" in opts else (
        CVXOPT_KKT_SOLVERS if key == "cvxopt" else (None,))
    t0 = time.perf_counter()
    for i, kkt in enumerate(kkts):
        run_opts = dict(opts) if kkt is None else dict(opts, kktsolver=kkt)
        try:
            with warnings.catch_warnings():
                # cvxpy warns "Solution may be inaccurate"; the status check below raises
                warnings.simplefilter("ignore", UserWarning)
                problem.solve(solver=name, **run_opts)
        except cp.error.SolverError as exc:
            if i + 1 < len(kkts):
                continue
            raise InaccurateSolveError(
                f"{what}: solver {solver!r} failed ({exc})", status="solver_error"
            ) from exc
        opts = run_opts
        break
    wall = time.perf_counter() - t0
    status = problem.status
    if status == cp.OPTIMAL:
        value = problem.value
        objective = float(value) if value is not None and np.isfinite(value) else 0.0
        return SolveReport(str(solver).lower(), status, objective, wall, opts,
                           **_stats(problem))
    if status == cp.INFEASIBLE:
        raise InfeasibleLMIError(f"{what}: infeasible (solver {solver!r})", status=status)
    raise InaccurateSolveError(
        f"{what}: solver {solver!r} returned status {status!r}; only 'optimal' is accepted "
        "(an inaccurate solution is not a certificate). Try another solver or a looser "
        "margin, or rescale the model.",
        status=str(status),
    )


def structured_report(solution: Any, what: str, options: dict[str, Any]) -> SolveReport:
    """A :class:`SolveReport` for a :func:`softtrack_cli.lmi.structured.solve` solution, with
    the same strict reading of the status as :func:`solve`.

    Raises
    ------
    InfeasibleLMIError
        CVXOPT's ``"primal infeasible"`` (a certificate that the LMI has no solution).
    InaccurateSolveError
        Any other status than ``"optimal"`` (``"unknown"``: iteration limit or a step that
        could not be computed; ``"dual infeasible"``: unbounded).
    """
    status = solution.status
    figures = (f"relative gap {solution.relative_gap:.2e}, primal/dual infeasibility "
               f"{solution.primal_infeasibility:.2e}/{solution.dual_infeasibility:.2e} after "
               f"{solution.iterations} iterations")
    if status == "primal infeasible":
        raise InfeasibleLMIError(f"{what}: infeasible (solver 'structured')", status="infeasible")
    if status != "optimal":
        mapped = {"dual infeasible": "unbounded", "unknown": "optimal_inaccurate"}.get(status, status)
        raise InaccurateSolveError(
            f"{what}: solver 'structured' ended with status {status!r} ({figures}); only "
            "'optimal' is accepted", status=mapped)
    return SolveReport(STRUCTURED, "optimal", float(solution.objective),
                       solution.setup_time_s + solution.solve_time_s, dict(options),
                       compile_time_s=solution.setup_time_s, solver_time_s=solution.solve_time_s,
                       iterations=solution.iterations)


def _stats(problem: Any) -> dict[str, Any]:
    """cvxpy's compile time and the solver's own time and iterations, where available."""
    st = getattr(problem, "solver_stats", None)
    out: dict[str, Any] = {}
    comp = getattr(problem, "compilation_time", None)
    if isinstance(comp, (int, float)):
        out["compile_time_s"] = float(comp)
    if st is not None:
        if isinstance(getattr(st, "solve_time", None), (int, float)):
            out["solver_time_s"] = float(st.solve_time)
        if isinstance(getattr(st, "num_iters", None), (int, np.integer)):
            out["iterations"] = int(st.num_iters)
    return out


def _solve_auto(problem: Any, *, options: dict[str, Any] | None, what: str) -> SolveReport:
    """``solver="auto"``: :func:`pick_solver` by size, the next solver after a failure."""
    order = pick_solver(largest_psd_block(problem))
    options = dict(options or {})
    per_solver = {k: options.pop(k) for k in list(options) if k in SOLVERS}
    failures: list[str] = []
    waited = 0.0
    for key in order:
        opts = dict(options)
        opts.update(per_solver.get(key, {}))
        t0 = time.perf_counter()
        try:
            rep = solve(problem, key, options=opts, what=what)
        except InaccurateSolveError as exc:
            failures.append(f"{key}: {exc.status}")
            waited += time.perf_counter() - t0
            continue
        if failures:
            rep = SolveReport(rep.solver, rep.status, rep.objective, rep.wall_time_s + waited,
                              rep.options, rep.compile_time_s, rep.solver_time_s,
                              rep.iterations, tuple(failures))
        return rep
    raise InaccurateSolveError(
        f"{what}: no solver of 'auto' ({', '.join(order)}) ended 'optimal' "
        f"({'; '.join(failures)}); only 'optimal' is accepted. Try another margin or rescale "
        "the model", status=failures[-1].split(": ", 1)[1] if failures else "unknown")


def symmetric_block(lower: Sequence[Sequence[Any]], sizes: Sequence[int]) -> Any:
    """Assemble an exactly symmetric block matrix from its lower triangle.

    Parameters
    ----------
    lower : list of lists
        ``lower[i][j]`` for ``j ≤ i`` is block ``(i, j)`` (a cvxpy expression, an array, or
        ``None`` or ``0`` for a zero block). Row ``i`` may be shorter than ``i + 1``:
        missing blocks are zero. Blocks above the diagonal are the transposes of these.
        Diagonal blocks are replaced by their symmetric part ``(D + Dᵀ)/2`` (the identity for
        a symmetric variable), so the assembled expression is symmetric entry by entry.
    sizes : list of int
        The size of each block row/column.

    Returns
    -------
    cvxpy expression of shape ``(sum(sizes), sum(sizes))``
    """
    import cvxpy as cp

    k = len(sizes)
    if len(lower) != k:
        raise ValueError(f"{len(lower)} block rows given for {k} sizes")

    def block(i: int, j: int) -> Any:
        b = lower[i][j] if j < len(lower[i]) else None
        if b is None or (np.isscalar(b) and b == 0):
            return np.zeros((sizes[i], sizes[j]))
        shape = b.shape if hasattr(b, "shape") else np.shape(b)
        if tuple(shape) != (sizes[i], sizes[j]):
            raise ValueError(f"block ({i}, {j}) has shape {tuple(shape)}, "
                             f"expected {(sizes[i], sizes[j])}")
        return b

    rows = []
    for i in range(k):
        row = []
        for j in range(k):
            if j < i:
                row.append(block(i, j))
            elif j == i:
                d = block(i, i)
                row.append((d + d.T) / 2 if isinstance(d, cp.Expression) else 0.5 * (d + d.T))
            else:
                b = block(j, i)
                row.append(b.T)
        rows.append(row)
    return cp.bmat(rows)


def negative_definite(matrix: Any, margin: float) -> Any:
    """The constraint ``matrix ⪯ −margin·I`` (a strict ``≺ 0`` with an explicit margin).

    ``matrix`` must be exactly symmetric (build it with :func:`symmetric_block`).
    """
    import cvxpy as cp

    n = matrix.shape[0]
    return cp.PSD(-matrix - margin * np.eye(n))


def positive_definite(matrix: Any, lower: float) -> Any:
    """The constraint ``matrix ⪰ lower·I`` (``lower > 0`` makes ``≻ 0`` strict)."""
    import cvxpy as cp

    n = matrix.shape[0]
    return cp.PSD(matrix - lower * np.eye(n))


def assert_symmetric_value(expr: Any, what: str) -> np.ndarray:
    """Return ``expr.value`` after checking it is exactly symmetric.

    Raises
    ------
    NumericalError
        The solved matrix is not symmetric (the LMI would have meant its symmetric part).
    """
    value = np.asarray(expr.value, dtype=float)
    if not np.array_equal(value, value.T):
        err = float(np.max(np.abs(value - value.T)))
        raise NumericalError(f"{what}: the assembled LMI matrix is not symmetric "
                             f"(max |M − Mᵀ| = {err:.3g}); its blocks were built inconsistently")
    return value


def symmetric_value(variable: Any) -> np.ndarray:
    """The value of a symmetric matrix variable, made exactly symmetric in float64.

    ``(V + Vᵀ)/2`` is exactly symmetric in floating point (addition commutes, halving is
    exact), which the rigorous re-check of :mod:`softtrack_cli.lmi.verify` requires.
    """
    v = np.asarray(variable.value, dtype=float)
    return (v + v.T) / 2
