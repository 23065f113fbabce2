"""The start-up helpers (perceive.runtime, permo_cli.common): no collections while models load, and none of the
whole heap at exit (issue 19: `permo perceive` start-up)."""

from __future__ import annotations

import gc
import subprocess
import sys
import textwrap

import pytest

from perceive.runtime import loading_models


def test_loading_models_pauses_collection_and_freezes_what_it_made():
    frozen = gc.get_freeze_count()
    try:
        assert gc.isenabled()
        with loading_models():
            assert not gc.isenabled()
            kept = [[i] for i in range(1000)]  # long-lived objects, as a loaded model's
        assert gc.isenabled()
        assert gc.get_freeze_count() >= frozen + len(kept)
    finally:
        gc.unfreeze()


def test_loading_models_restores_collection_after_an_error():
    try:
        with pytest.raises(RuntimeError), loading_models():
            raise RuntimeError("bad weights")
        assert gc.isenabled()
    finally:
        gc.unfreeze()


def test_loading_models_leaves_collection_off_when_it_was_off():
    gc.disable()
    try:
        with loading_models():
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()
        gc.unfreeze()


def _exit_collects(run_a_command: bool) -> bool:
    """Whether garbage in a reference cycle is collected at interpreter exit."""
    code = textwrap.dedent(f"""
        import argparse
        from permo_cli.common import run_command

        class Cycle:
            def __del__(self):
                print("collected", flush=True)

        if {run_a_command}:
            run_command("probe", lambda args: 0, argparse.Namespace(verbose=0, quiet=True))
        c = Cycle()
        c.me = c
        del c
        import gc
        gc.disable()  # only the collection at exit may find it
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    return "collected" in r.stdout


def test_a_command_skips_the_collection_at_exit():
    assert _exit_collects(run_a_command=False)  # plain Python walks the whole heap at exit
    assert not _exit_collects(run_a_command=True)


def test_a_closed_stdout_ends_the_command_quietly():
    """`permo scene info ... | head`: the reader goes away; the command stops with 141 (128 + SIGPIPE), no
    traceback."""
    code = textwrap.dedent("""
        import sys
        from permo_cli.common import run_command

        def chatty(_args):
            for i in range(100000):
                print("row", i)

        sys.exit(run_command("permo test", chatty, None))
    """)
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.readline()
    p.stdout.close()  # as `head -1` does
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 141
    assert "Traceback" not in err and "BrokenPipe" not in err
