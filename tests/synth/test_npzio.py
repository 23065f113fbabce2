"""The hand-written deflate of NaN runs decodes to exactly the array, for every run-length remainder."""

from __future__ import annotations

import io
import zipfile
import zlib

import numpy as np

from synth.npzio import _npy, deflate_nan_runs, npz_bytes


def _runs_array(rng, n_words):
    a = rng.standard_normal(n_words).astype(np.float32)
    pos = 0
    while pos < n_words:
        # Run lengths around the 258-byte match size and its remainders (1 and 2 bytes need care).
        L = int(rng.choice([1, 5, 63, 64, 65, 129, 130, 131, 193, 194, 195, 1000, 20000]))
        if rng.random() < 0.6:
            a[pos:pos + L] = np.nan
        pos += L + int(rng.integers(0, 40))
    return a


def test_nan_run_deflate_round_trip():
    rng = np.random.default_rng(3)
    for trial in range(30):
        a = _runs_array(rng, int(rng.integers(1, 60000)))
        if trial == 0:
            a[:] = np.nan
        raw, off = _npy(a)
        assert zlib.decompress(deflate_nan_runs(raw, off), -15) == raw


def test_npz_with_nan_runs_loads_and_is_small():
    rng = np.random.default_rng(4)
    uv = np.full((375, 1242, 2), np.nan, np.float32)
    uv[150:260, 300:700] = rng.random((110, 400, 2))
    depth = rng.random((375, 1242)).astype(np.float32)
    b = npz_bytes({"uv": uv, "depth": depth}, stored=("depth",), nan_runs=("uv",))
    assert b == npz_bytes({"uv": uv, "depth": depth}, stored=("depth",), nan_runs=("uv",))
    with np.load(io.BytesIO(b)) as z:
        assert np.array_equal(z["uv"], uv, equal_nan=True) and np.array_equal(z["depth"], depth)
    with zipfile.ZipFile(io.BytesIO(b)) as zf:
        assert zf.testzip() is None
        info = zf.getinfo("uv.npy")
        # The NaN part (88% of the map) costs almost nothing; the finite part is stored.
        assert info.compress_type == zipfile.ZIP_DEFLATED and info.compress_size < 1.1 * 110 * 400 * 8
