"""The design search: coarse grid, then successive halving around the incumbent (pure).

:func:`search` walks :class:`~softtrack_cli.tune.space.SearchSpace` (its module docstring has
the walk) on any runner of :mod:`softtrack_cli.tune.cluster`. Each observer and each controller
is designed once, however many candidates use it; every task is submitted as soon as the
round's candidates are known (the scheduler runs a candidate's checks as soon as its two
designs exist); the round's results are taken in candidate order, so the incumbent, the next
round and the answer do not depend on which worker finished first.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

from .evaluate import Designed, Evaluation, Problem, design_controller_task, design_observer_task, evaluate_task
from .pareto import choose, incumbents, pareto_front
from .space import ControllerChoice, ObserverChoice, SearchSpace


@dataclass(frozen=True)
class SearchResult:
    """What the search found.

    Attributes
    ----------
    evaluations : tuple of Evaluation
        Every candidate, ordered by its choices.
    designs : dict choice → Designed
        Every observer and controller design (gains or the reason there are none).
    models : tuple of str
        ``"robot"`` and the other models' names.
    front : tuple of int
        Indices into ``evaluations`` of the Pareto front (:func:`~softtrack_cli.tune.pareto.pareto_front`).
    chosen : Evaluation or None
        The fastest certified candidate.
    rounds : tuple of dict
        Per round: ``round``, the ``incumbents`` it refined (labels), new ``observers``,
        ``controllers`` and ``candidates``.
    wall_time_s : float
    """

    evaluations: tuple[Evaluation, ...]
    designs: dict
    models: tuple[str, ...]
    front: tuple[int, ...]
    chosen: Evaluation | None
    rounds: tuple[dict, ...] = field(default_factory=tuple)
    wall_time_s: float = 0.0


def search(problem: Problem, space: SearchSpace, runner: Any, *,
           progress: Callable[[str, float], None] | None = None,
           on_result: Callable[[int, int], None] | None = None) -> SearchResult:
    """Search the design's free choices (module docstring).

    Parameters
    ----------
    problem : Problem
    space : SearchSpace
    runner : SerialRunner or DaskRunner
    progress : callable(message, fraction), optional
    on_result : callable(done, total), optional
        Called as each candidate of a round completes (in completion order).

    Returns
    -------
    SearchResult
    """
    t0 = time.perf_counter()
    models = ("robot",) + tuple(name for name, _ in problem.others)
    handle = runner.put(problem)
    designs: dict[Any, Any] = {}
    pending: dict[tuple, Any] = {}
    results: dict[tuple, Evaluation] = {}
    rounds: list[dict] = []

    def report(msg: str, frac: float) -> None:
        if progress is not None:
            progress(msg, frac)

    def run(observers, controllers, pairs) -> tuple[int, int, int]:
        new_o = [o for o in observers if o not in designs]
        new_c = [c for c in controllers if c not in designs]
        for o in new_o:
            designs[o] = runner.submit(design_observer_task, handle, o)
        for c in new_c:
            designs[c] = runner.submit(design_controller_task, handle, c)
        new = [p for p in pairs if p not in results and p not in pending]
        for p in new:
            pending[p] = runner.submit(evaluate_task, handle, designs[p[0]], designs[p[1]])
        values = runner.gather([pending[p] for p in new], on_result)
        for p, ev in zip(new, values):
            results[p] = ev
            del pending[p]
        return len(new_o), len(new_c), len(new)

    total_rounds = 1 + space.rounds
    report("design search: coarse grid", 0.0)
    obs, ctl = space.coarse()
    n_o, n_c, n = run(obs, ctl, [(o, c) for o in obs for c in ctl])
    rounds.append({"round": 0, "incumbents": [], "observers": n_o, "controllers": n_c, "candidates": n})
    for k in range(1, space.rounds + 1):
        ordered = [results[p] for p in sorted(results)]
        bests = incumbents(ordered, models, space.fastest_on, count=space.incumbents,
                           tracking_limit=space.tracking_limit, radius_limit=space.radius_limit)
        if not bests:
            break
        labels = [f"{b.observer.label()}; {b.controller.label()}" for b in bests]
        report(f"design search: refinement {k} around {' and '.join(labels)}", k / total_rounds)
        observers, controllers, pairs = [], [], []
        for best in bests:
            o, c, p = space.neighbours(best.observer, best.controller, k)
            observers += o
            controllers += c
            pairs += p
        n_o, n_c, n = run(sorted(set(observers)), sorted(set(controllers)), list(dict.fromkeys(pairs)))
        rounds.append({"round": k, "incumbents": labels, "observers": n_o, "controllers": n_c, "candidates": n})
    keys = sorted(k for k in designs if isinstance(k, ObserverChoice)) + sorted(
        k for k in designs if isinstance(k, ControllerChoice))
    outcomes = runner.gather([designs[key] for key in keys])
    evaluations = tuple(results[p] for p in sorted(results))
    report("design search: done", 1.0)
    return SearchResult(
        evaluations=evaluations,
        designs={key: value for key, value in zip(keys, outcomes)},
        models=models,
        front=tuple(pareto_front(evaluations, models)),
        chosen=choose(evaluations, models, space.fastest_on, space.tracking_limit, space.radius_limit),
        rounds=tuple(rounds),
        wall_time_s=time.perf_counter() - t0,
    )


def designs_of(result: SearchResult, ev: Evaluation) -> tuple[Designed, Designed]:
    """The observer and controller designs of one candidate."""
    return result.designs[ev.observer], result.designs[ev.controller]
