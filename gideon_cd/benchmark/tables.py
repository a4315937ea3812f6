"""``summary.md``: the paper's tables in Markdown, from the content of ``summary.json``."""

from __future__ import annotations

from typing import Any

PLOTS = {
    "validity.png": "Validity per solver and mode",
    "times.png": "Planning time per solver",
    "first_action.png": "Time to first action per solver",
    "validity_vs_steps.png": "Validity against training steps",
    "validity_by_size.png": "Validity against problem size",
}


def _num(value: float | int | None, digits: int = 2) -> str:
    if value is None:
        return "–"
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines + [""]


def validity_table(solvers: list[dict[str, Any]]) -> list[str]:
    """Validity % with the steps (avg, min, max, median) of the valid plans."""
    rows = []
    for s in solvers:
        st = s["steps"]
        rows.append(
            [
                s["solver"],
                f"{s['valid']}/{s['problems']}",
                f"{s['validity_pct']:.1f}",
                _num(st["avg"], 1),
                _num(st["min"]),
                _num(st["max"]),
                _num(st["median"], 1),
                _num(s["steps_vs_reference"]["avg"], 2),
            ]
        )
    header = ["solver", "valid", "valid %", "steps avg", "steps min", "steps max", "steps median", "steps / reference"]
    return _table(header, rows)


def time_table(solvers: list[dict[str, Any]], key: str) -> list[str]:
    """avg, min, max, median and std of one timing (seconds) per solver."""
    rows = []
    for s in solvers:
        t = s[key]
        rows.append([s["solver"], str(t["n"]), *(_num(t[k], 3) for k in ("avg", "min", "max", "median", "std"))])
    return _table(["solver", "n", "avg", "min", "max", "median", "std"], rows)


def outcome_table(solvers: list[dict[str, Any]]) -> list[str]:
    """How each solver's runs ended (its own statuses), with the runs it claimed but we rejected."""
    statuses = sorted({k for s in solvers for k in s["statuses"]})
    rows = [
        [s["solver"], *(str(s["statuses"].get(k, 0)) for k in statuses), str(s["claimed_but_invalid"])] for s in solvers
    ]
    return _table(["solver", *statuses, "solved but invalid"], rows)


def _section(solvers: list[dict[str, Any]], level: str) -> list[str]:
    lines = [f"{level} Validity", ""]
    lines += [
        "Valid plans over all problems; steps are those of the valid plans, and their average ratio to the "
        "length of the split's own plan for the same problem.",
        "",
    ]
    lines += validity_table(solvers)
    lines += [f"{level} Planning time (s)", "", "Wall time of every run, failures included.", ""]
    lines += time_table(solvers, "time_s")
    lines += [f"{level} Time to first action (s)", "", "For a classical planner, its whole run.", ""]
    lines += time_table(solvers, "first_action_s")
    counted = [s for s in solvers if s.get("nodes", {}).get("n")]
    if counted:
        lines += [f"{level} States expanded (valid plans)", ""]
        lines += ["Search mode's nodes, and the classical planners' own counts where they report one.", ""]
        lines += time_table(counted, "nodes")
    lines += [f"{level} Outcomes", ""]
    lines += outcome_table(solvers)
    return lines


def size_table(buckets: dict[str, list[dict[str, Any]]]) -> list[str]:
    """Valid/problems of each solver (rows) in each size bucket (columns), with the median valid plan length."""
    names = [s["solver"] for s in next(iter(buckets.values()))]
    rows = []
    for i, name in enumerate(names):
        cells = []
        for solvers in buckets.values():
            s = solvers[i]
            median = s["steps"]["median"]
            cells.append(f"{s['valid']}/{s['problems']}" + (f" ({_num(median, 1)})" if median is not None else ""))
        rows.append([name, *cells])
    return _table(["solver", *(f"{b} objects" for b in buckets)], rows)


def _size_section(sizes: dict[str, dict[str, list[dict[str, Any]]]]) -> list[str]:
    lines = ["## Validity by problem size", ""]
    lines += [
        "Valid plans over the problems of each size (objects, constants not counted); median valid plan "
        "length in brackets.",
        "",
    ]
    for domain, buckets in sizes.items():
        if len(sizes) > 1:
            lines += [f"### `{domain}`", ""]
        lines += size_table(buckets)
    return lines


def render_markdown(summary: dict[str, Any], plots: list[str]) -> str:
    """The whole ``summary.md``."""
    config = summary["config"]
    lines = [f"# Benchmark: {config['data_name']}", ""]
    models = ", ".join(f"`{m['label']}`" for m in config["models"]) or "none"
    lines += [
        f"- problems: {config['problems']} ({', '.join(config['domains'])})",
        f"- time limit: {config['time_limit']:g} s per problem and solver; max steps {config['max_steps']}, "
        f"temperature {config['temperature']:g}",
        f"- models: {models}; modes: {', '.join(config['modes']) or 'none'}; "
        f"baselines: {', '.join(config['baselines']) or 'none'}",
        f"- VAL: {config['val'] or 'not found on PATH (our validator only)'}",
    ]
    if config.get("command"):
        lines.append(f"- command: `{config['command']}`")
    lines.append("")
    lines += _section(summary["solvers"], "##")
    if summary.get("sizes"):
        lines += _size_section(summary["sizes"])
    if len(summary["domains"]) > 1:
        for domain, solvers in summary["domains"].items():
            lines += [f"## Domain `{domain}`", ""]
            lines += _section(solvers, "###")
    val = summary["val"]
    if val["used"]:
        lines += ["## Agreement with VAL", ""]
        lines.append(f"VAL gave a verdict on {val['compared']} plans and agreed with ours on {val['agree']}.")
        lines.append("")
        if val["disagreements"]:
            lines += _table(
                ["problem", "solver", "ours", "VAL", "VAL says"],
                [
                    [d["problem_id"], d["solver"], str(d["ours"]), str(d["val"]), d["val_message"] or ""]
                    for d in val["disagreements"]
                ],
            )
    if summary["checkpoints"]:
        modes = list(dict.fromkeys(p["mode"] for p in summary["checkpoints"]))
        points = {(p["model"], p["mode"]): p for p in summary["checkpoints"]}
        models_in_order = list(dict.fromkeys((p["model"], p["train_step"]) for p in summary["checkpoints"]))
        lines += ["## Validity against training steps", ""]
        lines += _table(
            ["model", "step", *(f"{m} valid %" for m in modes)],
            [
                [model, str(step), *(_num(points.get((model, m), {}).get("validity_pct"), 1) for m in modes)]
                for model, step in models_in_order
            ],
        )
    if plots:
        lines += ["## Figures", ""]
        lines += [f"![{PLOTS.get(p, p)}]({p})" for p in plots]
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"
