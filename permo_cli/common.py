"""Argument groups and the error boundary shared by every command-line entry point.

Commands raise :class:`core.errors.InputError` for bad input; :func:`run_command` turns it into
one line on stderr and exit status 2, Ctrl-C into status 130 and SIGTERM into 143 (outputs are
written atomically and partial ones removed, so nothing half-written is left). Usage errors of the
parsers are one line too (:class:`ArgumentParser`).
"""

from __future__ import annotations

import argparse
import atexit
import gc
import os
import signal
import sys
from collections.abc import Callable

from core.errors import (
    EXIT_BAD_INPUT,
    EXIT_BROKEN_PIPE,
    EXIT_INTERRUPTED,
    EXIT_TERMINATED,
    InputError,
    Terminated,
)
from core.log import quiet_library_warnings, setup_logging


class ArgumentParser(argparse.ArgumentParser):
    """argparse with the project's error contract: a usage error is one line on stderr, exit 2
    (``prog: error: message``), not the usage block. Subparsers inherit the class."""

    def error(self, message: str):
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {' '.join(message.split())}\n")


def _raise_terminated(signum, frame):
    raise Terminated()


_freeze_registered = False


def _freeze_at_exit() -> None:
    """Skip the collection of everything at interpreter exit (0.3-0.5 CPU-s once torch is loaded): the
    operating system frees the memory anyway. Outputs are complete by then (atomic writes, closed
    files), and atexit handlers registered later (temporary folders, Ray, logging) still run first."""
    global _freeze_registered
    if not _freeze_registered:
        atexit.register(gc.freeze)
        _freeze_registered = True


def add_verbosity_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("output")
    g.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors; no progress bars")
    g.add_argument("-v", "--verbose", action="count", default=0, help="more detail (debug messages)")


def add_selection_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("frame selection")
    g.add_argument("--start", type=int, default=0, metavar="S", help="first frame index to use (default 0)")
    g.add_argument("--stride", type=int, default=1, metavar="K", help="use every K-th frame (default 1)")
    g.add_argument("--max-frames", type=int, default=None, metavar="N", help="stop after N frames")


def add_camera_args(p: argparse.ArgumentParser, intrinsics_help: str | None = None) -> None:
    g = p.add_argument_group("camera")
    g.add_argument("--intrinsics", metavar="FILE",
                   help=intrinsics_help or "KITTI calib (P2), or JSON/YAML with K (or fx, fy, cx, cy), optional dist, "
                                           "width, height")
    g.add_argument("--fov", type=float, metavar="DEG",
                   help="horizontal field of view in degrees, principal point at the centre")


INPUT_OPTIONS = ("input", "video", "image", "images", "inputs", "intrinsics", "weights", "labels", "edits", "init",
                 "data", "calib")
"""Argument names (argparse dests) that name files or folders a command reads."""
OUTPUT_OPTIONS = ("out", "viz", "kitti", "report", "preview", "frames_dir", "rerun")
"""Argument names that name files or folders a command writes (``--rerun save:PATH``: PATH)."""


def _named_paths(args: argparse.Namespace, names: tuple[str, ...]) -> list[tuple[str, str]]:
    pairs = []
    for name in names:
        values = getattr(args, name, None)
        for v in values if isinstance(values, list) else [values]:
            if name == "rerun" and isinstance(v, str):
                v = v[5:] if v.startswith("save:") else None
            if isinstance(v, str) and v and v != "-":
                pairs.append((_SHOWN.get(name, "--" + name.replace("_", "-")), v))
    return pairs


_SHOWN = {"input": "the input", "video": "the input video", "image": "the input image", "images": "the input",
          "inputs": "the input", "rerun": "--rerun save:"}
"""How a message names the positional arguments and --rerun."""


def check_no_output_is_an_input(args: argparse.Namespace) -> None:
    """Every command: no output may be one of its inputs or another output, compared by resolved path and
    by device and inode (:func:`core.fsio.check_inputs_outputs`), before any work (a report written over
    the weights file, a video over its source, would destroy the input)."""
    from core.fsio import check_inputs_outputs

    outputs = _named_paths(args, OUTPUT_OPTIONS)
    if outputs:
        check_inputs_outputs(_named_paths(args, INPUT_OPTIONS), outputs)


def run_command(prog: str, func: Callable[[argparse.Namespace], int | None], args: argparse.Namespace) -> int:
    """Run a command function behind the user-facing error boundary and return its exit status."""
    setup_logging(getattr(args, "verbose", 0), getattr(args, "quiet", False))
    quiet_library_warnings(getattr(args, "verbose", 0))
    _freeze_at_exit()
    try:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread: signals stay as they are
        previous = None
    try:
        check_no_output_is_an_input(args)
        rc = func(args)
        return 0 if rc is None else int(rc)
    except InputError as e:
        print(f"{prog}: error: {' '.join(str(e).split()) or type(e).__name__}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:
        # The reader of stdout went away (`permo scene info ... | head`): stop quietly, as a shell tool does;
        # stdout goes to /dev/null so the interpreter's final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    except KeyboardInterrupt as e:
        what = "terminated (SIGTERM)" if isinstance(e, Terminated) else "interrupted"
        print(f"{prog}: {what}; partial outputs were removed", file=sys.stderr)
        return EXIT_TERMINATED if isinstance(e, Terminated) else EXIT_INTERRUPTED
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
