"""The figures (softtrack_cli.plots): valid PNGs of matplotlib's own tight size, nothing
clipped, nothing left beside them, log labels that say the tick values, the tick filter
invisible in the pixels, and no peak lost."""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

from softtrack_cli import plots

#: Ink box against matplotlib's text-extent box: they differ by a few pixels per side
#: (glyph ascent/descent space, antialiasing fringe).
SIZE_SLACK_PX = 4
#: Blur (Gaussian sigma, pixels) before two renderings of one figure are compared.
BLUR_PX = 1.5
#: Largest blurred grey-level difference between the one-draw PNG and matplotlib's
#: ``bbox_inches="tight"`` PNG of the same figure: between the ~0.23 of pixel snapping and
#: the ~0.4 of one missing digit.
SAME_FIGURE_MAX_DIFF = 0.3
#: Width of the border that must be pure background, pixels (the pad is 12 px at 120 dpi).
BORDER_PX = 10


def _read(path: Path) -> np.ndarray:
    """The PNG's pixels as (H, W, channels) uint8, after PIL's integrity check."""
    with Image.open(path) as im:
        assert im.format == "PNG"
        im.verify()
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def _border_is_background(img: np.ndarray, width: int = BORDER_PX) -> bool:
    """True when the outer ``width`` rows and columns are all white (nothing reaches or is
    cut at the image edge)."""
    white = np.all(img == 255, axis=2)
    return bool(white[:width].all() and white[-width:].all() and white[:, :width].all() and white[:, -width:].all())


def _blurred_difference(a: np.ndarray, b: np.ndarray, max_shift: int = SIZE_SLACK_PX) -> float:
    """Largest grey-level difference (0..1) of ``a`` and ``b`` blurred by ``BLUR_PX``, once
    aligned by the integer shift (up to ``max_shift``) that matches them best.

    A sub-pixel offset of the figure moves snapped lines and glyph edges by a pixel, so a
    pixel-by-pixel comparison would not do; the blur absorbs that (≤ 0.23 measured on these
    figures) while one missing digit of a tick label still differs by ~0.4.
    """
    from scipy.ndimage import gaussian_filter

    ga = gaussian_filter(a.astype(float).mean(axis=2) / 255, BLUR_PX)
    gb = gaussian_filter(b.astype(float).mean(axis=2) / 255, BLUR_PX)
    best = None
    for dy in range(-max_shift, max_shift + 1):
        for dx in range(-max_shift, max_shift + 1):
            ya, yb, xa, xb = max(dy, 0), max(-dy, 0), max(dx, 0), max(-dx, 0)
            h = min(ga.shape[0] - ya, gb.shape[0] - yb)
            w = min(ga.shape[1] - xa, gb.shape[1] - xb)
            d = np.abs(ga[ya: ya + h, xa: xa + w] - gb[yb: yb + h, xb: xb + w])
            if best is None or d.mean() < best[0]:
                best = (d.mean(), d.max())
    return float(best[1])


# --------------------------------------------------------------------------------------
# small inputs, shaped as the stages pass them
# --------------------------------------------------------------------------------------


def _scenario_inputs(with_baseline: bool):
    rng = np.random.default_rng(0)
    n, names, cables = 300, ["tip.x", "tip.y", "tip.z"], ["cable1", "cable2", "cable3", "cable4"]
    t = 0.04 * np.arange(n)
    wanted = np.zeros((n, 3))
    wanted[20:, 0] = 5e-3
    y_ref = wanted * (1 - np.exp(-t / 0.5))[:, None]
    y_t = y_ref + 1e-4 * rng.standard_normal((n, 3))
    tension = 0.1 + 0.05 * np.tanh(t[:-1, None] - 2) * np.array([1.0, -0.5, 0.2, 0.0])
    result = SimpleNamespace(t=t, y_t=y_t, y_ref=y_ref, tension=tension)
    baseline = SimpleNamespace(t=t, y_t=y_t * 1.3) if with_baseline else None
    limits = SimpleNamespace(tension_min=np.zeros(4), tension_max=np.full(4, 1.5))
    return result, baseline, wanted, names, cables, limits


FIGURES = {
    "h2_table": lambda p: plots.plot_h2_table(
        p, [2, 4, 8, 16], {"irka": [0.3, 0.01, 1e-4, 1e-8], "bt": [0.4, 0.02, np.nan, 1e-7],
                           "modal": [0.8, 0.5, 0.2, np.inf]}, 0.045),
    "eps_series": lambda p: plots.plot_eps_series(
        p, np.linspace(0, 10, 250), np.abs(np.sin(np.outer(np.linspace(0, 10, 250), np.arange(1, 9)))) * 0.1, 0.12),
    "workspace": lambda p: plots.plot_workspace(p, SimpleNamespace(
        marker="tip", rest_position=None,
        static_points=np.random.default_rng(1).normal(0, 0.02, (400, 3)),
        trajectory_points=np.random.default_rng(2).normal(0, 0.05, (3000, 3)))),
    "singular_values": lambda p: plots.plot_singular_values(p, {
        "frequency_hz": np.logspace(-2, 1, 40),
        "full": np.outer(1 / (1 + np.logspace(-2, 1, 40) ** 2), [0.04, 0.008, 7e-4]),
        "reduced_backward_euler": np.outer(1 / (1 + np.logspace(-2, 1, 40) ** 2), [0.04, 0.008, 7e-4]) * 1.01,
        "design_model": np.outer(1 / (1 + np.logspace(-2, 1, 40) ** 2), [0.05, 0.009, 7e-4])}, 16, "zoh"),
    "scenario": lambda p: plots.plot_scenario(p, *_scenario_inputs(True)),
    "scenario_no_baseline": lambda p: plots.plot_scenario(p, *_scenario_inputs(False)),
    "manifold": lambda p: plots.plot_manifold(p, {
        "largest ‖x_r‖² sampled": 2.2, "manifold (41), tight": 0.94, "ℓ1 bound, from rest": None,
        "manifold (41), paper's λ_min": 1.9e3}, 2.24),
    "workspace_sweep": lambda p: plots.plot_workspace_sweep(
        p, 45.0 * np.arange(8), [6.1e-3, 7.2e-3, None, 7.2e-3, 6.1e-3, 7.2e-3, 6.2e-3, 7.2e-3],
        [6.6e-3, 7.5e-3, 2e-3, 7.5e-3, 6.6e-3, 7.5e-3, 6.6e-3, 7.5e-3], [0.017, 0.012] * 4, [0.064, 0.09] * 4),
}


@pytest.mark.parametrize("name", sorted(FIGURES))
def test_png_has_matplotlibs_tight_size_and_nothing_else_is_written(name, tmp_path, monkeypatch):
    """The one-draw crop gives the PNG that ``savefig(bbox_inches="tight")`` gives (same size
    within a few pixels, same pixels after alignment), with a white border, and leaves only
    the PNG in its folder."""
    ours = tmp_path / "ours" / f"{name}.png"
    assert FIGURES[name](ours) == ours
    assert sorted(p.name for p in ours.parent.iterdir()) == [ours.name]

    # the reference: matplotlib measures the same figure and draws it again
    monkeypatch.setattr(plots, "_ink_box", lambda *args: None)
    ref = tmp_path / "ref" / f"{name}.png"
    FIGURES[name](ref)
    assert sorted(p.name for p in ref.parent.iterdir()) == [ref.name]

    a, b = _read(ours), _read(ref)
    assert abs(a.shape[0] - b.shape[0]) <= SIZE_SLACK_PX, (a.shape, b.shape)
    assert abs(a.shape[1] - b.shape[1]) <= SIZE_SLACK_PX, (a.shape, b.shape)
    assert _blurred_difference(a, b) < SAME_FIGURE_MAX_DIFF
    assert _border_is_background(a)
    # exactly PAD_IN of white around the ink on every side: the size is ink box + 2 pads
    pad = round(plots.PAD_IN * plots.DPI)
    rows = np.flatnonzero(np.any(a != 255, axis=(1, 2)))
    cols = np.flatnonzero(np.any(a != 255, axis=(0, 2)))
    assert (rows[0], a.shape[0] - 1 - rows[-1], cols[0], a.shape[1] - 1 - cols[-1]) == (pad,) * 4
    assert rows[-1] - rows[0] > 250 and cols[-1] - cols[0] > 250  # a figure, not a blank canvas


def test_comparison_sees_one_missing_digit(tmp_path):
    """The figure comparison is not vacuous: blanking one digit's width of the topmost y
    tick label is seen."""
    img = _read(FIGURES["eps_series"](tmp_path / "eps.png"))
    rows, cols = np.nonzero(img[:, :80].mean(axis=2) < 128)
    top = rows.min()
    left = cols[rows < top + 10].min()
    patch = (slice(top - 2, top + 12), slice(left, left + 7))
    assert (img[patch].mean(axis=2) < 128).sum() > 5  # there is ink under the patch
    blanked = img.copy()
    blanked[patch] = 255
    assert _blurred_difference(img, img) == 0.0
    assert _blurred_difference(img, blanked) > SAME_FIGURE_MAX_DIFF


def test_text_longer_than_the_canvas_margin_is_not_clipped(tmp_path, monkeypatch):
    """A bar name far longer than CANVAS_MARGIN_IN: the ink would reach the canvas edge, so
    the figure goes through matplotlib's tight box; the whole name is in the PNG."""
    from matplotlib.figure import Figure

    redraws = []
    savefig = Figure.savefig

    def spy(fig, *args, **kwargs):
        redraws.append(kwargs.get("bbox_inches"))
        return savefig(fig, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", spy)
    long_name = "a bar name much longer than any softtrack draws, to overflow the margin " * 2
    img = _read(plots.plot_manifold(tmp_path / "long.png", {long_name: 0.9, "short": 2.0}, 1.0))
    assert redraws == ["tight"]
    assert _border_is_background(img)
    short = _read(plots.plot_manifold(tmp_path / "short.png", {"x": 0.9, "short": 2.0}, 1.0))
    assert redraws == ["tight"]  # a short name fits the margin: one draw, no second pass
    # the extra width is the name's: ~150 characters of 10 pt text, > 8 in at 120 dpi
    assert img.shape[1] - short.shape[1] > 8 * plots.DPI


def test_border_check_detects_a_layout_that_clips(tmp_path, monkeypatch):
    """The border check is not vacuous: the same long name drawn at pyplot's figure size
    without a tight box is cut at the left edge, and the check says so."""
    long_name = "a bar name much longer than the figure margin"
    monkeypatch.setattr(plots, "CANVAS_MARGIN_IN", 0.0)
    monkeypatch.setattr(plots, "_save", lambda fig, path: (fig.savefig(path, dpi=plots.DPI), Path(path))[1])
    img = _read(plots.plot_manifold(tmp_path / "clipped.png", {long_name: 0.9, "short": 2.0}, 1.0))
    assert not _border_is_background(img)


def test_a_failed_write_keeps_the_old_png_and_leaves_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "reduce_h2.png"
    target.write_bytes(b"old")

    def broken_save(self, *args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(Image.Image, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        FIGURES["h2_table"](target)
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == [target.name]


def test_unicode_power_labels():
    assert plots._unicode_power(r"$\mathdefault{10^{-2}}$") == "10⁻²"
    assert plots._unicode_power(r"$\mathdefault{10^{0}}$") == "10⁰"
    assert plots._unicode_power(r"$\mathdefault{2\times10^{13}}$") == "2×10¹³"
    assert plots._unicode_power(r"$\mathdefault{-10^{3}}$") == "\u221210³"
    for other in ("", "0.5", r"$\mathdefault{10^{1.50}}$"):
        assert plots._unicode_power(other) == other


_SUP_DIGITS = {c: str(i) for i, c in enumerate("⁰¹²³⁴⁵⁶⁷⁸⁹")}


def _label_value(label: str) -> float:
    """``3×10⁻²`` → 0.03."""
    m = re.fullmatch(r"(?:(\d+)×)?10(⁻?)([⁰¹²³⁴⁵⁶⁷⁸⁹]+)", label)
    assert m is not None, label
    coeff = float(m.group(1) or 1)
    exponent = int("".join(_SUP_DIGITS[c] for c in m.group(3))) * (-1 if m.group(2) else 1)
    return coeff * 10.0 ** exponent


@pytest.mark.parametrize("limits", [(1e-9, 1e2), (0.02, 0.3)])
def test_log_labels_are_plain_text_naming_their_ticks(limits):
    """Every label on a log axis is plain text whose value is its tick's location, on the
    ticks matplotlib would label (over many decades: decades only; within one decade: the
    in-between ticks too)."""
    labelled = []
    for plain in (False, True):
        fig = plots._new_figure((6, 4))
        ax = fig.subplots()
        ax.semilogy([0, 1], list(limits))
        ax.set_ylim(*limits)
        if plain:
            plots._plain_log_labels(ax.yaxis)
        fig.canvas.draw()
        ticks = [(t.get_loc(), t.label1.get_text()) for t in ax.yaxis.get_major_ticks() + ax.yaxis.get_minor_ticks()]
        labelled.append({loc for loc, text in ticks if text and limits[0] <= loc <= limits[1]})
        if plain:
            for loc, text in ticks:
                if text:
                    assert "$" not in text
                    assert _label_value(text) == pytest.approx(loc, rel=1e-9)
    assert labelled[0] == labelled[1] and labelled[1]


def test_a_one_sample_peak_is_drawn_full_height(tmp_path):
    """Lines are never thinned: a single-sample spike among 2001 reaches its value.

    Both series have the same axis limits (the η line at 1 sets them), so the two PNGs
    differ only where the spike is drawn, over its height in pixels.
    """
    t = np.linspace(0, 2, 2001)
    eps = np.zeros((t.size, 1))
    flat = _read(plots.plot_eps_series(tmp_path / "flat.png", t, eps, 1.0))
    eps[1001] = 1.0
    spike = _read(plots.plot_eps_series(tmp_path / "spike.png", t, eps, 1.0))
    assert flat.shape == spike.shape
    rows = np.flatnonzero(np.any(flat != spike, axis=(1, 2)))
    # axes height 0.77 * 4 in (pyplot's box) at DPI; y from -0.05 to 1.05: the spike is 1/1.1 of it
    spike_px = 0.77 * 4 * plots.DPI / 1.1
    assert rows.size and rows[-1] - rows[0] > 0.9 * spike_px
