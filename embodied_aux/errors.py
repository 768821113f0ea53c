"""User-facing errors: the CLI prints these as one line and exits non-zero, no traceback."""
from __future__ import annotations


class UserError(Exception):
    """A mistake in the user's input (an option, a file, a field): reported in one line.

    The message names the file, field or option and what was expected.
    """


class DataError(UserError, ValueError):
    """A shard or sample does not match the trajectory format; the message names shard and key."""


class OptionError(UserError, ValueError):
    """An option has a bad value; the message names the option and quotes the value."""
