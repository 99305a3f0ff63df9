"""Stage ``reduce``: the low-order design model and the H2-error table (method.md §3, (56)).

Every method gives projection bases ``(V, W)`` of the backward-Euler descriptor model. The
Table I analogue compares each method's backward-Euler projection with the backward-Euler
full model (like with like: the distance between two discretisations is not reduction
error). The delivered design model uses the chosen order's bases with the configured
``design``: by default the continuous reduced model recovered exactly from the projection
and discretised by zero-order hold (method.md §8).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import DesignImpossibleError, SofttrackError
from ..stage_list import STAGE_HELP
from . import Stage, StageContext, StageOutput, config_error, register
from .parameters import parameter_keys


def _reducer(method: str, system, section, design: str, coords: str | None = None,
             irka_runs: dict[int, Any] | None = None, full=None, pre=None) -> Callable[[int], Any]:
    """A callable ``r ↦ ReducedModel`` for one method (solving shared work once).

    ``irka_runs`` shares IRKA's bases between the table, the order search and the design
    model: they depend on the order only, not on the design or the coordinates. With a
    pre-reduction ``pre`` (``reduction/prereduce.py``), IRKA and BT run on the pre-reduced
    model and their bases are lifted to the full model (``V = V_0V_1``, ``W = W_0W_1``); the
    reduced model is then made from the full model as without it. Modal truncation and POD
    always use the full model (the snapshot space need not hold modes the inputs do not reach).
    """
    coords = coords or section.coordinates
    which = section.outputs
    from ..reduction.projection import make_reduced_model

    def pre_info() -> dict:
        return {"prereduction": pre.info()} if pre is not None else {"prereduction": None}

    def check_pre_order(r: int) -> None:
        if pre is not None and r >= pre.system.nx:
            raise DesignImpossibleError(
                f"reduce ({method}, r = {r}): the pre-reduced model has only {pre.system.nx} states "
                f"(its own relative H2 error is {pre.h2_error.relative:.2e}); lower the order, raise "
                "reduce.prereduce_max_basis or lower reduce.prereduce_rtol, or set reduce.prereduce: off"
            )

    if method == "irka":
        from ..reduction.irka import irka
        from ..reduction.prereduce import lift_irka

        cache: dict[int, Any] = {} if irka_runs is None else irka_runs

        def reduce_irka(r: int):
            if r not in cache:
                check_pre_order(r)
                target = pre.system if pre is not None else system
                res = irka(target, r, which=which, tol=section.irka_tol, max_iter=section.irka_max_iter, full=full)
                cache[r] = lift_irka(pre, res) if pre is not None else res
            res = cache[r]
            info = {
                "converged": bool(res.converged),
                "iterations": int(res.iterations),
                "best_iteration": int(res.best_iteration),
                "h2_error_backward_euler": float(res.h2_error),
                "shifts_real": np.real(res.shifts).tolist(),
                "shifts_imag": np.imag(res.shifts).tolist(),
                "shift_change_history": [float(x) for x in res.shift_change_history],
                "h2_error_history": [float(x) for x in res.h2_error_history],
                **pre_info(),
            }
            return make_reduced_model(system, res.V, res.W, "irka", design=design, coordinates=coords, info=info)

        return reduce_irka
    if method == "bt":
        from ..reduction.bt import bt_reducer

        if pre is None:
            return bt_reducer(system, output=which, design=design, coordinates=coords,
                              tol=section.bt_adi_tol, max_steps=section.bt_adi_max_steps)
        from ..reduction.bt import DENSE_MAX_STATES, balanced_bases, gramian_factors

        factors: dict[str, Any] = {}

        def reduce_bt(r: int):
            check_pre_order(r)
            if "f" not in factors:
                # exact Gramians of the small model when it is small enough, else low-rank ADI
                gram = "dense" if pre.system.nx <= DENSE_MAX_STATES else "adi"
                factors["f"] = gramian_factors(pre.system, output=which, gramians=gram,
                                               tol=section.bt_adi_tol, max_steps=section.bt_adi_max_steps)
            bases = balanced_bases(pre.system, r, output=which, factors=factors["f"])
            V, W = pre.lift(bases.V, bases.W)
            return make_reduced_model(system, V, W, "bt", design=design, coordinates=coords,
                                      info={**bases.info, **pre_info()})

        return reduce_bt
    if method == "pod":
        from ..reduction.pod import pod_reducer

        return pod_reducer(system, design=design, coordinates=coords, seed=section.pod_seed)
    from ..reduction.modal import modal_reducer

    asked = list(section.table_orders) + list(section.candidate_orders)
    if section.order != "auto":
        asked.append(int(section.order))
    return modal_reducer(system, design=design, coordinates=coords, max_order=max(asked))


def _admissibility(design_reducer) -> Callable[[int, Any], str | None]:
    """Criterion 4 of the order (reduction/order.py): the design model at that order is stable
    (continuous poles in the left half plane, sampled ones inside the unit circle). (The
    decoupled reference model's ``r`` multiple of the tracked outputs is refused from the config
    before any stage runs: softtrack_cli/preflight.py.)"""
    from ..errors import DesignImpossibleError, NumericalError

    def check(r: int, be_model) -> str | None:
        if design_reducer is None:
            return None
        try:
            dm = design_reducer(r)
        except (DesignImpossibleError, NumericalError) as exc:
            return f"no design model: {exc}"
        rho = float(np.max(np.abs(np.linalg.eigvals(dm.A))))
        if not rho < 1.0:
            return f"its design model is unstable (spectral radius {rho:.4g})"
        if dm.A_cont is not None:
            re = float(np.max(np.real(np.linalg.eigvals(dm.A_cont))))
            if not re < 0.0:
                return f"its continuous model has a pole with real part {re:.4g} ≥ 0"
        return None

    return check


def frequency_response(system, reduced_be, design_model, which: str, h: float, n_points: int,
                       reference=None) -> dict[str, np.ndarray]:
    """Singular values of the full and reduced transfer matrices on the unit circle.

    One sparse complex factorisation per frequency for the full model (or for ``reference``,
    the pre-reduced model standing in for it); the reduced models are evaluated densely.
    ``z = e^{i 2π f h}`` for ``f`` log-spaced up to Nyquist.

    Returns
    -------
    dict with ``frequency_hz`` (k,), ``full``, ``reduced_backward_euler``, ``design_model``
    (k, min(p, m)) singular values.
    """
    from ..reduction.projection import reduced_outputs

    nyquist = 0.5 / h
    freqs = np.geomspace(nyquist * 1e-3, nyquist * 0.999, n_points)
    C_be = reduced_outputs(system.model, reduced_be.V, which)
    C_d = reduced_outputs(system.model, design_model.V, which)
    out = {"frequency_hz": freqs, "full": [], "reduced_backward_euler": [], "design_model": []}
    r = reduced_be.A.shape[0]
    ref = system if reference is None else reference
    for f in freqs:
        z = np.exp(2j * np.pi * f * h)
        out["full"].append(np.linalg.svd(ref.transfer(z, which), compute_uv=False))
        G_be = C_be @ np.linalg.solve(z * np.eye(r) - reduced_be.A, reduced_be.B)
        G_d = C_d @ np.linalg.solve(z * np.eye(r) - design_model.A, design_model.B)
        out["reduced_backward_euler"].append(np.linalg.svd(G_be, compute_uv=False))
        out["design_model"].append(np.linalg.svd(G_d, compute_uv=False))
    return {k: np.asarray(v) for k, v in out.items()}


def compute(ctx: StageContext) -> StageOutput:
    from ..codecs.model import sampled_from_artifact
    from ..codecs.reduced import reduced_to_payload
    from ..reduction.norms import h2_errors, hinf_errors, impulse_response
    from ..reduction.prereduce import (PREREDUCE_AUTO_MIN_STATES, PREREDUCE_NEGLIGIBLE_ERROR, prereduce,
                                       use_prereduction)
    from ..reduction.projection import reduced_outputs

    section = ctx.config.reduce
    sampled = sampled_from_artifact(ctx.inputs["assemble"])
    mech, h = sampled.mech, sampled.h
    max_order = 2 * mech.n - 1
    for key, orders in (("table_orders", section.table_orders), ("candidate_orders", section.candidate_orders)):
        if max(orders) > max_order:
            raise config_error(f"reduce -> {key}", f"orders must be below the full order {2 * mech.n}")
    system = sampled.design_system()
    rows: list[list[Any]] = []
    # a bad order given to a reducer is the config's order, or one of the candidates
    keys = {"order": "reduce -> order" if isinstance(section.order, int) else "reduce -> candidate_orders"}
    with ctx.reporter.progress("reduce") as progress, parameter_keys(keys):
        progress("full-order impulse response", 0.02)
        decision = use_prereduction(section.prereduce, system.nx)
        snapshots: list | None = None if decision is False else []
        full = impulse_response(system, which=section.outputs, snapshots=snapshots)
        pre, pre_note = None, None
        if snapshots is not None:
            progress("pre-reduction (mass POD of the impulse response)", 0.04)
            pre = prereduce(system, full, snapshots, rtol=section.prereduce_rtol,
                            max_basis=section.prereduce_max_basis)
            del snapshots
            eps = pre.h2_error.relative
            if decision is None and not eps <= PREREDUCE_NEGLIGIBLE_ERROR:
                pre_note = (f"pre-reduction not used: its own relative H2 error {eps:.2e} exceeds "
                            f"{PREREDUCE_NEGLIGIBLE_ERROR:.0e} (prereduce: auto below {PREREDUCE_AUTO_MIN_STATES} states)")
                pre = None
            elif not eps <= PREREDUCE_NEGLIGIBLE_ERROR:
                pre_note = (f"the pre-reduction's own relative H2 error {eps:.2e} is not negligible: every "
                            "error below includes it; raise reduce.prereduce_max_basis or lower reduce.prereduce_rtol")
        # ---- the Table I analogue: backward-Euler projections against the backward-Euler full model
        table: dict[str, list[float]] = {}
        failures: list[str] = []
        irka_runs: dict[int, Any] = {}
        methods = list(dict.fromkeys(section.table_methods))
        for i, method in enumerate(methods):
            # coordinates do not change an H2 error: "as-is" also covers non-minimal models
            reducer = _reducer(method, system, section, "backward-euler", coords="as-is", irka_runs=irka_runs,
                               full=full, pre=pre)
            errors = []
            for j, r in enumerate(section.table_orders):
                progress(f"{method} r = {r}", 0.05 + 0.6 * (i + j / len(section.table_orders)) / len(methods))
                if method == "modal" and r % 2:
                    errors.append(float("nan"))
                    continue
                try:
                    reduced = reducer(r)
                    errors.append(h2_errors(system, [reduced], full=full, which=section.outputs)[0].relative)
                except SofttrackError as exc:  # one failed entry does not sink the table
                    errors.append(float("nan"))
                    failures.append(f"{method} r = {r}: {exc}")
            table[method] = errors
        # ---- the order
        progress("choosing the order", 0.7)
        reducer_be = _reducer(section.method, system, section, "backward-euler", irka_runs=irka_runs, full=full, pre=pre)
        if section.order == "auto":
            from ..reduction.order import select_order

            design_reducer = (reducer_be if section.design == "backward-euler" else _reducer(
                section.method, system, section, section.design, irka_runs=irka_runs, full=full, pre=pre))
            admissible = _admissibility(design_reducer)
            selection = select_order(
                system, sorted(section.candidate_orders), reducer_be,
                dc_rtol=section.dc_gain_rtol, h2_tol=section.h2_rtol, damping_threshold=section.light_damping,
                nyquist_factor=section.nyquist_factor, pole_rtol=section.mode_rtol,
                which=section.outputs, stop_at_first=True, full=full, admissible=admissible,
            )
            kept_modes = [m.frequency_hz for m in selection.required_modes]
            for row in selection.table:
                verdict = "chosen" if row.passes else row.verdict
                ctx.reporter.detail(f"reduce: r = {row.r}: H2 {100 * row.h2_error:.3g} %, DC "
                                    f"{100 * row.dc_max_rel_deviation:.3g} %: {verdict}")
                rows.append([row.r, f"{100 * row.h2_error:.3g} %", f"{100 * row.dc_max_rel_deviation:.3g} %", verdict])
            if selection.order is None:
                tried = "; ".join(f"r = {row[0]}: H2 {row[1]}, DC {row[2]} {row[3]}" for row in rows)
                raise DesignImpossibleError(
                    f"reduce: tried {tried}.\n  No candidate order in {sorted(section.candidate_orders)} meets "
                    f"the criterion (relative H2 error ≤ {section.h2_rtol}, DC-gain singular values within "
                    f"{section.dc_gain_rtol}, every lightly damped mode below {section.nyquist_factor} × Nyquist "
                    "kept); add larger orders to reduce.candidate_orders or loosen the tolerances"
                )
            order = int(selection.order)
        else:
            order = int(section.order)
            kept_modes = []
        progress(f"design model, r = {order}", 0.8)
        final_be = reducer_be(order)
        err_be = h2_errors(system, [final_be], full=full, which=section.outputs)[0]
        final = final_be if section.design == "backward-euler" else _reducer(
            section.method, system, section, section.design, irka_runs=irka_runs, full=full, pre=pre)(order)
        # with a pre-reduction, its transfer function stands in for the full one in the sweeps
        # (one dense small solve per frequency instead of a full-size complex factorisation)
        reference = system if pre is None else pre.system
        progress("H∞ error", 0.85)
        C_be = reduced_outputs(system.model, final_be.V, section.outputs)
        hinf = hinf_errors(reference, [(final_be.A, final_be.B, C_be)], which=section.outputs,
                           n_points=section.hinf_points)[0]
        progress("frequency response", 0.92)
        bode = frequency_response(system, final_be, final, section.outputs, h, section.bode_points,
                                  reference=reference)
    if final.m >= final.r:
        ctx.reporter.warn(f"r = {final.r} ≤ m = {final.m}: stage bound needs r > m")

    payload = {
        **reduced_to_payload(final),
        "spectral_radius": float(np.max(np.abs(np.linalg.eigvals(final.A)))),
        "full_h2_norm": float(full.h2_norm),
        "h2_error_relative": float(err_be.relative),
        "hinf_error_relative": float(hinf.relative),
        "hinf_error_frequency_hz": float(hinf.frequency),
        "table": {"orders": np.asarray(section.table_orders, dtype=np.int64), "methods": methods,
                  **{m: np.asarray(v) for m, v in table.items()}},
        "lightly_damped_modes_hz": np.asarray(kept_modes),
        "prereduction_json": json.dumps(
            {"mode": section.prereduce, "used": pre is not None, "note": pre_note,
             **(pre.info() if pre is not None else {}),
             "reference_of_hinf_and_bode": "pre-reduced model" if pre is not None else "full model"},
            sort_keys=True),
        "measured_names": list(mech.measured_names), "tracked_names": list(mech.tracked_names),
    }

    payload["frequency_response"] = bode

    def plot() -> Path:
        from ..plots import plot_h2_table, plot_singular_values

        plot_singular_values(ctx.out_dir / "reduce_bode.png", bode, final.r, final.design)
        path = ctx.out_dir / "reduce_h2.png"
        plot_h2_table(path, section.table_orders, table, full.h2_norm)
        return path

    def summary(reporter) -> None:
        reporter.info(f"reduce: full-order H2 norm ‖G‖ = {full.h2_norm:.4g} ({full.steps} impulse steps, outputs: {section.outputs})")
        if pre is not None:
            reporter.info(
                f"reduce: pre-reduction ({section.prereduce}): mass-POD basis of the impulse response, "
                f"{pre.k} of {pre.n_snapshots} snapshot directions ({2 * pre.k} states), its own relative H2 "
                f"error {pre.h2_error.relative:.2e}; IRKA and BT run on it, errors are against the full model, "
                "the H∞ sweep and the plot use it as the reference"
            )
        if pre_note:
            reporter.warn(f"reduce: {pre_note}")
        reporter.table(
            "relative H2 error (56), backward-Euler projections vs the backward-Euler full model",
            ["r"] + methods,
            [[r] + [f"{100 * table[m][j]:.3g} %" for m in methods] for j, r in enumerate(section.table_orders)],
        )
        for line in failures:
            reporter.warn(f"table entry not computed: {line}")
        if rows:
            reporter.table("order criterion", ["r", "H2 error", "DC-gain deviation", "lightly damped modes / verdict"], rows)
        info = final.info
        conv = ""
        if final.method == "irka":
            conv = f", IRKA {'converged' if info.get('converged') else 'did NOT converge (best iterate kept)'} in {info.get('iterations')} iterations"
        reporter.info(
            f"reduce: {final.method} r = {final.r}, design {final.design}, coordinates {info.get('coordinates', '?')}{conv}; "
            f"H2 error {100 * err_be.relative:.3g} %, H∞ error {100 * hinf.relative:.3g} % (at {hinf.frequency:.2f} Hz); "
            f"spectral radius {payload['spectral_radius']:.4f}"
        )
        if kept_modes:
            reporter.info("reduce: lightly damped modes kept: " + ", ".join(f"{f:.2f} Hz" for f in kept_modes))

    return StageOutput(payload=payload, summary=summary, side_files=[plot])


register(
    Stage(
        name="reduce",
        help=STAGE_HELP["reduce"],
        sections=lambda config: ("reduce",),
        upstream=lambda config: ("assemble",),
        input_files=lambda config, base: [],
        compute=compute,
    )
)
