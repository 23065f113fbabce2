"""Process-level settings shared by the commands' jobs: garbage collection around model loading."""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def loading_models() -> Iterator[None]:
    """No garbage collection while a command imports torch and loads its models, then those objects
    frozen (``gc.freeze``). They are about a million long-lived objects that every full collection
    would walk again: during the imports (0.15 CPU-s of ``permo perceive``'s start-up), in the
    per-frame work and at exit."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        gc.freeze()
        if enabled:
            gc.enable()
