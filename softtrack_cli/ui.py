"""Terminal output: messages, tables and progress bars (rich), kept out of the core."""

from __future__ import annotations

import contextlib
import sys
import time
from typing import Callable, Iterator, Sequence

from rich import box
from rich.console import Console
from rich.markup import escape
from rich.cells import cell_len
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

_stderr = Console(stderr=True, highlight=False, soft_wrap=True)

ProgressCallback = Callable[[str, float], None]


def print_error(message: str) -> None:
    """Print an error message to standard error (no traceback)."""
    first, *rest = message.splitlines() or [""]
    _stderr.print(f"[bold red]error:[/] {escape(first)}", markup=True, highlight=False)
    for line in rest:
        _stderr.print(line, markup=False, highlight=False)


def _longest_word(texts: Sequence[str]) -> int:
    return max((cell_len(word) for text in texts for word in text.split()), default=0)


def _wide_table(title: str, columns: Sequence[str], rows: Sequence[Sequence[str]], widths: Sequence[int]) -> Table:
    table = Table(title=title, title_justify="left", show_edge=False)
    for col, width in zip(columns, widths):
        table.add_column(col, justify="right", overflow="fold", min_width=width)
    for row in rows:
        table.add_row(*row)
    return table


def _vertical_table(title: str, columns: Sequence[str], rows: Sequence[Sequence[str]]) -> Table:
    """One ``column  value`` line per cell, rows apart: as narrow as the longest name and value."""
    table = Table(title=title, title_justify="left", show_header=False, show_edge=False, box=box.SIMPLE)
    table.add_column(no_wrap=True, style="dim")
    table.add_column(justify="right", overflow="fold")
    for i, row in enumerate(rows):
        if i:
            table.add_section()
        for name, value in zip(columns, row):
            table.add_row(name or f"({columns.index(name) + 1})", value)
    return table


def fit_table(console: Console, title: str, columns: Sequence[str], rows: Sequence[Sequence[object]]) -> Table:
    """The table of ``rows`` as columns when every column can be as wide as its longest
    word within ``console.width``, else as a vertical list (no cell is ever cut).

    Parameters
    ----------
    console : rich.console.Console
        Whose width the table must fit.
    title : str
    columns : sequence of str
        Column names.
    rows : sequence of sequences
        Cells (printed with ``str``).
    """
    cells = [[str(x) for x in row] for row in rows]
    widths = [_longest_word([name] + [row[j] for row in cells if j < len(row)]) for j, name in enumerate(columns)]
    # each column: its longest word and one space either side; one rule between columns
    if sum(w + 2 for w in widths) + len(widths) - 1 <= console.width:
        return _wide_table(title, columns, cells, widths)
    return _vertical_table(title, columns, cells)


class Reporter:
    """What a stage tells the user: info lines, tables and progress, honouring --quiet/--verbose."""

    def __init__(self, quiet: bool = False, verbose: bool = False, *, file=None, error_file=None,
                 width: int | None = None, terminal: bool | None = None) -> None:
        """``file``, ``error_file``: where the lines and the warnings go (default: standard
        output and standard error); ``width``, ``terminal``: the console's, when writing to a
        buffer for another process to print (``softtrack run`` with parallel stages)."""
        self.quiet = quiet
        self.verbose = verbose
        self.console = Console(highlight=False, soft_wrap=True, file=file, width=width, force_terminal=terminal)
        self._errors = (_stderr if error_file is None else
                        Console(file=error_file, highlight=False, soft_wrap=True, width=width, force_terminal=terminal))

    def info(self, message: str) -> None:
        """A normal line (hidden by --quiet)."""
        if not self.quiet:
            self.console.print(message, markup=False)

    def detail(self, message: str) -> None:
        """A line shown with --verbose only."""
        if self.verbose and not self.quiet:
            self.console.print(message, markup=False, style="dim")

    def warn(self, message: str) -> None:
        """A warning (shown even with --quiet, on stderr)."""
        self._errors.print(f"[yellow]warning:[/] {escape(message)}", markup=True, highlight=False)

    def table(self, title: str, columns: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
        """A small table; never cut: a figure is never shortened.

        Cells wrap at spaces; when the columns cannot all be as wide as their longest word
        (a number is one word) within the console's width (80 in a CI log), each row is
        printed as a vertical list of ``column  value`` lines instead (:func:`fit_table`).
        """
        if self.quiet:
            return
        self.console.print(fit_table(self.console, title, columns, rows))

    @contextlib.contextmanager
    def status(self, text: str) -> Iterator[Callable[[str], None]]:
        """A one-line status (a terminal only, not with --quiet); yields ``update(text)``.
        Lines printed meanwhile appear above it."""
        if self.quiet or not self.console.is_terminal:
            yield lambda _text: None
            return
        with self.console.status(text) as line:
            yield line.update

    @contextlib.contextmanager
    def progress(self, description: str) -> Iterator[ProgressCallback]:
        """A progress bar; yields ``callback(message, fraction)`` for the core to call.

        The bar appears only when the work takes more than about a second and the output is a
        terminal; otherwise the callback is cheap and silent.
        """
        if self.quiet or not sys.stdout.isatty():
            start = time.perf_counter()

            def silent(message: str, fraction: float) -> None:
                return None

            yield silent
            if self.verbose:
                self.detail(f"{description}: {time.perf_counter() - start:.2f} s")
            return
        with Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            TextColumn("{task.percentage:>3.0f}%"),
            TimeElapsedColumn(),
            console=self.console,
            transient=True,
        ) as bar:
            task = bar.add_task(description, total=1.0)

            def update(message: str, fraction: float) -> None:
                bar.update(task, completed=max(0.0, min(1.0, fraction)), description=f"{description}: {message}")

            yield update
