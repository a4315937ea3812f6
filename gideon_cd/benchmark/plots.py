"""PNG figures drawn on matplotlib's Agg canvas (no display needed), each written atomically.

Figures are plain :class:`matplotlib.figure.Figure` objects on a
:class:`~matplotlib.backends.backend_agg.FigureCanvasAgg`: no pyplot state and no
backend switch, so a caller's own matplotlib setup (an interactive backend, open
figures) is left as it was.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gideon_cd.benchmark.results import ResultRow
from gideon_cd.data.storage import atomic_writer
from gideon_cd.decoding.modes import Mode

MODE_COLOURS = {Mode.FREE: "#d95f02", Mode.GRAMMAR: "#7570b3", Mode.STATE: "#1b9e77", None: "#666666"}


def _figure(width: float, height: float):
    """A figure with one axes on its own Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def _save(fig, path: Path) -> None:
    with atomic_writer(path, binary=True) as handle:
        fig.savefig(handle, format="png", dpi=120, bbox_inches="tight")


def plot_validity(solvers: list[dict[str, Any]], path: Path) -> None:
    """One bar per solver, coloured by decoding mode (grey: classical planners)."""
    fig, ax = _figure(max(4.0, 0.9 * len(solvers) + 1.5), 3.6)
    names = [s["solver"] for s in solvers]
    values = [s["validity_pct"] for s in solvers]
    bars = ax.bar(names, values, color=[MODE_COLOURS.get(s["mode"], "#666666") for s in solvers])
    for bar, s in zip(bars, solvers):
        ax.annotate(
            f"{s['validity_pct']:.0f}%\n{s['valid']}/{s['problems']}",
            (bar.get_x() + bar.get_width() / 2, bar.get_height()),
            ha="center",
            va="bottom",
            fontsize=8,
        )
    from matplotlib.patches import Patch

    modes = list(dict.fromkeys(s["mode"] for s in solvers))
    ax.legend(
        handles=[Patch(color=MODE_COLOURS.get(m, "#666666"), label=m or "planner") for m in modes],
        fontsize=8,
        loc="upper left",
    )
    ax.set_ylim(0, 125)
    ax.set_ylabel("valid plans (%)")
    ax.set_title("Validity per solver and mode")
    ax.tick_params(axis="x", labelrotation=30)
    _save(fig, path)


def plot_box(
    rows: list[ResultRow], solvers: list[str], field: str, title: str, path: Path, limit: float | None = None
) -> bool:
    """Box plot of one timing per solver, with the time limit dashed; False (no file) when nothing has a value."""
    data = {s: [getattr(r, field) for r in rows if r.solver == s and getattr(r, field) is not None] for s in solvers}
    data = {s: v for s, v in data.items() if v}
    if not data:
        return False
    fig, ax = _figure(max(4.0, 0.9 * len(data) + 1.5), 3.6)
    ax.boxplot(list(data.values()))
    if limit is not None:
        ax.axhline(limit, linestyle="--", color="#999999", linewidth=1, label=f"time limit {limit:g} s")
        ax.legend(fontsize=8)
    ax.set_xticks(range(1, len(data) + 1), list(data), rotation=30)
    ax.set_ylabel("seconds")
    ax.set_title(title)
    _save(fig, path)
    return True


def plot_checkpoints(curve: list[dict[str, Any]], path: Path) -> bool:
    """Validity against training step, one line per mode; False when there is no curve."""
    if not curve:
        return False
    fig, ax = _figure(5.5, 3.6)
    for mode in dict.fromkeys(p["mode"] for p in curve):
        points = sorted((p["train_step"], p["validity_pct"]) for p in curve if p["mode"] == mode)
        ax.plot(*zip(*points), marker="o", label=mode, color=MODE_COLOURS.get(mode))
    ax.set_xlabel("training step")
    ax.set_ylabel("valid plans (%)")
    ax.set_ylim(0, 105)
    ax.set_title("Validity against training steps")
    ax.legend()
    _save(fig, path)
    return True


_MODEL_LINE = {"linewidth": 4, "alpha": 0.6, "zorder": 2}
_BASELINE_LINE = {"linewidth": 1.2, "linestyle": "--", "zorder": 3}


def plot_validity_by_size(sizes: dict[str, dict[str, list[dict[str, Any]]]], path: Path) -> bool:
    """Validity (%) against problem size, a panel per domain and a line per solver (one colour a solver in
    every panel, one legend below them); False when there is one bucket only."""
    if not sizes or all(len(buckets) < 2 for buckets in sizes.values()):
        return False
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    columns = min(4, len(sizes))
    rows = -(-len(sizes) // columns)
    fig = Figure(figsize=(3.2 * columns + 0.6, 2.6 * rows + 0.8))
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, columns, squeeze=False, sharey=True)
    colours = _solver_colours(sizes)
    for ax, (domain, buckets) in zip(axes.flat, sizes.items()):
        labels = list(buckets)
        for i, first in enumerate(next(iter(buckets.values()))):
            values = [buckets[b][i]["validity_pct"] for b in labels]
            # a model's line wide and below, so that a baseline sharing its 100 % shows on it
            style = _MODEL_LINE if first.get("kind") == "model" else _BASELINE_LINE
            ax.plot(labels, values, marker="o", label=first["solver"], color=colours[first["solver"]], **style)
        ax.set_title(domain if len(sizes) > 1 else "Validity against problem size", fontsize="medium")
        ax.set_ylim(0, 105)
        ax.tick_params(labelsize="small")
    for ax in axes.flat[len(sizes) :]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel("valid plans (%)")
    for ax in axes[-1, :]:
        ax.set_xlabel("objects per problem")
    handles, names = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncols=min(4, len(names)), fontsize="small", frameon=False)
    fig.tight_layout(rect=(0, 0.06 + 0.02 * (len(names) // 4), 1, 1))
    _save(fig, path)
    return True


def _solver_colours(sizes: dict[str, dict[str, list[dict[str, Any]]]]) -> dict[str, str]:
    """One colour a solver: a model's by its mode, a planner's from a fixed cycle, in order of appearance."""
    cycle = ["#1f77b4", "#ff7f0e", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"]
    colours: dict[str, str] = {}
    for buckets in sizes.values():
        for entry in next(iter(buckets.values())):
            if entry["solver"] not in colours:
                mode = entry.get("mode")
                planner = cycle[len(colours) % len(cycle)]
                colours[entry["solver"]] = MODE_COLOURS[mode] if mode and mode in MODE_COLOURS else planner
    return colours


def draw_all(summary: dict[str, Any], rows: list[ResultRow], solvers: list[str], out: Path) -> list[str]:
    """Draw every figure that has data; returns the file names written."""
    written = []
    if solvers:
        plot_validity(summary["solvers"], out / "validity.png")
        written.append("validity.png")
    limit = summary["config"].get("time_limit")
    if plot_box(rows, solvers, "time_s", "Planning time per solver", out / "times.png", limit):
        written.append("times.png")
    if plot_box(rows, solvers, "first_action_s", "Time to first action per solver", out / "first_action.png", limit):
        written.append("first_action.png")
    if plot_checkpoints(summary["checkpoints"], out / "validity_vs_steps.png"):
        written.append("validity_vs_steps.png")
    if plot_validity_by_size(summary.get("sizes", {}), out / "validity_by_size.png"):
        written.append("validity_by_size.png")
    return written
