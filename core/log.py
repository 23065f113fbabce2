"""Logging and progress bars shared by every command.

One logger tree under ``permo``; ``--quiet`` keeps warnings and errors only and hides progress bars,
``-v`` adds debug messages. Progress bars go to stderr so stdout stays clean for ``--json`` output.
"""

from __future__ import annotations

import logging
import sys
import warnings
from collections.abc import Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")

_state = {"quiet": False}


def get_logger(name: str) -> logging.Logger:
    """Logger under the ``permo`` tree (pass ``__name__``)."""
    return logging.getLogger("permo." + name)


def setup_logging(verbose: int = 0, quiet: bool = False) -> None:
    """Configure the ``permo`` logger once per process (commands call this first)."""
    level = logging.WARNING if quiet else (logging.DEBUG if verbose > 0 else logging.INFO)
    root = logging.getLogger("permo")
    root.setLevel(level)
    root.propagate = False
    if not root.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(levelname).1s %(message)s"))
        root.addHandler(handler)
    for h in root.handlers:
        h.setLevel(level)
    _state["quiet"] = quiet


def progress(iterable: Iterable[T], total: int | None = None, desc: str = "", unit: str = "it") -> Iterator[T]:
    """Wrap a long loop in a progress bar on stderr (hidden with --quiet or when stderr is no tty)."""
    disable = _state["quiet"] or not sys.stderr.isatty()
    yield from tqdm(iterable, total=total, desc=desc, unit=unit, disable=disable, leave=False,
                    dynamic_ncols=True)


def quiet_library_warnings(verbose: int) -> None:
    """Hide Python warnings of libraries (torch UserWarnings and the like) on normal runs, so stderr
    holds only the command's own messages; ``-v`` or PYTHONWARNINGS shows them."""
    if not sys.warnoptions:
        warnings.simplefilter("ignore" if verbose <= 0 else "default")
