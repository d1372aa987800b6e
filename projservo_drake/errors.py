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
