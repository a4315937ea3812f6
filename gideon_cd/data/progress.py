"""The one progress bar of the long-running commands (generate, solve, pipeline, bench): count, rate, ETA."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text


class RateColumn(ProgressColumn):
    """Items per second over rich's moving window."""

    def render(self, task) -> Text:
        speed = task.finished_speed or task.speed
        return Text("  -.--/s" if speed is None else f"{speed:6.2f}/s")


@contextlib.contextmanager
def progress_bar(enabled: bool = True, *, transient: bool = False) -> Iterator[Progress]:
    """A :class:`rich.progress.Progress` on stderr (silent when ``enabled`` is false); add tasks to it.

    ``transient`` clears the bars when done instead of leaving their last state on screen.
    """
    progress = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        RateColumn(),
        TextColumn("elapsed"),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        disable=not enabled,
        transient=transient,
        redirect_stdout=False,
        redirect_stderr=False,
        console=Console(file=sys.stderr),
    )
    with progress:
        yield progress
