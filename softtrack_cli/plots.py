"""Every figure softtrack writes (PNG, drawn with matplotlib's Agg canvas: no display needed).

Each figure is drawn once. A figure is laid out as pyplot would lay it out (the default
subplot box of ``figsize``), on a canvas ``CANVAS_MARGIN_IN`` larger on every side so that
tick labels, axis labels and titles outside the axes have room; after the one draw the
canvas is cropped to its ink plus ``PAD_IN``, which is what ``savefig(bbox_inches="tight")``
gives, without that option's second layout pass. Only when the ink reaches the canvas edge
(labels longer than the margin) does the figure go through ``bbox_inches="tight"``.
No pyplot: no global figure registry, nothing to close.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .artifacts import atomic_target

#: Resolution of every PNG, dots per inch: legible 7-8 pt legend text, figures ~0.5-1 MPx.
DPI = 120
#: Blank border kept around the ink, inches (matplotlib's own ``savefig.pad_inches``).
PAD_IN = 0.1
#: Extra canvas on each side of ``figsize`` for text outside the axes, inches: the longest
#: labels softtrack draws (the manifold's bar names) reach ~0.8 in past pyplot's figure edge.
CANVAS_MARGIN_IN = 1.5
#: zlib level of the PNG: 2 is ~1.5x faster than PIL's default 6 for ~10 % larger files.
PNG_COMPRESS_LEVEL = 2

_POWER_LABEL = re.compile(r"\$\\mathdefault\{(-?)(?:([0-9.]+)\\times)?(\d+)\^\{(-?\d+)\}\}\$")


def _new_figure(figsize: tuple[float, float]):
    """A pyplot-free Agg figure whose subplot box is pyplot's default box of ``figsize``.

    Parameters
    ----------
    figsize : (2,) float, in
        Width and height pyplot would be given; the canvas is ``2 * CANVAS_MARGIN_IN``
        larger in each direction, the axes keep their size and relative placement.
    """
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    w, h = (float(v) for v in figsize)
    m = CANVAS_MARGIN_IN
    W, H = w + 2 * m, h + 2 * m
    rc = matplotlib.rcParams
    fig = Figure(figsize=(W, H), dpi=DPI)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(
        left=(m + rc["figure.subplot.left"] * w) / W, right=(m + rc["figure.subplot.right"] * w) / W,
        bottom=(m + rc["figure.subplot.bottom"] * h) / H, top=(m + rc["figure.subplot.top"] * h) / H,
    )
    return fig


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _unicode_power(label: str) -> str:
    """``$\\mathdefault{2\\times10^{-3}}$`` → ``2×10⁻³``: a log-axis tick label as plain text.

    The mathtext labels of matplotlib's log formatter cost a TeX-like parse and layout per
    label and draw; Unicode superscripts (all in DejaVu Sans) read the same. Labels of any
    other form are returned unchanged.
    """
    m = _POWER_LABEL.fullmatch(label)
    if m is None:
        return label
    sign, coeff, base, exponent = m.groups()
    sign = "\u2212" if sign else ""
    coeff = f"{coeff}×" if coeff else ""
    return f"{sign}{coeff}{base}{exponent.translate(_SUPERSCRIPT)}"


@functools.cache
def _plain_log_formatter_class():
    """matplotlib's log tick formatter with ``_unicode_power`` labels (built on first use)."""
    from matplotlib.ticker import LogFormatterSciNotation

    class PlainLogFormatter(LogFormatterSciNotation):
        def __call__(self, x, pos=None):
            return _unicode_power(super().__call__(x, pos))

    return PlainLogFormatter


def _plain_log_labels(axis) -> None:
    """Give a log-scaled ``axis`` (an XAxis/YAxis) plain-text power labels (see
    ``_unicode_power``): the same ticks and choice of labelled ticks as matplotlib's.
    A linear axis is left alone."""
    if axis.get_scale() != "log":
        return
    formatter = _plain_log_formatter_class()
    base = axis.get_transform().base
    axis.set_major_formatter(formatter(base))
    axis.set_minor_formatter(formatter(base, labelOnlyBase=False))


def _title(ax, text: str) -> None:
    """Title ``text`` just above the axes (``y = 1``, the default pad).

    Where matplotlib would put it too: every softtrack figure has its x ticks and labels
    below the axes, and the y offset text (top left) is far from a centred title. Fixing
    the position spares matplotlib's automatic placement, which re-measures the y tick
    labels on every draw.
    """
    ax.set_title(text, y=1.0)


def _ink_box(rgba: np.ndarray, background: np.ndarray) -> tuple[int, int, int, int] | None:
    """``(row0, row1, col0, col1)`` (half-open, pixels) of the pixels that differ from the
    background colour, or None for a blank canvas.

    Parameters
    ----------
    rgba : (H, W, 4) uint8
    background : (4,) uint8
    """
    # one 32-bit comparison per pixel instead of four byte comparisons
    ink = np.ascontiguousarray(rgba).view(np.uint32)[..., 0] != background.view(np.uint32)[0]
    rows = np.flatnonzero(ink.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(ink[rows[0]: rows[-1] + 1].any(axis=0))
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def _save(fig, path: Path) -> Path:
    """Draw ``fig`` once, crop it to its ink plus ``PAD_IN`` and write the PNG atomically
    (a temporary PNG in the same folder, then a rename)."""
    from matplotlib.colors import to_rgba
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    background = np.round(255 * np.asarray(to_rgba(fig.get_facecolor()))).astype(np.uint8)
    box = _ink_box(rgba, background)
    pad = round(PAD_IN * DPI)
    n_rows, n_cols = rgba.shape[:2]
    with atomic_target(path, suffix=".png") as tmp:
        if box is None or box[0] < pad or box[2] < pad or box[1] > n_rows - pad or box[3] > n_cols - pad:
            # ink at the canvas edge: text is cut there; let matplotlib measure and redraw
            fig.savefig(tmp, dpi=DPI, bbox_inches="tight", pad_inches=PAD_IN)
        else:
            crop = rgba[box[0] - pad: box[1] + pad, box[2] - pad: box[3] + pad]
            if crop[..., 3].min() == 255:  # opaque: the alpha channel carries nothing
                crop = crop[..., :3]
            Image.fromarray(np.ascontiguousarray(crop)).save(
                tmp, format="png", compress_level=PNG_COMPRESS_LEVEL)
    return path


def plot_h2_table(path: Path, orders: Sequence[int], errors: Mapping[str, Sequence[float]], full_norm: float) -> Path:
    """Relative H2 error (56) against the order, one line per method (the Table I analogue).

    Parameters
    ----------
    path : Path
        Target PNG.
    orders : (k,) int
    errors : mapping of method -> (k,) float
        Relative errors (NaN where a method cannot give that order, inf where unstable).
    full_norm : float
        ``‖G‖_H2`` of the full model, for the title.
    """
    fig = _new_figure((6, 4))
    ax = fig.subplots()
    for method, values in errors.items():
        v = np.asarray(values, dtype=float)
        ok = np.isfinite(v) & (v > 0)
        ax.semilogy(np.asarray(orders)[ok], 100 * v[ok], marker="o", label=method)
    _plain_log_labels(ax.yaxis)
    ax.set_xlabel("reduced order r")
    ax.set_ylabel("relative H2 error (%)")
    _title(ax, f"H2 error of reduced models (‖G‖_H2 = {full_norm:.3g})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return _save(fig, path)


def plot_eps_series(path: Path, time: np.ndarray, eps_norm: np.ndarray, eta: float) -> Path:
    """‖ε_k‖ of every sampled trajectory over time, with the bound η marked (method.md §4).

    Parameters
    ----------
    time : (T',) float, s
    eps_norm : (T', k) float
    eta : float
    """
    fig = _new_figure((7, 4))
    ax = fig.subplots()
    ax.plot(time, eps_norm, lw=0.6, alpha=0.6)
    ax.axhline(eta, color="k", ls="--", label=f"η = {eta:.3g}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("‖ε_k‖")
    _title(ax, "unmatched modelling error over the sampled workspace")
    ax.legend()
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_eps_reach(path: Path, curves: Mapping[str, object], etas: Mapping[str, float] | None = None) -> Path:
    """‖ε_k‖ against the tip's distance from rest, per distance bin (method.md §4).

    Parameters
    ----------
    curves : mapping label → EpsilonReach
        One curve per plant (:func:`softtrack_cli.bound.reach.eps_against_reach`): the largest
        ‖ε‖ of each bin (solid, dots) and its 95th percentile (dashed), at the bin centres, mm.
    etas : mapping label → float, optional
        η of each plant, drawn as a dotted horizontal line in the curve's colour.
    """
    fig = _new_figure((7, 4))
    ax = fig.subplots()
    for i, (label, reach) in enumerate(curves.items()):
        colour = f"C{i}"
        d = 1e3 * np.asarray(reach.centres)
        ax.plot(d, reach.eps_max, "o-", color=colour, ms=3, lw=1.2, label=f"{label}: max per bin")
        ax.plot(d, reach.eps_p95, "--", color=colour, lw=0.9, label=f"{label}: 95th percentile")
        if etas and label in etas:
            ax.axhline(etas[label], color=colour, ls=":", lw=0.8, label=f"{label}: η = {etas[label]:.3g}")
    values = np.concatenate([np.asarray(r.eps_max, float) for r in curves.values()] or [np.zeros(0)])
    values = values[np.isfinite(values) & (values > 0)]
    ax.set_xlabel("tip distance from rest (mm)")
    ax.set_ylabel("‖ε_k‖")
    ax.set_xlim(left=0)
    if values.size and values.max() > 100 * values.min():  # curves decades apart: both visible on a log axis
        ax.set_yscale("log")
        _plain_log_labels(ax.yaxis)
    else:
        ax.set_ylim(bottom=0)
    _title(ax, "unmatched modelling error against the reach")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_workspace(path: Path, workspace) -> Path:
    """The reachable marker positions in the x–y plane (static and along trajectories), cm."""
    fig = _new_figure((5, 5))
    ax = fig.subplots()
    # the clouds are displacements from rest unless a rest position is recorded
    rest = np.zeros(3) if workspace.rest_position is None else np.asarray(workspace.rest_position)
    traj = np.asarray(workspace.trajectory_points)
    stat = np.asarray(workspace.static_points)
    if traj.size:
        ax.plot(100 * (traj[:, 0] - rest[0]), 100 * (traj[:, 1] - rest[1]), ".", ms=1, alpha=0.3, label="along trajectories")
    if stat.size:
        ax.plot(100 * (stat[:, 0] - rest[0]), 100 * (stat[:, 1] - rest[1]), "o", ms=3, label="steady states")
    ax.set_xlabel("x (cm, from rest)")
    ax.set_ylabel("y (cm, from rest)")
    ax.set_aspect("equal")
    _title(ax, f"{workspace.marker} workspace")
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_singular_values(path: Path, response: Mapping[str, np.ndarray], order: int, design: str) -> Path:
    """Singular values of the full and reduced transfer matrices against frequency.

    Parameters
    ----------
    response : mapping
        ``frequency_hz`` (k,), and (k, q) singular values under ``full``,
        ``reduced_backward_euler`` and ``design_model``.
    order : int
    design : str
    """
    fig = _new_figure((7, 4.5))
    ax = fig.subplots()
    f = response["frequency_hz"]
    for key, style, label in (
        ("full", "-", "full model (backward Euler)"),
        ("reduced_backward_euler", "--", f"reduced r = {order}, backward Euler"),
        ("design_model", ":", f"design model r = {order}, {design}"),
    ):
        sv = np.asarray(response[key])
        for j in range(sv.shape[1]):
            ax.loglog(f, sv[:, j], style, color=f"C{['full', 'reduced_backward_euler', 'design_model'].index(key)}",
                      label=label if j == 0 else None, lw=1.2)
    _plain_log_labels(ax.xaxis)
    _plain_log_labels(ax.yaxis)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("singular values of G(e^{iωh})")
    _title(ax, "frequency response, full and reduced")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


#: The paper's colours (Fig. 7–9): the wanted trajectory black, the reference model's output
#: red, the robot's tip blue; the open-loop baseline green.
WANTED_STYLE = dict(color="k", lw=2.4, alpha=0.55, label="wanted")
REFERENCE_STYLE = dict(color="tab:red", lw=1.3, ls="--", label="reference model")
TIP_STYLE = dict(color="tab:blue", lw=1.1, label="robot (closed loop)")
OPEN_LOOP_STYLE = dict(color="tab:green", lw=1.0, ls=":", label="open loop")
#: The same loop on the nonlinear (corotational) plant (simulate.nonlinear).
NONLINEAR_STYLE = dict(color="tab:orange", lw=1.3, ls="-.", label="nonlinear robot (corotational)")


def plot_scenario(path: Path, result, baseline, wanted: np.ndarray, names, cable_names, limits,
                  plane: Sequence[str] | None = None, nonlinear=None) -> Path:
    """One scenario in the style of the paper's Fig. 7–9: the wanted trajectory (black), the
    reference model's output (red) and the robot's tip (blue) per tracked output (mm), the
    open-loop baseline dotted, and the cable tensions. With exact shaping the red curve lies on
    the black one. ``plane``: two tracked outputs drawn against each other in one more panel
    (a circle or a figure-8 in the x–y plane). ``nonlinear``: the same loop's run on the
    nonlinear plant, drawn orange dash-dotted (its tensions too, thin and dash-dotted)."""
    axes_idx = [i for i, n in enumerate(names)]
    extra = 1 if plane else 0
    fig = _new_figure((7, 2.0 * (len(axes_idx) + 1) + 3.2 * extra))
    grid = fig.add_gridspec(len(axes_idx) + 1 + extra, 1,
                            height_ratios=[1.0] * (len(axes_idx) + 1) + ([1.8] if extra else []))
    axs = [fig.add_subplot(grid[0])]
    axs += [fig.add_subplot(grid[k], sharex=axs[0]) for k in range(1, len(axes_idx) + 1)]
    t = result.t
    # beside the nonlinear robot, the blue curve is the linear plant's
    tip_style = TIP_STYLE if nonlinear is None else dict(TIP_STYLE, label="linear robot (closed loop)")
    for ax, i in zip(axs, axes_idx):
        ax.plot(t[: len(wanted)], 1e3 * wanted[:, i], **WANTED_STYLE)
        if result.y_ref is not None:
            ax.plot(t, 1e3 * result.y_ref[:, i], **REFERENCE_STYLE)
        ax.plot(t, 1e3 * result.y_t[:, i], **tip_style)
        if nonlinear is not None:
            ax.plot(nonlinear.t, 1e3 * nonlinear.y_t[:, i], **NONLINEAR_STYLE)
        if baseline is not None:
            ax.plot(baseline.t, 1e3 * baseline.y_t[:, i], **OPEN_LOOP_STYLE)
        ax.set_ylabel(f"{names[i]} (mm)")
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=7, ncol=4, loc="upper right")
    ax = axs[len(axes_idx)]
    tension = np.asarray(result.tension)
    for j in range(tension.shape[1]):
        line, = ax.plot(t[: tension.shape[0]], tension[:, j], lw=1, label=cable_names[j])
        if nonlinear is not None:
            nt = np.asarray(nonlinear.tension)
            ax.plot(nonlinear.t[: nt.shape[0]], nt[:, j], lw=0.8, ls="-.", color=line.get_color())
    ax.axhline(float(np.max(limits.tension_max)), color="k", ls=":", lw=0.8)
    ax.axhline(float(np.min(limits.tension_min)), color="k", ls=":", lw=0.8)
    ax.set_ylabel("tension (N)")
    ax.set_xlabel("time (s)")
    ax.legend(fontsize=7, ncol=4)
    ax.grid(alpha=0.3)
    if plane:
        a, b = (list(names).index(n) for n in plane)
        ax = fig.add_subplot(grid[-1])
        ax.plot(1e3 * wanted[:, a], 1e3 * wanted[:, b], **WANTED_STYLE)
        if result.y_ref is not None:
            ax.plot(1e3 * result.y_ref[:, a], 1e3 * result.y_ref[:, b], **REFERENCE_STYLE)
        ax.plot(1e3 * result.y_t[:, a], 1e3 * result.y_t[:, b], **tip_style)
        if nonlinear is not None:
            ax.plot(1e3 * nonlinear.y_t[:, a], 1e3 * nonlinear.y_t[:, b], **NONLINEAR_STYLE)
        ax.set_xlabel(f"{plane[0]} (mm)")
        ax.set_ylabel(f"{plane[1]} (mm)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_manifold(path: Path, levels: Mapping[str, float | None], c: float) -> Path:
    """The invariant manifold (41) against the workspace level ``c`` (method.md §7).

    Horizontal bars of squared reduced-state radii on a log scale: the workspace level ``c``
    on which ``‖ε‖ ≤ η`` was measured, the largest ``‖x_r‖²`` sampled there, and the bounds
    on ``‖x_r‖²`` (tight normalisation, ℓ1 from rest, the paper's ``λ_min`` normalisation).
    The certificate needs the manifold below ``c``.

    Parameters
    ----------
    levels : mapping label → float or None
        Squared radii in the design coordinates of ``x_r`` (None: not computed, skipped).
    c : float
        The workspace level, drawn as a vertical line.
    """
    items = [(k, float(v)) for k, v in levels.items() if v is not None and np.isfinite(v) and v > 0]
    fig = _new_figure((7, 0.6 * len(items) + 1.4))
    ax = fig.subplots()
    labels = [k for k, _ in items]
    values = [v for _, v in items]
    colors = ["tab:green" if v < c else "tab:red" for v in values]
    ax.barh(range(len(items)), values, color=colors, alpha=0.8)
    ax.axvline(c, color="k", ls="--", label=f"workspace level c = {c:.3g}")
    for i, v in enumerate(values):
        ax.text(v, i, f"  {100 * v / c:.3g} % of c", va="center", fontsize=8)
    ax.set_yticks(range(len(items)), labels)
    ax.set_xscale("log")
    _plain_log_labels(ax.xaxis)
    ax.set_xlabel("‖x_r‖² (reduced coordinates)")
    _title(ax, "invariant manifold (41) against the workspace")
    ax.invert_yaxis()
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3, axis="x")
    xmax = max(values + [c]) * 30
    ax.set_xlim(min(values + [c]) / 3, xmax)
    return _save(fig, path)


def plot_convergence(path: Path, report: Mapping) -> Path:
    """Relative error of the first frequency and of the static tip displacement against the
    reference (converged) estimate, per element, over the number of DOFs (log-log).

    Parameters
    ----------
    path : Path
    report : mapping
        The ``convergence`` payload: ``element``, ``n_dofs``, ``frequency_error`` (k, modes),
        ``tip_error`` (k, cables), ``reference`` (``method``).
    """
    from matplotlib.ticker import NullFormatter

    fig = _new_figure((7.5, 3.2))
    elements = np.asarray(report["element"])
    dofs = np.asarray(report["n_dofs"], dtype=float)
    colours = {"P1": "tab:red", "P2": "tab:blue"}
    panels = [("frequency_error", "first frequency"), ("tip_error", "static tip displacement, cable 1")]
    for k, (key, title) in enumerate(panels):
        ax = fig.add_subplot(1, 2, k + 1)
        err = np.abs(np.asarray(report[key])[:, 0])
        for element in ("P1", "P2"):
            sel = np.flatnonzero(elements == element)
            if sel.size == 0:
                continue
            sel = sel[np.argsort(dofs[sel])]
            ax.loglog(dofs[sel], np.maximum(err[sel], 1e-7), "o-", color=colours[element], label=element)
        ax.axhline(0.01, color="0.5", lw=0.8, ls="--", label="1 %")
        ax.set_xlabel("degrees of freedom")
        if k == 0:
            ax.set_ylabel(f"|error| against the {report['reference']['method']} estimate", fontsize=8)
        _title(ax, title)
        _plain_log_labels(ax.xaxis)
        _plain_log_labels(ax.yaxis)
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        ax.legend(fontsize=8)
    return _save(fig, path)


def plot_pareto(path: Path, radius: Sequence[float], speed: Sequence[float], certified: Sequence[bool],
                on_front: Sequence[bool], chosen: int | None, models: Sequence[str], speed_label: str) -> Path:
    """The design search (softtrack_cli/tune/): every candidate's speed on the robot's plant
    against its largest full-order spectral radius over the models; the Pareto front's designs
    drawn large (filled: certified for the robot), the others small and grey, the chosen
    design circled. The dashed line ρ = 1 separates the loops that some model of the robot
    does not hold.

    Parameters
    ----------
    radius, speed : (n,) float
        Per candidate: the largest spectral radius, and push recovery (or settling), s.
    certified, on_front : (n,) bool
    chosen : int or None
        Index of the chosen candidate.
    models : sequence of str
    speed_label : str
    """
    fig = _new_figure((7, 4.2))
    ax = fig.subplots()
    x, y = np.asarray(radius, float), np.asarray(speed, float)
    cert, front = np.asarray(certified, bool), np.asarray(on_front, bool)
    ok = np.isfinite(x) & np.isfinite(y)
    rest = ok & ~front
    if rest.any():
        ax.scatter(x[rest], y[rest], s=10, color="0.7", label="other candidates")
    for flag, label, style in ((True, "front, certified for the robot", dict(color="tab:green")),
                               (False, "front, not certified", dict(facecolors="none", edgecolors="tab:red"))):
        sel = ok & front & (cert == flag)
        if sel.any():
            ax.scatter(x[sel], y[sel], s=30, label=label, **style)
    if chosen is not None and ok[chosen]:
        ax.scatter([x[chosen]], [y[chosen]], s=170, facecolors="none", edgecolors="k", lw=1.5, label="chosen")
    ax.axvline(1.0, color="k", ls="--", lw=0.8)
    ax.set_xlabel("largest full-order spectral radius over " + ", ".join(models))
    ax.set_ylabel(speed_label)
    _title(ax, "design search: speed against robustness")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return _save(fig, path)


def plot_workspace_sweep(path: Path, angles_deg: Sequence[float], nonlinear: Sequence[float | None],
                         failed: Sequence[float], linear_static: Sequence[float],
                         projection: Sequence[float] | None = None, marker: str = "tip") -> Path:
    """The workspace sweep (bench/bench_workspace.py) as a polar plot of reaches, mm.

    Parameters
    ----------
    angles_deg : (k,) float
        Directions in the marker's x–y plane, degrees from x.
    nonlinear : (k,) float or None, m
        The largest reach the certified loop holds to its tolerance on the nonlinear plant
        (None: not even the bracket's bottom); drawn with the smallest failing reach as a band.
    failed : (k,) float, m
    linear_static : (k,) float, m
        The linear static workspace along each direction, the marker in the plane.
    projection : (k,) float or None, m
        The linear static reach with the other marker rows free (dotted; it can be an order
        of magnitude larger and then flattens the rest).
    """
    fig = _new_figure((5.5, 5.5))
    ax = fig.add_subplot(projection="polar")
    t = np.radians(np.append(np.asarray(angles_deg, float), float(angles_deg[0])))

    def closed(v):
        a = np.array([np.nan if x is None else 1e3 * float(x) for x in v])
        return np.append(a, a[0])

    ok, bad = closed(nonlinear), closed(failed)
    ax.fill_between(t, np.nan_to_num(ok), bad, color="tab:blue", alpha=0.15, lw=0,
                    label="bisection bracket")
    ax.plot(t, ok, "o-", color="tab:blue", lw=1.5, ms=4, label="certified loop, nonlinear plant")
    ax.plot(t, closed(linear_static), "s--", color="tab:red", lw=1.2, ms=3,
            label=f"linear static workspace ({marker} in the plane)")
    if projection is not None:
        ax.plot(t, closed(projection), ":", color="0.4", lw=1.0, label="linear static, z free")
    ax.set_rlabel_position(22.5)
    ax.set_ylim(0, None)
    ax.grid(alpha=0.4)
    ax.set_title(f"{marker} reach along directions in the x–y plane (mm)", y=1.08)  # above the 90° label
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.06), ncol=1)
    return _save(fig, path)
