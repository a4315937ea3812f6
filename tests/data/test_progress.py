"""The long commands' one progress bar: silent when off, on stderr (never stdout) when on."""

from __future__ import annotations

from types import SimpleNamespace

from gideon_cd.data.progress import RateColumn, progress_bar


def test_a_disabled_bar_prints_nothing(capsys):
    with progress_bar(False) as progress:
        task = progress.add_task("solve", total=3)
        progress.advance(task)
    assert capsys.readouterr() == ("", "")


def test_an_enabled_bar_writes_its_count_to_stderr_only(capsys):
    with progress_bar(True) as progress:
        task = progress.add_task("solve blocksworld", total=2)
        progress.advance(task, 2)
    out, err = capsys.readouterr()
    assert out == "" and "solve blocksworld" in err and "2/2" in err


def test_the_rate_reads_items_per_second_and_waits_for_a_measure():
    column = RateColumn()
    assert column.render(SimpleNamespace(finished_speed=None, speed=None)).plain == "  -.--/s"
    assert column.render(SimpleNamespace(finished_speed=None, speed=2.5)).plain == "  2.50/s"
    assert column.render(SimpleNamespace(finished_speed=12.0, speed=2.5)).plain == " 12.00/s"
