"""A tiny progress helper on `rich.progress` for anything that takes over a second.

It prints nothing when the output stream is not a terminal, when `enabled` is False, or when the
environment variable `RIG_NO_PROGRESS` is set (CI, pipes, tests), and then never imports rich.

    with Progress("automatic weights", total=3) as bar:
        bar.update(description="laplacian")
        ...
        bar.advance()

    for frame in track(frames, "exporting"):
        ...
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Iterator, Sized
from types import TracebackType
from typing import IO, Any, TypeVar

T = TypeVar("T")


def progress_enabled(enabled: bool = True, stream: IO[str] | None = None) -> bool:
    """True if a progress bar would be drawn: asked for, a terminal, and not disabled by env."""
    if not enabled or os.environ.get("RIG_NO_PROGRESS"):
        return False
    stream = sys.stderr if stream is None else stream
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed or replaced streams (pytest capture)
        return False


class Progress:
    """One progress task (a bar with a description); a no-op when not drawn.

    description  what is being done ("automatic weights")
    total        number of steps, or None for an indeterminate spinner
    enabled      False to never draw (for example `progress=False` of the caller)
    stream       where to draw (default sys.stderr)
    transient    remove the bar when done (default True: leaves the terminal clean)
    """

    def __init__(
        self,
        description: str,
        total: float | None = None,
        enabled: bool = True,
        stream: IO[str] | None = None,
        transient: bool = True,
    ) -> None:
        self.description = description
        self.total = total
        self.active = progress_enabled(enabled, stream)
        self._stream = sys.stderr if stream is None else stream
        self._transient = transient
        self._progress: Any = None
        self._task: Any = None

    def __enter__(self) -> Progress:
        if self.active:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                SpinnerColumn,
                TaskProgressColumn,
                TextColumn,
                TimeElapsedColumn,
            )
            from rich.progress import Progress as RichProgress

            self._progress = RichProgress(
                SpinnerColumn(),
                TextColumn("[progress.description]{task.description}"),
                BarColumn(),
                TaskProgressColumn(),
                TimeElapsedColumn(),
                console=Console(file=self._stream),
                transient=self._transient,
            )
            self._progress.start()
            self._task = self._progress.add_task(self.description, total=self.total)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None

    def advance(self, amount: float = 1.0) -> None:
        """Mark `amount` more steps done."""
        if self._progress is not None:
            self._progress.advance(self._task, amount)

    def update(
        self,
        completed: float | None = None,
        description: str | None = None,
        total: float | None = None,
    ) -> None:
        """Set the steps done, the text after the spinner (`description: ...`) or the total."""
        if self._progress is None:
            return
        kwargs: dict[str, Any] = {}
        if completed is not None:
            kwargs["completed"] = completed
        if total is not None:
            kwargs["total"] = total
        if description is not None:
            kwargs["description"] = f"{self.description}: {description}"
        self._progress.update(self._task, **kwargs)


def track(
    iterable: Iterable[T],
    description: str,
    total: float | None = None,
    enabled: bool = True,
    stream: IO[str] | None = None,
) -> Iterator[T]:
    """Iterate `iterable`, drawing a bar (total from len() when it has one) if drawn at all."""
    if not progress_enabled(enabled, stream):
        yield from iterable
        return
    if total is None and isinstance(iterable, Sized):
        total = len(iterable)
    with Progress(description, total=total, stream=stream) as bar:
        for item in iterable:
            yield item
            bar.advance()
