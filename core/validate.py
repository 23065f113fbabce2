"""The one reading layer under every input file format: bounded reads, limited YAML and JSON parsing,
and number checks (finite, in range) that the per-format readers build on.

Each file format has one validating reader, which uses these pieces and turns every problem into an
:class:`~core.errors.InputError` naming the file and the value:

* capture files and USD scenes: :mod:`scenes.validate` (``check_capture_dict``, ``check_scene``);
* edit files: :mod:`scenes.edit_file`;
* calibration and intrinsics: :mod:`core.camera`;
* images and videos: :mod:`core.frames`.

Why limits at all: an input is untrusted. A 1 KB YAML file with nested anchors expands into 9^9
nodes (the "billion laughs"), ``/dev/zero`` never ends, 100k nested brackets exhaust Python's
recursion, and ``1e999`` parses as infinity. Each is refused here, in one line, before any work.
"""

from __future__ import annotations

import json
import math
import os
import re
import stat
from pathlib import Path

import numpy as np

from core.errors import InputError

MAX_TEXT_BYTES = 64 << 20
"""Largest text input (capture, edit, calibration file) read: 64 MiB, far above a 10,000-frame capture."""
MAX_DEPTH = 64
"""Deepest nesting of lists/mappings in a JSON or YAML input (the formats need 4)."""
MAX_YAML_NODES = 1_000_000
"""Most YAML nodes after aliases are expanded (an edit file has tens)."""
_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')
_BRACKET = re.compile(r"[\[\]{}]")


def _kind(mode: int) -> str | None:
    """What a non-regular, non-pipe file is, for the message; None where it can be read."""
    if stat.S_ISREG(mode) or stat.S_ISFIFO(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def read_bounded_bytes(path: str | os.PathLike, what: str, limit: int = MAX_TEXT_BYTES) -> bytes:
    """The bytes of an input file, at most ``limit`` of them; a pipe (``<(...)``) is read once, to its end.

    InputError for a missing file, a folder, a device (``/dev/zero``), a socket, or more than ``limit``
    bytes, so nothing unbounded is ever read into memory.
    """
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise InputError(f"{what} {p} does not exist") from None
    except OSError as e:
        raise InputError(f"cannot read {what} {p}: {e.strerror or e}") from None
    kind = _kind(st.st_mode)
    if kind is not None:
        raise InputError(f"{what} {p} is {kind}, expected a file")
    if stat.S_ISREG(st.st_mode) and st.st_size > limit:
        raise InputError(f"{what} {p} is {st.st_size} bytes; at most {limit} are read")
    try:
        with open(p, "rb") as f:
            data = f.read(limit + 1)
    except OSError as e:
        raise InputError(f"cannot read {what} {p}: {e.strerror or e}") from None
    if len(data) > limit:
        raise InputError(f"{what} {p} holds more than {limit} bytes; at most {limit} are read")
    return data


def read_bounded_text(path: str | os.PathLike, what: str, limit: int = MAX_TEXT_BYTES) -> str:
    """:func:`read_bounded_bytes` decoded as UTF-8 (a leading BOM dropped); InputError saying where
    the first byte that is not UTF-8 is."""
    data = read_bounded_bytes(path, what, limit)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise InputError(f"{what} {path} is not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start}); "
                         "save it as UTF-8") from None


def text_nesting(text: str) -> int:
    """Deepest bracket nesting of JSON text outside its strings (linear, no recursion)."""
    depth = best = 0
    for m in _BRACKET.finditer(_STRING.sub("", text)):
        depth += 1 if m.group() in "[{" else -1
        best = max(best, depth)
    return best


def _finite_float(s: str) -> float:
    v = float(s)
    if not math.isfinite(v):
        raise ValueError(f"{s} is not a finite number (it overflows a float)")
    return v


def _no_constant(name: str):
    raise ValueError(f"{name} is not a finite number")


def load_json_text(text: str, where: str, max_depth: int = MAX_DEPTH):
    """Parse JSON with its nesting bounded and NaN/Infinity (and numbers that overflow to them) refused."""
    if text_nesting(text) > max_depth:
        raise InputError(f"{where}: nested more than {max_depth} levels deep")
    try:
        return json.loads(text, parse_float=_finite_float, parse_constant=_no_constant)
    except json.JSONDecodeError as e:
        raise InputError(f"{where}: not valid JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
    except ValueError as e:
        raise InputError(f"{where}: {e}") from None


def _yaml_loader():
    import yaml

    class LimitedSafeLoader(yaml.SafeLoader):
        """SafeLoader whose composer bounds nesting depth and the node count after alias expansion."""

        def __init__(self, stream):
            super().__init__(stream)
            self._depth = 0

        def compose_node(self, parent, index):
            self._depth += 1
            if self._depth > MAX_DEPTH:
                raise yaml.YAMLError(f"nested more than {MAX_DEPTH} levels deep")
            try:
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1

        def get_single_node(self):
            node = super().get_single_node()
            if node is not None and expanded_nodes(node) > MAX_YAML_NODES:
                raise yaml.YAMLError(f"its aliases expand to more than {MAX_YAML_NODES} nodes")
            return node

    return LimitedSafeLoader


def expanded_nodes(root) -> int:
    """Node count of a composed YAML graph with every alias expanded (shared nodes counted each time
    they are referenced), memoised per node so a billion-laughs graph costs its size, not its expansion;
    a node that contains itself counts as unbounded."""
    import yaml

    size: dict[int, int] = {}
    on_path: set[int] = set()
    stack = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        kids = (node.value if isinstance(node, yaml.SequenceNode) else
                [c for kv in node.value for c in kv] if isinstance(node, yaml.MappingNode) else [])
        if done:
            on_path.discard(key)
            size[key] = min(1 + sum(size[id(c)] for c in kids), MAX_YAML_NODES + 1)
            continue
        if key in size:
            continue
        if key in on_path:
            return MAX_YAML_NODES + 1
        on_path.add(key)
        stack.append((node, True))
        stack.extend((c, False) for c in kids if id(c) not in size)
    return size[id(root)]


def load_yaml_text(text: str, where: str):
    """Parse YAML safely (no tags that build objects) with bounded depth and alias expansion;
    NaN and infinities are refused like JSON's."""
    import yaml

    try:
        data = yaml.load(text, Loader=_yaml_loader())  # a SafeLoader subclass: no object-building tags
    except yaml.YAMLError as e:
        first = str(e).strip().splitlines()
        raise InputError(f"{where}: not valid YAML: {' '.join(s.strip() for s in first[:3])}") from None
    bad = first_nonfinite(data)
    if bad is not None:
        raise InputError(f"{where}: {bad[1]} is not a finite number (at {bad[0]})")
    return data


def first_nonfinite(data) -> tuple[str, str] | None:
    """(where, value) of the first NaN or infinity in parsed JSON/YAML data, ``where`` like
    ``[0].lateral_m`` (item 0, field lateral_m); None where there is none (iterative walk)."""
    stack = [("", data)]
    seen = 0
    while stack and seen <= MAX_YAML_NODES:
        where, node = stack.pop()
        seen += 1
        if isinstance(node, float) and not math.isfinite(node):
            return where or "the top", str(node)
        if isinstance(node, dict):
            stack.extend((f"{where}.{k}" if where else str(k), v) for k, v in reversed(node.items()))
        elif isinstance(node, list):
            stack.extend((f"{where}[{i}]", v) for i, v in reversed(list(enumerate(node))))
    return None


def is_number(v) -> bool:
    """An int or float that is not a bool (JSON/YAML ``true`` is an int in Python)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_number(v, where: str, lo: float | None = None, hi: float | None = None, integer: bool = False) -> float:
    """``v`` as a float after checking it is a (whole, with ``integer``) finite number in [lo, hi]."""
    if not is_number(v) or (integer and not isinstance(v, int) and not float(v).is_integer()):
        raise InputError(f"{where} must be {'an integer' if integer else 'a number'}, got {v!r}")
    if not math.isfinite(float(v)):
        raise InputError(f"{where} must be a finite number, got {v!r}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise InputError(f"{where} must be between {_num(lo)} and {_num(hi)}, got {_num(v)}"
                         if lo is not None and hi is not None
                         else f"{where} must be {'>=' if lo is not None else '<='} "
                              f"{_num(lo if lo is not None else hi)}, got {_num(v)}")
    return float(v)


def _num(x: float) -> str:
    """A bound or value for a message: whole numbers in full up to 10 digits (2147483647), else %g."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e10 else f"{float(x):g}"


def check_array(a, where: str, shape: tuple[int | None, ...] | None = None, lo: float | None = None,
                hi: float | None = None) -> np.ndarray:
    """``a`` as a float64 array after checking its shape (None: any length), finiteness and range."""
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where} must be numbers") from None
    if shape is not None and (arr.ndim != len(shape) or any(s is not None and n != s
                                                            for n, s in zip(arr.shape, shape, strict=True))):
        want = "x".join("N" if s is None else str(s) for s in shape)
        raise InputError(f"{where} must be {want} numbers, got shape {'x'.join(map(str, arr.shape)) or 'scalar'}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{where} holds nan or inf")
    if lo is not None and arr.size and arr.min() < lo:
        raise InputError(f"{where} holds {arr.min():g}, below {lo:g}")
    if hi is not None and arr.size and arr.max() > hi:
        raise InputError(f"{where} holds {arr.max():g}, above {hi:g}")
    return arr
