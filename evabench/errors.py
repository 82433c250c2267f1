"""Errors a user can act on. The CLI prints them as one line each and exits 2."""

from __future__ import annotations

import reprlib
from pathlib import PurePath

#: Longest value an error message echoes before cutting it with an ellipsis.
ECHO_LIMIT = 60

_repr = reprlib.Repr()
_repr.maxstring = _repr.maxother = _repr.maxlong = ECHO_LIMIT
_repr.maxlevel = 2


def clip(value: object, limit: int = ECHO_LIMIT) -> str:
    """A value as it may appear in an error: one line, at most about `limit` characters.

    Strings, paths and exceptions are shown as text, other values by a bounded repr (a huge or deeply
    nested value is never expanded), control characters escaped; a longer text is
    cut and marked with an ellipsis and its length.
    """
    if isinstance(value, int) and value.bit_length() > 4 * limit:
        text = f"an integer of about {int(value.bit_length() * 0.30103) + 1} digits"
    else:
        text = str(value) if isinstance(value, str | BaseException | PurePath) else _repr.repr(value)
    if not text.isprintable():
        text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    if len(text) <= limit:
        return text
    return f"{text[: limit - 3]}... ({len(text)} characters)"


class UserError(Exception):
    """A mistake in the user's input: printed without a traceback."""

    exit_code = 2


class SpecError(UserError):
    """A document (spec, submission) that does not validate.

    Carries every problem found, each as 'file: field.path: message'.
    """

    def __init__(self, source: str, problems: list[tuple[str, str]]):
        self.source = source
        self.problems = problems
        super().__init__("\n".join(self.lines()))

    #: Problems listed before the rest are only counted (a list of 40,000 bad indices is not 40,000 lines).
    MAX_LINES = 20

    def lines(self) -> list[str]:
        shown = self.problems[: self.MAX_LINES]
        out = [f"{self.source}: {path}: {msg}" if path else f"{self.source}: {msg}" for path, msg in shown]
        if len(self.problems) > len(shown):
            out.append(f"{self.source}: and {len(self.problems) - len(shown)} more problems")
        return out
