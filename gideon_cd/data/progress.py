"""Rich progress bars with count, rate and ETA, shared by the long-running commands."""

from __future__ import annotations

import contextlib
import sys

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
def pipeline_progress(enabled: bool = True):
    """A :class:`rich.progress.Progress` (on stderr), or a silent stand-in when ``enabled`` is false."""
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
        transient=False,
        redirect_stdout=False,
        redirect_stderr=False,
        console=Console(file=sys.stderr),
    )
    with progress:
        yield progress
