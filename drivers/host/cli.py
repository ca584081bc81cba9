"""The conventions every command line of the project shares (``rig`` and ``virtual-hw``).

- One library: Typer, plain help text (``rich_markup_mode=None``), so a unit in square brackets
  ("Run length [s]") is shown as written and not taken for Rich markup; every option that takes
  a value names it with a metavar (``HZ``, ``S``, ``FILE``, ``ENDPOINT``...), never ``<str>``.
- ``--version``, ``-h``/``--help`` and shell completion (``--install-completion``,
  ``--show-completion``) on both commands.
- A bad value is a usage error: three lines (usage, a hint, the error) and exit status 2.
- When the output is not a terminal (a pipe, a file, a CI log) nothing is wrapped: help
  paragraphs and stderr messages keep whole lines, so ``grep`` finds a sentence. On a terminal,
  help wraps at its width (at most :data:`HELP_WIDTH` columns).
- Long work shows a progress bar with an ETA on stderr (:class:`ProgressBar`); when stderr is
  not a terminal it prints a plain line per stage and every :data:`PLAIN_INTERVAL_S` seconds.
- A reader that goes away (``rig run | head``, a closed ``less``) never stops the work: its
  stream then writes to ``/dev/null`` (:func:`survive_closed_pipes`), and the run still ends as
  it would, its files written.

The defaults both command lines must agree on live here too (:data:`DEFAULT_SEED`).
"""

from __future__ import annotations

import os
import sys
import time
from types import TracebackType
from typing import IO, Annotated, Any

import typer
from typer.core import TyperCommand

__all__ = [
    "DEFAULT_SEED",
    "HELP_WIDTH",
    "PLAIN_INTERVAL_S",
    "PlainCommand",
    "ProgressBar",
    "RigTyper",
    "context_settings",
    "format_duration",
    "is_terminal",
    "stderr_console",
    "survive_closed_pipes",
    "typer_app",
    "version_option",
    "version_text",
]

#: seed of a virtual rig when none is given, in ``virtual-hw`` and in ``rig`` (``[run] seed``)
DEFAULT_SEED = 1
#: help text on a terminal wraps at its width, at most this many columns
HELP_WIDTH = 120
#: not wrapped at all when not on a terminal (click needs a number)
UNWRAPPED = 100_000
#: a plain (not a terminal) progress display prints at least this often [s] while work goes on
PLAIN_INTERVAL_S = 10.0
#: ... and a new stage (description) at most this often [s]
PLAIN_MIN_GAP_S = 2.0
DISTRIBUTION = "compliant-rig"


def is_terminal(stream: IO[str] | None) -> bool:
    """True when ``stream`` is an interactive terminal (a pipe or file is not)."""
    try:
        return stream is not None and stream.isatty()
    except (AttributeError, ValueError):  # closed or replaced streams
        return False


def version_text(prog: str) -> str:
    """``"<prog> <version>"``, the version of the installed distribution (``pyproject.toml``)."""
    from importlib import metadata  # here: 0.2 s that --help and completion need not pay

    try:
        v = metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:  # run from a source tree that is not installed
        v = "unknown (not installed)"
    return f"{prog} {v} ({DISTRIBUTION})"


def out_dir_option(help: str) -> Any:
    """A command's ``--out DIR`` / ``-o DIR`` (an output directory, None when not given): use
    as ``out: out_dir_option("...") = None``."""
    from pathlib import Path

    return Annotated[Path | None, typer.Option("--out", "-o", metavar="DIR", help=help)]


def version_option(prog: str) -> Any:
    """The ``--version`` option of command ``prog`` (eager: prints :func:`version_text` and
    exits 0 before any other option is looked at); use as ``version: version_option(...) = False``
    in the app callback's parameters."""

    def show(value: bool) -> None:
        if value:
            typer.echo(version_text(prog))
            raise typer.Exit(0)

    return Annotated[
        bool,
        typer.Option(
            "--version",
            is_eager=True,
            expose_value=False,
            callback=show,
            help="Show the version and exit.",
        ),
    ]


def context_settings(**extra: Any) -> dict[str, Any]:
    """Click context settings of every command: ``-h`` as well as ``--help``; help wrapped at the
    terminal's width (at most :data:`HELP_WIDTH`), or not at all when stdout is not a terminal."""
    settings: dict[str, Any] = {"help_option_names": ["-h", "--help"]}
    if is_terminal(sys.stdout):
        settings["max_content_width"] = HELP_WIDTH
    else:
        settings["max_content_width"] = UNWRAPPED
        settings["terminal_width"] = UNWRAPPED
    settings.update(extra)
    return settings


class PlainCommand(TyperCommand):
    """A Typer command whose help names each argument by its metavar alone, as its options are
    (Typer 0.29 writes ``SCENARIO <str>`` even when the metavar says what the value is)."""

    def format_options(self, ctx: Any, formatter: Any) -> None:
        """The Arguments and Options sections of the help."""
        args: list[tuple[str, str]] = []
        opts: list[tuple[str, str]] = []
        for param in self.get_params(ctx):
            record = param.get_help_record(ctx)
            if record is None:
                continue
            if param.param_type_name == "argument":
                args.append((param.metavar or (param.name or "").upper(), record[1]))
            elif param.param_type_name == "option":
                opts.append(record)
        if args:
            with formatter.section("Arguments"):
                formatter.write_dl(args)
        if opts:
            with formatter.section("Options"):
                formatter.write_dl(opts)


class RigTyper(typer.Typer):
    """:class:`typer.Typer` whose commands are :class:`PlainCommand` unless told otherwise."""

    def command(self, *args: Any, cls: Any = None, **kwargs: Any) -> Any:
        """As :meth:`typer.Typer.command`, with ``cls`` defaulting to :class:`PlainCommand`."""
        return super().command(*args, cls=cls or PlainCommand, **kwargs)


def typer_app(name: str, help: str, **kwargs: Any) -> RigTyper:
    """A Typer application with the project's conventions (module docstring): plain help,
    completion, no pretty tracebacks, :func:`context_settings`, :class:`PlainCommand`."""
    options: dict[str, Any] = {
        "name": name,
        "help": help,
        "rich_markup_mode": None,
        "add_completion": True,
        "pretty_exceptions_enable": False,
        "context_settings": context_settings(),
    }
    options.update(kwargs)
    return RigTyper(**options)


def stderr_console(**kwargs: Any) -> Any:
    """A Rich console on stderr that does not wrap lines when stderr is not a terminal (a piped
    message stays one line; on a terminal Rich wraps at its width as usual)."""
    from rich.console import Console

    kwargs.setdefault("soft_wrap", not is_terminal(sys.stderr))
    return Console(stderr=True, **kwargs)


def format_duration(seconds: float | None) -> str:
    """``H:MM:SS`` of a duration [s] (``-:--:--`` when unknown), as Rich's time columns show it."""
    if seconds is None or seconds != seconds or seconds < 0:
        return "-:--:--"
    s = round(seconds)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class ProgressBar:
    """Progress of long work on stderr, with the time elapsed and an ETA.

    On a terminal: a Rich progress bar (description, bar, percentage or ``done/total``, elapsed,
    ETA). Otherwise (``console.is_terminal`` false: a pipe, a log file) plain lines, e.g.
    ``ch4: figure fig4_2.png (2/6): 42 % (elapsed 0:00:04, ETA 0:00:05)``: the first update, a
    new description (stage) once :data:`PLAIN_MIN_GAP_S` have passed since the last line, and
    every ``plain_interval_s`` seconds; then ``NAME: finished in H:MM:SS``. The plain ETA
    assumes the rest goes at the average rate so far. ``enabled=False`` shows nothing.

    ``total`` is in any unit of work (seconds of rig time, points, a fraction 1.0); ``count``
    shows ``done/total`` instead of a percentage (whole things: points of a study, runs).
    ``detail`` is extra text after the numbers (e.g. ``3 failed, 10 left``). ``done_before``: work
    done before this bar started (the points a resumed study already has), shown as done but
    not counted in the rate the ETA assumes.
    """

    def __init__(
        self,
        description: str,
        total: float | None = None,
        *,
        console: Any = None,
        count: bool = False,
        transient: bool = False,
        enabled: bool = True,
        plain_interval_s: float = PLAIN_INTERVAL_S,
        done_before: float = 0.0,
    ) -> None:
        self.console = console if console is not None else stderr_console()
        self.name = description
        self.description = description
        self.total = total
        self.completed = self._done_before = float(done_before)
        self.detail = ""
        self.count = count
        self.enabled = enabled
        self.transient = transient
        self.plain_interval_s = plain_interval_s
        self.live = enabled and bool(self.console.is_terminal)
        self._progress: Any = None
        self._task: Any = None
        self._t0 = time.monotonic()
        self._last_line_t = -float("inf")
        self._last_line_desc: str | None = None

    def __enter__(self) -> ProgressBar:
        self._t0 = time.monotonic()
        if self.live:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TaskProgressColumn,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn() if self.count else TaskProgressColumn(),
                TextColumn("{task.fields[detail]}"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=self.console,
                transient=self.transient,
            )
            self._progress.start()
            self._task = self._progress.add_task(
                self.description, total=self.total, completed=self.completed, detail=""
            )
        return self

    def update(
        self,
        completed: float | None = None,
        *,
        advance: float | None = None,
        total: float | None = None,
        description: str | None = None,
        detail: str | None = None,
    ) -> None:
        """Set (``completed``) or add to (``advance``) the work done; change the total, the
        description or the detail text."""
        if total is not None:
            self.total = total
        if completed is not None:
            self.completed = float(completed)
        if advance is not None:
            self.completed += float(advance)
        if description is not None:
            self.description = description
        if detail is not None:
            self.detail = detail
        if self._progress is not None:
            self._progress.update(
                self._task,
                completed=self.completed,
                total=self.total,
                description=self.description,
                detail=self.detail,
            )
        elif self.enabled:
            self._plain()

    def print(self, text: str) -> None:
        """A line of text above the bar (or among the plain lines)."""
        self.console.print(text, highlight=False, soft_wrap=not self.live)

    def eta_s(self) -> float | None:
        """Seconds left at the average rate of this bar's work so far (None before any)."""
        done_here = self.completed - self._done_before
        if not self.total or done_here <= 0:
            return None
        elapsed = time.monotonic() - self._t0
        return elapsed * max(0.0, self.total - self.completed) / done_here

    def line(self) -> str:
        """The plain progress line (see the class docstring)."""
        if self.total:
            if self.count:
                done = f"{self.completed:.0f}/{self.total:.0f}"
            else:
                done = f"{100.0 * min(1.0, self.completed / self.total):.0f} %"
        else:
            done = f"{self.completed:g}" if self.count else ""
        parts = [p for p in (done, self.detail) if p]
        elapsed = format_duration(time.monotonic() - self._t0)
        return (
            f"{self.description}: {', '.join(parts)} "
            f"(elapsed {elapsed}, ETA {format_duration(self.eta_s())})"
        )

    def _plain(self) -> None:
        now = time.monotonic()
        since = now - self._last_line_t
        new_stage = self.description != self._last_line_desc
        if since >= self.plain_interval_s or (new_stage and since >= PLAIN_MIN_GAP_S):
            self._last_line_t = now
            self._last_line_desc = self.description
            self.console.print(self.line(), highlight=False, markup=False, soft_wrap=True)

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._progress is not None:
            self._progress.stop()
        elif self.enabled and exc_type is None:
            elapsed = format_duration(time.monotonic() - self._t0)
            self.console.print(
                f"{self.name}: finished in {elapsed}", highlight=False, markup=False, soft_wrap=True
            )


class _PipeSafeStream:
    """A text stream (``sys.stdout``/``sys.stderr``) whose reader may go away: a write or flush
    that finds the pipe closed (``BrokenPipeError``) points the stream's descriptor at
    ``/dev/null`` and carries on, so what was being done (a run, its report) is not cut short
    by a print. Everything else is the wrapped stream's."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            self._reader_gone()
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._reader_gone()
            self._stream.flush()  # what was buffered now goes to /dev/null

    def _reader_gone(self) -> None:
        try:
            fd = self._stream.fileno()
            devnull = os.open(os.devnull, os.O_WRONLY)
        except (OSError, ValueError):
            return
        try:
            os.dup2(devnull, fd)
        finally:
            os.close(devnull)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def survive_closed_pipes() -> None:
    """Make ``sys.stdout`` and ``sys.stderr`` survive their reader going away (a closed pipe
    then reads as ``/dev/null``, :class:`_PipeSafeStream`); called by each command's entry
    point before anything is printed."""
    for name in ("stdout", "stderr"):
        stream = getattr(sys, name)
        if stream is not None and not isinstance(stream, _PipeSafeStream):
            setattr(sys, name, _PipeSafeStream(stream))
