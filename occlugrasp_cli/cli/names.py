"""Library errors name the library's parameters (``seed must be ...``); the command line says the
option the user typed (``--seed must be ...``)."""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator

from ..errors import OcclugraspError

__all__ = ["flags_named", "renamed"]


def renamed(message: str, flags: dict[str, str]) -> str:
    """``message`` with a leading parameter name, and a "lower <parameter>" hint, as its option.

    Only those two places: a parameter's name elsewhere in a message may be an ordinary word.
    """
    for param, flag in flags.items():
        if re.match(rf"{re.escape(param)}[ :]", message):
            message = flag + message[len(param) :]
        message = re.sub(rf"\blower {re.escape(param)}\b", f"lower {flag}", message)
    return message


@contextlib.contextmanager
def flags_named(**flags: str) -> Iterator[None]:
    """Errors raised inside name the options ``flags`` maps the parameters to
    (``flags_named(seed="--seed")``); the error keeps its type and exit code."""
    try:
        yield
    except OcclugraspError as err:
        err.args = (renamed(str(err), flags), *err.args[1:])
        raise
