"""The design search's pure parts: the space, the front, the choice, the reasons (fast)."""

from __future__ import annotations

import itertools
import math
import random

import pytest

from softtrack_cli.tune.evaluate import Evaluation, ModelScores
from softtrack_cli.tune.explain import explain
from softtrack_cli.tune.pareto import (OBJECTIVES, choose, dominates, incumbent, incumbents, objectives,
                                      pareto_front)
from softtrack_cli.tune.search import SearchResult
from softtrack_cli.tune.space import (ControllerChoice, ObserverChoice, SearchSpace, design_is_free)

MODELS = ("robot", "refined")


def space(**kw) -> SearchSpace:
    base = dict(observer_decay_rates=(0.15, 0.3, 0.45), controller_decay_rates=(0.05, 0.3),
                disturbance_orders=(0, 1), observer_gain_bounds=(3.0, 10.0, 30.0),
                controller_gain_bounds=(30.0, 100.0, 300.0), effort_penalties=(0.0, 0.1, 1.0),
                condition_bounds=(1e3, 1e4, 1e5), reference_pole_factors=None,
                base_observer=ObserverChoice(0.0, 0, 10.0),
                base_controller=ControllerChoice(0.0, 100.0, 0.0, 1e4), rounds=2)
    base.update(kw)
    return SearchSpace(**base)


def test_coarse_grid_is_the_product_of_the_decay_rates_with_the_base_choices():
    obs, ctl = space().coarse()
    assert [o.decay_rate for o in obs] == [0.15, 0.3, 0.45]
    assert {(o.disturbance_order, o.gain_bound) for o in obs} == {(0, 10.0)}
    assert [c.decay_rate for c in ctl] == [0.05, 0.3]
    assert {(c.gain_bound, c.effort_penalty, c.condition_bound) for c in ctl} == {(100.0, 0.0, 1e4)}


def test_refinement_halves_the_step_and_moves_each_secondary_choice_one_notch():
    sp = space()
    o, c = ObserverChoice(0.3, 0, 10.0), ControllerChoice(0.3, 100.0, 0.0, 1e4)
    for k, half in ((1, 0.075), (2, 0.0375)):
        observers, controllers, pairs = sp.neighbours(o, c, k)
        rates = sorted({p[0].decay_rate for p in pairs})
        assert rates == pytest.approx([0.3 - half, 0.3, 0.3 + half])
        assert (o, c) in pairs
        assert len(pairs) == len(set(pairs))
        assert set(observers) == {p[0] for p in pairs} and set(controllers) == {p[1] for p in pairs}
    _, _, pairs = sp.neighbours(o, c, 1)
    moved = [p for p in pairs if p[0].decay_rate == 0.3 and p[1].decay_rate == 0.3 and p != (o, c)]
    # one notch each way of κ (3, 30), q_d (1), κ_c (30, 300), ρ_u (0.1), x̄ (1e3, 1e5): one at a time
    assert len(moved) == 8
    for po, pc in moved:
        changed = [a != b for a, b in zip((po.disturbance_order, po.gain_bound, pc.gain_bound, pc.effort_penalty,
                                           pc.condition_bound), (0, 10.0, 100.0, 0.0, 1e4))]
        assert sum(changed) == 1


def test_refinement_keeps_decay_rates_inside_the_unit_interval():
    _, _, pairs = space().neighbours(ObserverChoice(0.94, 0, 10.0), ControllerChoice(0.011, 100.0, 0.0, 1e4), 1)
    assert all(0 < p[0].decay_rate < 1 and 0 < p[1].decay_rate < 1 for p in pairs)


def test_the_design_is_free_only_when_no_searched_key_is_given():
    assert design_is_free(set(), set())
    assert design_is_free({"solver", "margin"}, {"reference", "solver"})
    assert not design_is_free({"decay_rate"}, set())
    assert not design_is_free(set(), {"effort_penalty"})


def evaluation(i: int, rng: random.Random, *, certified: bool | None = None) -> Evaluation:
    """A synthetic candidate with random figures (the front and the choice are pure)."""
    o = ObserverChoice(round(0.1 + 0.01 * i, 4), 0, 10.0)
    c = ControllerChoice(round(0.05 + 0.01 * (i % 7), 4), 100.0, 0.0, 1e4)
    rho = {"robot": rng.uniform(0.5, 0.99), "refined": rng.uniform(0.6, 1.1)}
    scores = {name: ModelScores(push_recovery=round(rng.uniform(0.2, 2.0), 2), settling=round(rng.uniform(0.1, 1.0), 2),
                                rms_percent=rng.uniform(0.01, 10), max_abs_u=rng.uniform(0.05, 0.5),
                                saturation=rng.choice([0.0, 0.01]))
              for name in MODELS if rho[name] < 1}
    ratio = rng.uniform(0.2, 1.4)
    if certified is not None:
        rho["refined"] = 0.9 if certified else 1.05
        ratio = 0.5 if certified else ratio
        scores.setdefault("refined", ModelScores(0.5, 0.5, 1.0, 0.1, 0.0))
        if not certified:
            scores.pop("refined")
    return Evaluation(observer=o, controller=c, radii=rho, proved=True, manifold_ratio=ratio, scores=scores)


def test_the_front_is_exactly_the_non_dominated_set():
    rng = random.Random(3)
    evs = [evaluation(i, rng) for i in range(60)]
    front = set(pareto_front(evs, MODELS))
    objs = [objectives(ev, MODELS) for ev in evs]
    assert front
    for i in front:
        assert not any(dominates(objs[j], objs[i]) for j in range(len(evs)) if j != i)
    for i in set(range(len(evs))) - front:
        assert any(dominates(objs[j], objs[i]) for j in front)


def test_an_unstable_model_scores_infinity_in_what_it_would_have_measured():
    rng = random.Random(0)
    ev = evaluation(0, rng, certified=False)
    obj = dict(zip(OBJECTIVES, objectives(ev, MODELS)))
    assert math.isfinite(obj["push"])               # the robot's own figure
    assert math.isinf(obj["push_models"]) and math.isinf(obj["settling"]) and math.isinf(obj["tracking"])
    assert obj["radius"] == pytest.approx(1.05)
    assert not ev.certified


def test_the_choice_is_the_fastest_certified_whatever_the_order():
    rng = random.Random(7)
    evs = [evaluation(i, rng, certified=(i % 3 == 0)) for i in range(30)]
    chosen = choose(evs, MODELS)
    assert chosen is not None and chosen.certified
    worst_push = lambda ev: objectives(ev, MODELS)[0]  # noqa: E731
    assert worst_push(chosen) == min(worst_push(ev) for ev in evs if ev.certified)
    for perm in itertools.islice(itertools.permutations(range(5)), 5):
        shuffled = list(evs)
        random.Random(sum(perm)).shuffle(shuffled)
        assert choose(shuffled, MODELS) is chosen


def test_fastest_on_every_model_judges_the_worst_push():
    rng = random.Random(11)
    evs = [evaluation(i, rng, certified=True) for i in range(30)]
    chosen = choose(evs, MODELS, "every-model")
    worst = lambda ev: max(objectives(ev, MODELS)[:2])  # noqa: E731
    assert worst(chosen) == min(worst(ev) for ev in evs)
    with pytest.raises(ValueError, match="fastest_on"):
        choose(evs, MODELS, "fastest")


def test_the_second_incumbent_is_the_fastest_on_every_model():
    rng = random.Random(5)
    evs = [evaluation(i, rng, certified=True) for i in range(40)]
    first, second = incumbents(evs, MODELS, count=2)
    assert first is choose(evs, MODELS, "robot")
    assert second is choose(evs, MODELS, "every-model") and second is not first
    three = incumbents(evs, MODELS, count=3)
    assert three[:2] == [first, second] and len({ev.key for ev in three}) == 3


def test_without_a_certified_candidate_the_incumbent_is_the_nearest():
    rng = random.Random(1)
    evs = [evaluation(i, rng, certified=False) for i in range(10)]
    assert choose(evs, MODELS) is None
    best = incumbent(evs, MODELS)
    assert best.max_radius == min(ev.max_radius for ev in evs)


def result_of(evs, designs=None) -> SearchResult:
    return SearchResult(evaluations=tuple(evs), designs=designs or {}, models=MODELS, front=(), chosen=None)


def test_reasons_name_the_nearest_spectral_radius_and_what_relaxes_it():
    rng = random.Random(2)
    evs = [evaluation(i, rng, certified=False) for i in range(6)]
    reasons = explain(result_of(evs), reduced_radius=0.93, eta=0.1, workspace_level=1.0, x_star_bound=0.1,
                      order=16, cables=4, measured=7)
    assert [r.condition for r in reasons] == ["spectral radius"]
    assert reasons[0].value == pytest.approx(1.05)
    assert "refined" in reasons[0].nearest and "decay rates" in reasons[0].relax


def test_reasons_name_the_nearest_manifold_and_the_references_share():
    evs = [Evaluation(observer=ObserverChoice(0.15 * k, 0, 10.0), controller=ControllerChoice(0.05, 100.0, 0.0, 1e4),
                      radii={"robot": 0.9, "refined": 0.95}, proved=True, manifold_ratio=1.0 + 0.2 * k,
                      scores={n: ModelScores(1.0, 1.0, 1.0, 0.1, 0.0) for n in MODELS}) for k in (1, 2, 3)]
    reasons = explain(result_of(evs), reduced_radius=0.93, eta=0.1, workspace_level=0.01, x_star_bound=0.2,
                      order=8, cables=4, measured=7)
    assert [r.condition for r in reasons] == ["manifold"]
    assert reasons[0].value == pytest.approx(1.2)
    assert "120 % of c" in reasons[0].nearest
    assert "fill the workspace" in reasons[0].nearest          # 0.2² = 0.04 > c = 0.01
    assert "tension range" in reasons[0].relax


def test_reasons_when_every_observer_fails_on_detectability():
    from softtrack_cli.tune.evaluate import Designed

    designs = {ObserverChoice(a, 0, 10.0): Designed(ObserverChoice(a, 0, 10.0), None,
                                                    "observer: (A_o, C_o) is not detectable: ...", 0.0)
               for a in (0.15, 0.3)}
    evs = [Evaluation(observer=o, controller=ControllerChoice(0.05, 100.0, 0.0, 1e4), error=d.error)
           for o, d in designs.items()]
    reasons = explain(result_of(evs, designs), reduced_radius=1.2, eta=0.1, workspace_level=1.0, x_star_bound=None,
                      order=8, cables=4, measured=3)
    assert [r.condition for r in reasons] == ["reduced model", "detectability"]
    assert "now 3" in reasons[1].relax


def test_config_tune_section_and_the_free_design(tmp_path):
    import yaml

    from softtrack_cli.config import load_config
    from softtrack_cli.errors import ConfigError
    from softtrack_cli.stages.design_choice import uses_tune

    base = yaml.safe_load(open("configs/beam.yaml"))
    base.pop("observer")
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(base))
    cfg, _ = load_config(path)
    assert uses_tune(cfg)
    for extra, free in (({"observer": {"solver": "cvxopt"}}, True), ({"controller": {"gain_bound": 50.0}}, False),
                        ({"tune": {"enabled": "off"}}, False)):
        path.write_text(yaml.safe_dump({**base, **extra}))
        assert uses_tune(load_config(path)[0]) is free, extra
    path.write_text(yaml.safe_dump({**base, "tune": {"observer_decay_rates": [0.2, 1.5]}}))
    with pytest.raises(ConfigError, match=r"tune -> observer_decay_rates\[1\]\] Input should be less than 1"):
        load_config(path)


def test_workers_from_the_environment(monkeypatch):
    from softtrack_cli.errors import ParameterError
    from softtrack_cli.tune.cluster import SCHEDULER_VARIABLE, WORKERS_VARIABLE, requested

    monkeypatch.setenv(WORKERS_VARIABLE, "3")
    monkeypatch.setenv(SCHEDULER_VARIABLE, "tcp://127.0.0.1:8786")
    assert requested() == (3, "tcp://127.0.0.1:8786")
    monkeypatch.setenv(WORKERS_VARIABLE, "two")
    with pytest.raises(ParameterError, match="workers") as err:
        requested()
    assert err.value.name == "workers"


def test_a_loop_that_holds_nothing_on_another_model_is_not_the_fastest():
    o = ObserverChoice(0.3, 0, 10.0)
    fragile = Evaluation(observer=o, controller=ControllerChoice(0.5, 100.0, 0.0, 1e4),
                         radii={"robot": 0.8, "refined": 0.994}, proved=True, manifold_ratio=0.5,
                         scores={"robot": ModelScores(0.3, 0.1, 1.0, 0.1, 0.0),
                                 "refined": ModelScores(math.inf, math.inf, 30.0, 0.1, 0.0)})
    holding = Evaluation(observer=o, controller=ControllerChoice(0.3, 100.0, 0.0, 1e4),
                         radii={"robot": 0.8, "refined": 0.93}, proved=True, manifold_ratio=0.5,
                         scores={"robot": ModelScores(0.6, 0.1, 1.0, 0.1, 0.0),
                                 "refined": ModelScores(1.5, 1.2, 5.0, 0.1, 0.0)})
    assert fragile.certified and holding.certified
    assert choose([fragile, holding], MODELS) is holding
    assert choose([fragile], MODELS) is fragile          # certified all the same, when alone


def test_a_tracking_limit_prefers_the_fastest_candidate_that_tracks_on_every_model():
    """With tune.tracking_limit the chosen candidate is the fastest among those whose worst
    tracking RMS over the models is within the limit; without one that tracks, the limit only
    reorders (the fastest overall is still chosen)."""
    rng = random.Random(3)
    evs = [evaluation(i, rng, certified=True) for i in range(40)]
    tracking = lambda ev: objectives(ev, MODELS)[3]  # noqa: E731
    limit = sorted(tracking(ev) for ev in evs)[len(evs) // 2]
    chosen = choose(evs, MODELS, "robot", tracking_limit=limit)
    assert tracking(chosen) <= limit
    within = [ev for ev in evs if tracking(ev) <= limit]
    assert chosen is choose(within, MODELS, "robot")
    assert choose(evs, MODELS, "robot", tracking_limit=-1.0) is choose(evs, MODELS, "robot")
    assert choose(evs, MODELS, "every-model", tracking_limit=limit) is choose(within, MODELS, "every-model")


def test_a_radius_limit_prefers_the_fastest_candidate_with_the_margin():
    """With tune.radius_limit the chosen candidate is the fastest among those whose largest
    spectral radius over the models is within the limit."""
    rng = random.Random(7)
    evs = [evaluation(i, rng, certified=True) for i in range(40)]
    radius = lambda ev: objectives(ev, MODELS)[7]  # noqa: E731
    limit = sorted(radius(ev) for ev in evs)[len(evs) // 2]
    chosen = choose(evs, MODELS, "robot", radius_limit=limit)
    assert radius(chosen) <= limit
    assert chosen is choose([ev for ev in evs if radius(ev) <= limit], MODELS, "robot")
