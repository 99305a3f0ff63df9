"""Every figure softtrack writes (PNG, matplotlib's Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from .artifacts import atomic_target


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    """Save atomically: a temporary PNG in the same folder, then a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_target(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight")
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
    plt = _figure()
    fig, ax = plt.subplots(figsize=(6, 4))
    for method, values in errors.items():
        v = np.asarray(values, dtype=float)
        ok = np.isfinite(v) & (v > 0)
        ax.semilogy(np.asarray(orders)[ok], 100 * v[ok], marker="o", label=method)
    ax.set_xlabel("reduced order r")
    ax.set_ylabel("relative H2 error (%)")
    ax.set_title(f"H2 error of reduced models (‖G‖_H2 = {full_norm:.3g})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    path = _save(fig, path)
    plt.close(fig)
    return path


def plot_eps_series(path: Path, time: np.ndarray, eps_norm: np.ndarray, eta: float) -> Path:
    """‖ε_k‖ of every sampled trajectory over time, with the bound η marked (method.md §4).

    Parameters
    ----------
    time : (T',) float, s
    eps_norm : (T', k) float
    eta : float
    """
    plt = _figure()
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(time, eps_norm, lw=0.6, alpha=0.6)
    ax.axhline(eta, color="k", ls="--", label=f"η = {eta:.3g}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("‖ε_k‖")
    ax.set_title("unmatched modelling error over the sampled workspace")
    ax.legend()
    ax.grid(alpha=0.3)
    path = _save(fig, path)
    plt.close(fig)
    return path


def plot_workspace(path: Path, workspace) -> Path:
    """The reachable marker positions in the x–y plane (static and along trajectories), cm."""
    plt = _figure()
    fig, ax = plt.subplots(figsize=(5, 5))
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
    ax.set_title(f"{workspace.marker} workspace")
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    path = _save(fig, path)
    plt.close(fig)
    return path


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
    plt = _figure()
    fig, ax = plt.subplots(figsize=(7, 4.5))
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
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("singular values of G(e^{iωh})")
    ax.set_title("frequency response, full and reduced")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    path = _save(fig, path)
    plt.close(fig)
    return path


def plot_scenario(path: Path, result, baseline, wanted: np.ndarray, names, cable_names, limits) -> Path:
    """One scenario in the style of the paper's Fig. 7–9: wanted, reference-model and plant
    outputs per tracked axis (mm), the open-loop baseline dashed, and the cable tensions."""
    plt = _figure()
    axes_idx = [i for i, n in enumerate(names)]
    fig, axs = plt.subplots(len(axes_idx) + 1, 1, figsize=(7, 2.0 * (len(axes_idx) + 1)), sharex=True)
    t = result.t
    for ax, i in zip(axs, axes_idx):
        ax.plot(t[: len(wanted)], 1e3 * wanted[:, i], "k:", label="wanted")
        ax.plot(t, 1e3 * result.y_ref[:, i], color="C3", lw=1, label="reference model")
        ax.plot(t, 1e3 * result.y_t[:, i], color="C0", lw=1.4, label="closed loop")
        if baseline is not None:
            ax.plot(baseline.t, 1e3 * baseline.y_t[:, i], color="C2", ls="--", lw=1, label="open loop")
        ax.set_ylabel(f"{names[i]} (mm)")
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=7, ncol=4, loc="upper right")
    ax = axs[-1]
    tension = np.asarray(result.tension)
    for j in range(tension.shape[1]):
        ax.plot(t[: tension.shape[0]], tension[:, j], lw=1, label=cable_names[j])
    ax.axhline(float(np.max(limits.tension_max)), color="k", ls=":", lw=0.8)
    ax.axhline(float(np.min(limits.tension_min)), color="k", ls=":", lw=0.8)
    ax.set_ylabel("tension (N)")
    ax.set_xlabel("time (s)")
    ax.legend(fontsize=7, ncol=4)
    ax.grid(alpha=0.3)
    path = _save(fig, path)
    plt.close(fig)
    return path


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
    plt = _figure()
    items = [(k, float(v)) for k, v in levels.items() if v is not None and np.isfinite(v) and v > 0]
    fig, ax = plt.subplots(figsize=(7, 0.6 * len(items) + 1.4))
    labels = [k for k, _ in items]
    values = [v for _, v in items]
    colors = ["tab:green" if v < c else "tab:red" for v in values]
    ax.barh(range(len(items)), values, color=colors, alpha=0.8)
    ax.axvline(c, color="k", ls="--", label=f"workspace level c = {c:.3g}")
    for i, v in enumerate(values):
        ax.text(v, i, f"  {100 * v / c:.3g} % of c", va="center", fontsize=8)
    ax.set_yticks(range(len(items)), labels)
    ax.set_xscale("log")
    ax.set_xlabel("‖x_r‖² (reduced coordinates)")
    ax.set_title("invariant manifold (41) against the workspace")
    ax.invert_yaxis()
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3, axis="x")
    xmax = max(values + [c]) * 30
    ax.set_xlim(min(values + [c]) / 3, xmax)
    path = _save(fig, path)
    plt.close(fig)
    return path
