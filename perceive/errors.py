"""User-facing errors. Anything raised as :class:`InputError` ends a command with one line on stderr
and exit status 2; everything else is a bug and keeps its traceback."""

from __future__ import annotations


class InputError(Exception):
    """Bad input from the user: a missing or unreadable file, malformed content, an unusable path.

    The message is shown as is, so it names the problem and, where it can, what to do about it.
    """


EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130
