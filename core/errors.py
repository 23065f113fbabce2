"""User-facing errors. Anything raised as :class:`InputError` ends a command with one line on stderr
and exit status 2; everything else is a bug and keeps its traceback."""

from __future__ import annotations


class InputError(Exception):
    """Bad input from the user: a missing or unreadable file, malformed content, an unusable path.

    The message is shown as is, so it names the problem and, where it can, what to do about it.
    """


class Terminated(KeyboardInterrupt):
    """SIGTERM (what ``timeout``, ``kill`` and job schedulers send), raised like Ctrl-C so the same
    cleanup runs: every ``finally`` and ``except KeyboardInterrupt`` that removes partial outputs."""


EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143
EXIT_BROKEN_PIPE = 141
"""128 + SIGPIPE, what a shell reports for a command whose reader closed the pipe."""
