"""How every command talks to the terminal: one ``Error:`` line for a failure, quiet on a closed
pipe, a progress bar on a terminal, a stage's outcome as JSON."""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import os
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import Any, NoReturn, TypeVar

import click

from ..errors import OcclugraspError

__all__ = ["OneLineErrors", "echo_stage_json", "handle_errors", "progress"]

F = TypeVar("F", bound=Callable[..., Any])

INTERRUPTED = "Interrupted; nothing half-written was kept."


def _quiet_broken_pipe() -> NoReturn:
    """The reader of our output went away (``status | head -1``, ``--help | true``): it has what it
    wanted, so stop without a word and with success (a pipeline under ``set -o pipefail`` goes on).

    stdout is pointed at /dev/null so that Python's own flush at exit does not fail again.
    """
    with contextlib.suppress(OSError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    sys.exit(0)


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _usage_error(err: click.UsageError) -> str:
    """A click usage error as one line that names where to look for help (and, for an unknown
    command, the valid ones)."""
    where = err.ctx.command_path if err.ctx is not None else "occlugrasp"
    message = _one_line(err.format_message())
    group = err.ctx.command if err.ctx is not None else None
    if err.ctx is not None and isinstance(group, click.Group) and "No such command" in message:
        message = message.rstrip(".") + f"; valid: {', '.join(group.list_commands(err.ctx))}"
    return f"Error: {message} (see '{where} --help')"


class OneLineErrors(click.Group):
    """The command group, with click's usage errors as one ``Error:`` line (exit 2) like ours.

    click prints a usage block, a blank line and the error over four lines; the message itself
    already names the option and, for a choice, the valid values.
    """

    def main(
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        **extra: Any,
    ) -> Any:
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.UsageError as err:
            click.echo(_usage_error(err), err=True)
            sys.exit(err.exit_code)
        except click.ClickException as err:
            click.echo(f"Error: {_one_line(err.format_message())}", err=True)
            sys.exit(err.exit_code)
        except click.Abort:
            click.echo(INTERRUPTED, err=True)
            sys.exit(130)
        except BrokenPipeError:
            _quiet_broken_pipe()
        sys.exit(rv if isinstance(rv, int) else 0)

    # click turns a closed pipe into exit code 1 before main() sees it: the help and version text
    # (printed while the context is made) and a subcommand's help (printed in invoke) stop here first.
    def make_context(self, *args: Any, **kwargs: Any) -> click.Context:
        try:
            return super().make_context(*args, **kwargs)
        except BrokenPipeError:
            _quiet_broken_pipe()

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except BrokenPipeError:
            _quiet_broken_pipe()


class _WarningLines(logging.Handler):
    """Library warnings logged for the user (the cache's repairs) as ``warning: ...`` on stderr."""

    def emit(self, record: logging.LogRecord) -> None:
        click.echo(f"warning: {_one_line(record.getMessage())}", err=True)


def _print_library_warnings() -> None:
    log = logging.getLogger("occlugrasp_cli.cache")
    if not any(isinstance(h, _WarningLines) for h in log.handlers):
        log.addHandler(_WarningLines(logging.WARNING))
        log.propagate = False


def handle_errors(fn: F) -> F:
    """Run a command body; an OcclugraspError becomes ``Error: <message>`` and its exit code."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        _print_library_warnings()
        try:
            with warnings.catch_warnings():
                # numpy's floating-point warnings (NaN in a mean, a division by zero) are about
                # inputs the library checks and reports itself; printed, they precede the one line.
                warnings.simplefilter("ignore", RuntimeWarning)
                return fn(*args, **kwargs)
        except BrokenPipeError:
            _quiet_broken_pipe()
        except OcclugraspError as err:
            click.echo(f"Error: {_one_line(str(err))}", err=True)
            sys.exit(err.exit_code)
        except KeyboardInterrupt:
            click.echo(INTERRUPTED, err=True)
            sys.exit(130)
        except Exception as err:
            # occlugrasp's own fault, not the input's: say so in one line; OCCLUGRASP_DEBUG=1 shows where.
            if os.environ.get("OCCLUGRASP_DEBUG"):
                raise
            click.echo(
                f"Internal error: {type(err).__name__}: {_one_line(str(err))} "
                "(rerun with OCCLUGRASP_DEBUG=1 for the traceback, and please report it)",
                err=True,
            )
            sys.exit(1)

    return wrapper  # type: ignore[return-value]


@contextlib.contextmanager
def progress(label: str, quiet: bool) -> Iterator[Callable[[int, int], None]]:
    """A progress callback (done, total): a bar on a terminal, nothing otherwise."""
    if quiet or not sys.stderr.isatty():
        yield lambda done, total: None
        return
    bar: Any = None

    def tick(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = click.progressbar(length=total, label=label, file=sys.stderr)
            bar.__enter__()
        bar.update(done - bar.pos)

    try:
        yield tick
    finally:
        if bar is not None:
            bar.__exit__(None, None, None)


def echo_stage_json(out: Any) -> None:
    """A stage's outcome as JSON: where its artifacts are, whether they came from the cache, its document."""
    click.echo(json.dumps({"dir": str(out.dir), "cached": out.cached, **out.summary}, indent=2))
