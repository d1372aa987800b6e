"""Exceptions that separate user errors from internal ones.

The CLI maps :class:`UserError` to exit code 2 with its one-line message, and
anything else to exit code 1.
"""


class UserError(Exception):
    """A mistake in what the user asked for (a scenario, a flag, a file)."""


class ScenarioError(UserError):
    """A scenario field is malformed, out of range, or cannot be satisfied.

    The message starts with the dotted name of the offending field.
    """


def drake_failure(code) -> str:
    """The useful part of a pydrake assertion's message (a failed DRAKE_DEMAND comes as a
    ``SystemExit`` whose code is "Failure at .../file.h:72 in F(): ..."): its first line, from
    the function on."""
    text = str(code).strip().splitlines()[0] if str(code).strip() else "no message"
    if text.startswith("Failure at ") and " in " in text:
        text = text.split(" in ", 1)[1]
    return text
