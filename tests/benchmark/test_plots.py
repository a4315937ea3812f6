"""The benchmark's figures: each drawn when it has data, as a PNG with nothing else left in the folder.

That drawing leaves the caller's matplotlib backend and pyplot figures alone is checked in ``test_bench.py``.
"""

from __future__ import annotations

import pytest

from gideon_cd.benchmark.plots import draw_all, plot_box, plot_checkpoints, plot_validity_by_size
from gideon_cd.benchmark.results import ResultRow
from gideon_cd.benchmark.summary import summarize

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def rows(sizes=(3, 3), first_action=True) -> list[ResultRow]:
    made = []
    for i, size in enumerate(sizes):
        made.append(
            ResultRow(
                f"p{i}", "d", "m/state", "model", "solved", i % 2 == 0, 4, 1.0 + i, model="m", mode="state",
                size=size, first_action_s=0.1 if first_action else None,
            )
        )  # fmt: skip
        made.append(ResultRow(f"p{i}", "d", "builtin", "planner", "solved", True, 3, 0.2, size=size))
    return made


def draw(tmp_path, made, checkpoints=()):
    solvers = ["m/state", "builtin"]
    summary = summarize(made, solvers, {"time_limit": 10.0, "models": [], "modes": []})
    summary["checkpoints"] = list(checkpoints)
    return draw_all(summary, made, solvers, tmp_path)


def image(path):
    import matplotlib.image

    assert path.read_bytes()[:8] == PNG_MAGIC
    return matplotlib.image.imread(path)


def test_one_size_and_one_model_draw_the_three_basic_figures(tmp_path):
    written = draw(tmp_path, rows())
    assert written == ["validity.png", "times.png", "first_action.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(written)  # no temporary files left
    height, width, _ = image(tmp_path / "validity.png").shape
    assert height > 100 and width > 100


def test_sizes_and_a_training_curve_add_their_figures(tmp_path):
    curve = [
        {"model": "ck-1", "train_step": 1, "mode": "state", "validity_pct": 0.0},
        {"model": "ck-9", "train_step": 9, "mode": "state", "validity_pct": 50.0},
    ]
    written = draw(tmp_path, rows(sizes=(3, 30)), curve)
    assert written[-2:] == ["validity_vs_steps.png", "validity_by_size.png"]
    for name in written:
        image(tmp_path / name)


def test_a_timing_no_run_has_is_not_drawn(tmp_path):
    written = draw(tmp_path, [r for r in rows(first_action=False) if r.solver != "builtin"])
    assert "first_action.png" not in written and not (tmp_path / "first_action.png").exists()
    assert not plot_box([], ["x"], "time_s", "t", tmp_path / "none.png")
    assert not (tmp_path / "none.png").exists()


def test_no_solvers_draw_nothing(tmp_path):
    assert draw_all(summarize([], [], {"models": [], "modes": []}), [], [], tmp_path) == []
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("sizes", [{}, {"d": {"1-5": []}}, {"a": {"1-5": []}, "b": {"6-10": []}}])
def test_size_and_training_plots_need_two_points(tmp_path, sizes):
    assert not plot_validity_by_size(sizes, tmp_path / "s.png")
    assert not plot_checkpoints([], tmp_path / "c.png")
    assert list(tmp_path.iterdir()) == []
