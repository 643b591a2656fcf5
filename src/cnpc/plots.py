"""Figures of a run; the only module that imports matplotlib.

Each function draws on ``ax`` (or a new figure when ``ax`` is None) and returns
the axes, so figures can be composed in notebooks.  `plot_run` draws the
standard set that ``cnpc run`` writes to ``plots/``:

- ``path.png``: the path against the reference, with the robot's footprint
  every few samples and the obstacles;
- ``errors.png``: x, y and θ errors over time (θ wrapped);
- ``torques.png``: wheel torques with the ±max_torque limits;
- ``speeds.png``: wheel speeds, linear and angular speed.

`plot_sweep`, `plot_distributions` and `plot_batch_paths` draw the figures of ``cnpc sweep`` and
``cnpc batch``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from cnpc.geometry import footprint
from cnpc.metrics import world_errors

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from cnpc.cognition.planner import PlanResult
    from cnpc.geometry import Obstacle
    from cnpc.hardware.boebot import ServoTable
    from cnpc.identify import TrainingReport
    from cnpc.record import Record


def _figure(figsize: tuple[float, float]) -> Figure:
    """A bare Figure (not pyplot: no global state, no backend to choose, works headless) with fixed margins.

    The margins are in inches, room for the tick labels, an axis label and a title.  Matplotlib's
    constrained layout would find them itself, but by drawing every text of the figure once more before
    the real draw: measured, it doubled the time ``cnpc run`` spends writing its plots (2.1 s against
    0.9 s for the five figures of a predictive run).
    """
    width, height = figsize
    fig = Figure(figsize=figsize)
    fig.subplots_adjust(left=0.8 / width, right=1 - 0.15 / width, bottom=0.55 / height, top=1 - 0.35 / height,
                        hspace=0.12)  # fmt: skip
    return fig


def save(fig: Figure, path: str | Path) -> None:
    """Write ``fig`` to ``path`` as a PNG at 110 dpi: every figure cnpc writes goes through here.

    zlib's fastest level (1) instead of Pillow's default (6): `plot_run` of a predictive run's five figures
    took 0.78 s against 0.82 s, for 15 % more bytes (docs/architecture.md, *Start-up*).
    """
    fig.savefig(path, dpi=110, format="png", pil_kwargs={"compress_level": 1})


def _axes(ax: Axes | None, figsize: tuple[float, float] = (6.0, 4.0)) -> Axes:
    return _figure(figsize).subplots() if ax is None else ax


def plot_plan(plan: PlanResult, obstacles: tuple[Obstacle, ...], ax: Axes | None = None) -> Axes:
    """What the cognitive layer did (Figs. 6.8, 6.13, 6.18): the desired path, the real and grown
    obstacles, and the re-planned path with its detours' start and end points (x–y plane, m)."""
    ax = _axes(ax, (6.0, 6.0))
    for obstacle in obstacles:
        ax.add_patch(Polygon(obstacle.vertices, closed=True, color="tab:red", alpha=0.4, label=None))
    for grown in plan.grown:
        ax.add_patch(Polygon(grown.vertices, closed=True, fill=False, edgecolor="tab:red", linestyle="--"))
    ax.plot(plan.original.pose[:, 0], plan.original.pose[:, 1], ":", color="tab:gray", label="desired path")
    ax.plot(
        plan.reference.pose[:, 0], plan.reference.pose[:, 1], "--", color="black", label=f"re-planned ({plan.method})"
    )
    for d in plan.detours:
        ax.plot(*zip(d.start_point, d.end_point, strict=True), "s", color="tab:orange", markersize=5)
    plural = "s" if len(plan.detours) != 1 else ""
    return _plane(ax, f"{plan.original.name}: plan ({len(plan.detours)} detour{plural})")


def _plane(ax: Axes, title: str) -> Axes:
    """Finish an x–y plot: equal axes in metres, grid, legend."""
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return ax


def plot_path(result: Record, ax: Axes | None = None, footprints: int = 12) -> Axes:
    """The robot's path against the reference, footprints and obstacles (x–y plane, m).

    After re-planning, the desired path, the grown obstacles and the detours
    are drawn under it (`plot_plan`).
    """
    ax = _axes(ax, (6.0, 6.0))
    ref = result.reference
    if result.plan is not None:
        plot_plan(result.plan, result.obstacles, ax)
    else:
        for obstacle in result.obstacles:
            ax.add_patch(Polygon(obstacle.vertices, closed=True, color="tab:red", alpha=0.4, label=None))
        ax.plot(ref.pose[:, 0], ref.pose[:, 1], "--", color="tab:gray", label="reference")
    ax.plot(result.pose[:, 0], result.pose[:, 1], color="tab:blue", label=f"robot ({result.controller})")
    every = max(1, result.pose.shape[0] // max(footprints, 1))
    for q in result.pose[::every]:
        fp = footprint(q, result.robot.length, result.robot.width)
        ax.add_patch(Polygon(fp, closed=True, fill=False, edgecolor="tab:blue", alpha=0.5, linewidth=0.8))
    ax.plot(*result.pose[0, :2], "o", color="tab:green", label="start")
    return _plane(ax, f"{ref.name}: path")


def plot_errors(result: Record, ax: Axes | None = None) -> Axes:
    """World-frame errors x_r − x, y_r − y (m) and wrapped θ_r − θ (rad) against time."""
    ax = _axes(ax)
    e = world_errors(result.reference.pose, result.pose)
    for i, label in enumerate(("x error (m)", "y error (m)", "θ error (rad)")):
        ax.plot(result.t, e[:, i], label=label)
    ax.axhline(0.0, color="black", linewidth=0.5)
    ax.set_xlabel("t (s)")
    ax.set_title(f"{result.reference.name}: tracking errors")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return ax


def plot_torques(result: Record, ax: Axes | None = None) -> Axes:
    """Wheel torques τ_R, τ_L (N m) as held over each sample, with the limits."""
    ax = _axes(ax)
    ax.step(result.t, result.torques[:, 0], where="post", label="τ_R (right)")
    ax.step(result.t, result.torques[:, 1], where="post", label="τ_L (left)")
    limit = result.robot.max_torque
    for sign in (1, -1):
        ax.axhline(sign * limit, color="tab:red", linestyle=":", linewidth=1)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("torque (N m)")
    ax.set_title(f"{result.reference.name}: wheel torques")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return ax


def plot_speeds(result: Record, axes: tuple[Axes, Axes] | None = None) -> tuple[Axes, Axes]:
    """Wheel and linear speeds (m/s) on one axes, angular speed (rad/s) on the other."""
    if axes is None:
        axes = _figure((6.0, 5.0)).subplots(2, 1, sharex=True)
    top, bottom = axes
    wheels = result.wheel_speeds
    top.plot(result.t, wheels[:, 0], label="v_R (right wheel)")
    top.plot(result.t, wheels[:, 1], label="v_L (left wheel)")
    top.plot(result.t, result.speeds[:, 0], label="v (linear)", color="black", linewidth=1)
    top.plot(result.t, result.reference.v, "--", color="tab:gray", label="v_r")
    if result.robot.limit_wheel_speed:
        for sign in (1, -1):
            top.axhline(sign * result.robot.max_speed, color="tab:red", linestyle=":", linewidth=1,
                        label="servo limit" if sign > 0 else None)  # fmt: skip
    if result.info.wheel_limit is not None:  # a predictive controller's own bound, w_max
        for sign in (1, -1):
            top.axhline(sign * float(result.info.wheel_limit[0]), color="tab:orange", linestyle="-.",
                        linewidth=1, label="w_max (controller)" if sign > 0 else None)  # fmt: skip
    top.set_ylabel("speed (m/s)")
    top.set_title(f"{result.reference.name}: speeds")
    top.grid(True, alpha=0.3)
    top.legend(fontsize="small")
    bottom.plot(result.t, result.speeds[:, 1], label="ω (angular)")
    bottom.plot(result.t, result.reference.w, "--", color="tab:gray", label="w_r")
    bottom.set_xlabel("t (s)")
    bottom.set_ylabel("angular speed (rad/s)")
    bottom.grid(True, alpha=0.3)
    bottom.legend(fontsize="small")
    return top, bottom


def plot_servo_table(table: ServoTable, ax: Axes | None = None, title: str = "PULSOUT duration arguments") -> Axes:
    """Duration arguments of the right and left servos per sample (Figs. 7.9, 7.13, 7.21)."""
    ax = _axes(ax)
    ax.step(table.t, table.duration[:, 0], where="post", label="right (P12)")
    ax.step(table.t, table.duration[:, 1], where="post", label="left (P13)")
    for level, text in ((650, "1.3 ms"), (750, "1.5 ms: stop"), (850, "1.7 ms")):
        ax.axhline(level, color="tab:gray", linestyle=":", linewidth=1)
        ax.annotate(text, (table.t[0], level), fontsize="x-small", color="tab:gray", va="bottom")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("duration argument (2 µs units)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return ax


def plot_learning_curves(report: TrainingReport, ax: Axes | None = None) -> Axes:
    """MSE (4.10) per epoch of the series-parallel and parallel stages (Fig. 4.10).

    Epochs whose error was not finite or beyond 1e100 (undone by the parallel
    stage's backtracking) are left out of the drawing.
    """
    ax = _axes(ax)
    series = report.series_curve
    epochs = np.arange(1, series.size + 1)
    shown = np.isfinite(series) & (series > 0) & (series < 1e100)
    ax.semilogy(epochs[shown], series[shown], label="series-parallel (one step)")
    if report.parallel_curve.size:
        par = np.arange(series.size + 1, series.size + report.parallel_curve.size + 1)
        shown = np.isfinite(report.parallel_curve) & (report.parallel_curve > 0) & (report.parallel_curve < 1e100)
        ax.semilogy(par[shown], report.parallel_curve[shown], label="parallel (free-run windows)")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (4.10), m² + rad²")
    ax.set_title("identifier: learning curves")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    return ax


def plot_identifier(
    true_next: np.ndarray, one_step: np.ndarray, windows: np.ndarray, sample_time: float, title: str
) -> Figure:
    """The identifier against the plant (Figs. 4.9, 4.11, 4.13): x, y, θ over time.

    ``true_next`` (K, 3) are the plant's poses q(k+1); ``one_step`` the
    series-parallel predictions; ``windows`` (S, N, 3) the N-step free runs, of
    which each window's last pose is drawn at its own time.
    """
    fig = Figure(figsize=(7.0, 7.0), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    t = (np.arange(true_next.shape[0]) + 1) * sample_time
    n = windows.shape[1]
    t_n = (np.arange(windows.shape[0]) + n) * sample_time
    for i, (ax, label) in enumerate(zip(axes, ("x (m)", "y (m)", "θ (rad)"), strict=True)):
        ax.plot(t, true_next[:, i], color="black", linewidth=1.2, label="plant")
        ax.plot(t, one_step[:, i], "--", color="tab:blue", linewidth=1, label="identifier, one step")
        ax.plot(t_n, windows[:, -1, i], ":", color="tab:orange", linewidth=1.2, label=f"identifier, {n} steps")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].set_title(title)
    axes[0].legend(fontsize="small", loc="best")
    axes[-1].set_xlabel("t (s)")
    return fig


def plot_tuning(result: Record, axes: tuple[Axes, Axes] | None = None) -> tuple[Axes, Axes]:
    """A predictive run's tuned parameters against time (top) and its cost before and after each sample's solve.

    The PID's nine gains (Figs. 5.23–5.24), the inverse-dynamics gains k* + Δk (Fig. 5.31), or the neural
    methodology's feedback torques τ_fb = τ − τ_ref, what it tunes (Fig. 5.6's control action less the
    feedforward's).
    """
    if axes is None:
        axes = _figure((6.0, 5.0)).subplots(2, 1, sharex=True)
    top, bottom = axes
    info = result.info
    for key, gains in info.tuned.items():
        top.plot(result.t, gains, label=key)
    if info.lyapunov is not None:
        top.plot(result.t, info.lyapunov, "--", color="black", label="V (5.217)")
    if not info.tuned and info.tau_ref_right is not None:
        for i, (wheel, tau_ref) in enumerate((("right", info.tau_ref_right), ("left", info.tau_ref_left))):
            top.plot(result.t, result.torques[:, i] - tau_ref, label=f"τ_fb {wheel} (N m)")
    top.set_title(f"{result.reference.name}: tuned parameters ({result.controller})")
    top.grid(True, alpha=0.3)
    if top.lines:
        top.legend(fontsize="x-small", ncol=3)
    bottom.semilogy(result.t, np.maximum(info.cost_start, 1e-12), label="J at the warm start")
    bottom.semilogy(result.t, np.maximum(info.cost, 1e-12), label="J after the solve")
    bottom.set_xlabel("t (s)")
    bottom.set_ylabel("cost")
    bottom.grid(True, alpha=0.3)
    bottom.legend(fontsize="small")
    return top, bottom


def plot_run(result: Record, directory: str | Path | None = None) -> dict[str, Figure]:
    """The standard figures of a run, by name; saved as ``<name>.png`` in ``directory`` if given.

    A predictive run adds ``tuning`` (`plot_tuning`).
    """
    figures = {
        "path": plot_path(result).figure,
        "errors": plot_errors(result).figure,
        "torques": plot_torques(result).figure,
        "speeds": plot_speeds(result)[0].figure,
    }
    if result.info.cost is not None and result.info.cost_start is not None:
        figures["tuning"] = plot_tuning(result)[0].figure
    if directory is not None:
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        for name, fig in figures.items():
            save(fig, out / f"{name}.png")
    return figures


def plot_sweep(x_label: str, series: dict[str, tuple[list[float], list[float], list[float]]], path: Path) -> Figure:
    """A sweep (Figs. 5.8, 5.11): position MSE and step time against the first key, one line a series.

    ``series`` maps a label to ``(x, position MSE, step ms)``; failed runs are left out.  Saved to ``path``.
    """
    fig = Figure(figsize=(9.0, 3.6))
    mse_ax, time_ax = fig.subplots(1, 2)
    for label, (x, mse, ms) in series.items():
        mse_ax.plot(x, mse, marker="o", label=label)
        time_ax.plot(x, ms, marker="o", label=label)
    mse_ax.set(xlabel=x_label, ylabel="MSE x + y (m²)", yscale="log", title="tracking")
    time_ax.set(xlabel=x_label, ylabel="step time, median (ms)", title="computation")
    if len(series) > 1:
        mse_ax.legend(fontsize=7)
    fig.tight_layout()
    save(fig, path)
    return fig


def _bins(v: np.ndarray, log: bool) -> np.ndarray:
    """30 bin edges over the finite ``v`` (geometric for a log scale), or one bin round a figure that is one
    value to within rounding: a batch's peak wheel speed under the limit is the limit in every run, give or
    take an ulp, and NumPy cannot cut 30 finite bins from a range of 10⁻¹⁷."""
    low, high = float(v.min()), float(v.max())
    if high - low <= 1e-9 * max(abs(low), abs(high)):
        if log:
            return np.array([low / 1.001, high * 1.001])
        pad = 1e-3 * max(abs(low), abs(high)) or 0.5
        return np.array([low - pad, high + pad])
    return np.geomspace(low, high, 31) if log else np.linspace(low, high, 31)


def plot_distributions(figures: dict[str, tuple[np.ndarray, bool]], title: str, path: Path) -> Figure:
    """A batch's figures, one histogram each (``name → (values, log scale)``; non-finite values left out).

    Saved to ``path``.
    """
    fig = _figure((9.0, 6.0))
    fig.subplots_adjust(top=1 - 0.5 / 6.0, wspace=0.22, hspace=0.42)  # room for the title and each axis label
    axes = fig.subplots(2, math.ceil(len(figures) / 2)).ravel()
    for ax, (name, (values, log)) in zip(axes, figures.items(), strict=False):
        v = np.asarray(values, dtype=float)
        v = v[np.isfinite(v) & (v > 0 if log else True)]
        if v.size:
            ax.hist(v, bins=_bins(v, log), color="tab:blue", alpha=0.8)
            for q, style in ((50, "-"), (5, ":"), (95, ":")):
                ax.axvline(np.percentile(v, q), color="black", linestyle=style, linewidth=0.8)
        ax.set(xlabel=name, ylabel="runs", xscale="log" if log and v.size else "linear")
        ax.grid(True, alpha=0.3)
    for ax in axes[len(figures) :]:
        ax.set_visible(False)
    fig.suptitle(f"{title}: median (solid), p5 and p95 (dotted)")
    save(fig, path)
    return fig


def plot_batch_paths(
    reference: np.ndarray, paths: dict[str, np.ndarray], obstacles: tuple[Obstacle, ...], title: str, path: Path
) -> Figure:
    """A batch's chosen runs (``label → (K, 2)`` positions, m) against the reference path.  Saved to ``path``."""
    ax = _axes(None, (6.0, 6.0))
    for obstacle in obstacles:
        ax.add_patch(Polygon(obstacle.vertices, closed=True, color="tab:red", alpha=0.4, label=None))
    ax.plot(reference[:, 0], reference[:, 1], "--", color="tab:gray", label="reference")
    for label, xy in paths.items():
        ax.plot(xy[:, 0], xy[:, 1], label=label)
        ax.plot(*xy[0], "o", color=ax.lines[-1].get_color())
    _plane(ax, title)
    save(ax.figure, path)
    return ax.figure
