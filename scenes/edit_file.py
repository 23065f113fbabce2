"""Edit files: a YAML or JSON list of mappings, each with ``op`` and that operation's fields.

::

    - {op: remove, track: 3}
    - {op: move, track: 5, lateral_m: 3.5}                     # constant offset, road frame
    - {op: move, track: 1, lateral_m: -3.5, from_s: 1.0, to_s: 3.0}   # smooth lane change
    - {op: retime, track: 2, speed_scale: 0.5}
    - {op: retime, select: {type: van}, freeze: true}
    - {op: swap, track: 4, type: suv, colour: red}
    - {op: swap, track: 4, with_track: 7}
    - {op: insert, type: suv, copy_of: 6, lateral_m: -3.5}
    - {op: insert, type: hatchback, colour: blue, waypoints: [[0, 10, -3.5, 0], [3, 34, -3.5, 0]]}
    - {op: keep_only, select: {max_distance_m: 40}}
    - {op: mirror}

Targeted operations (remove, keep_only, move, retime, swap) take ``track`` (an id or a list) or
``select`` (``type``, ``min_distance_m``, ``max_distance_m``, ``from_s``, ``to_s``). Everything is
checked here, before the scene is read: an unknown op or field, a wrong type or a missing field is
an :class:`~core.errors.InputError` naming the edit and the field.
"""

from __future__ import annotations

import difflib
import os
from dataclasses import dataclass, field
from pathlib import Path

from core.errors import InputError

NUMBER, INT, BOOL, STR = "number", "integer", "true/false", "string"
_TARGET = {"track": "track", "select": "select"}
FIELDS: dict[str, dict[str, str]] = {
    "remove": {**_TARGET},
    "keep_only": {**_TARGET},
    "move": {**_TARGET, "lateral_m": NUMBER, "longitudinal_m": NUMBER, "from_s": NUMBER, "to_s": NUMBER},
    "retime": {**_TARGET, "speed_scale": NUMBER, "time_offset_s": NUMBER, "freeze": "freeze", "reverse": BOOL},
    "swap": {**_TARGET, "with_track": INT, "type": STR, "colour": "colour"},
    "insert": {"type": STR, "colour": "colour", "asset": INT, "copy_of": INT, "lateral_m": NUMBER,
               "longitudinal_m": NUMBER, "time_offset_s": NUMBER, "waypoints": "waypoints", "id": INT},
    "mirror": {},
}
"""Fields of each operation and their kinds."""
MAX_ID = 2**31 - 1
"""Largest track id (USD stores them as int)."""
RANGES: dict[str, tuple[float, float]] = {
    "lateral_m": (-1e3, 1e3), "longitudinal_m": (-1e3, 1e3), "from_s": (-1e5, 1e5), "to_s": (-1e5, 1e5),
    "time_offset_s": (-1e5, 1e5), "speed_scale": (1e-3, 1e3), "freeze": (-1e5, 1e5),
    "min_distance_m": (0.0, 1e5), "max_distance_m": (0.0, 1e5),
    "track": (0, MAX_ID), "with_track": (0, MAX_ID), "asset": (0, MAX_ID), "copy_of": (0, MAX_ID), "id": (0, MAX_ID),
}
"""Plausible values of each numeric field (metres, seconds, a speed factor, ids): beyond them a value is
a typo or an attack, and downstream maths would overflow (1e308 m) or underflow (a denormal speed)."""
WAYPOINT_RANGES = ((-1e5, 1e5), (-1e5, 1e5), (-1e5, 1e5), (-1e3, 1e3))
"""Ranges of a waypoint's t (s), x, y (m) and yaw (radians)."""
SELECT_FIELDS = {"type": STR, "min_distance_m": NUMBER, "max_distance_m": NUMBER, "from_s": NUMBER, "to_s": NUMBER}
TARGETED = ("remove", "keep_only", "move", "retime", "swap")


@dataclass(frozen=True)
class Edit:
    """One checked edit of an edit file."""

    index: int
    """Position in the file, from 1."""
    op: str
    fields: dict = field(default_factory=dict)
    """The fields as written (``op`` removed)."""

    @property
    def label(self) -> str:
        return f"edit {self.index} ({self.op})"

    def kwargs(self) -> dict:
        """Keyword arguments of the operation (``track``/``select`` become ``target``)."""
        from scenes.edit import Selection

        kw = {k: v for k, v in self.fields.items() if k not in ("track", "select")}
        if "track" in self.fields:
            kw["target"] = self.fields["track"]
        elif "select" in self.fields:
            kw["target"] = Selection(**self.fields["select"])
        return kw


def _check_range(where: str, name: str, v) -> None:
    """Finite values within :data:`RANGES` (ids, lists of ids and waypoints element-wise)."""
    from core.validate import check_number

    key = name.split(".")[-1]
    if key == "waypoints":
        for row in v:
            for c, (lo, hi) in zip(row, WAYPOINT_RANGES, strict=True):
                check_number(c, f"{where}: waypoints [t, x, y, yaw] value", lo, hi)
    elif key in RANGES and not isinstance(v, bool):
        lo, hi = RANGES[key]
        for x in (v if isinstance(v, list) else [v]):
            check_number(x, f"{where}: {name}", lo, hi)
    elif key == "colour" and isinstance(v, list):
        for c in v:
            check_number(c, f"{where}: colour value", 0, 255)


def _hint(name: str, allowed) -> str:
    close = difflib.get_close_matches(name, list(allowed), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_value(where: str, name: str, kind: str, v) -> None:
    bad = None
    if kind == NUMBER and not _is_number(v):
        bad = "a number"
    elif kind == INT and not (isinstance(v, int) and not isinstance(v, bool)):
        bad = "an integer"
    elif kind == BOOL and not isinstance(v, bool):
        bad = "true or false"
    elif kind == STR and not isinstance(v, str):
        bad = "a string"
    elif kind == "track" and not ((isinstance(v, int) and not isinstance(v, bool)) or (
            isinstance(v, list) and v and all(isinstance(i, int) and not isinstance(i, bool) for i in v))):
        bad = "a track id or a list of track ids"
    elif kind == "freeze" and not (isinstance(v, bool) or _is_number(v)):
        bad = "true or a time in seconds"
    elif kind == "colour" and not (isinstance(v, str) or (isinstance(v, list) and len(v) == 3
                                                          and all(_is_number(c) for c in v))):
        bad = "a colour name, #rrggbb or [r, g, b]"
    elif kind == "waypoints" and not (isinstance(v, list) and len(v) >= 2 and all(
            isinstance(w, list) and len(w) == 4 and all(_is_number(c) for c in w) for w in v)):
        bad = "a list of at least two [t, x, y, yaw] rows"
    if bad:
        raise InputError(f"{where}: {name} must be {bad}, got {v!r}")
    _check_range(where, name, v)


def parse_edits(data, source: str = "edits") -> list[Edit]:
    """Check a loaded edit list (list of mappings) and return its edits."""
    if not isinstance(data, list):
        raise InputError(f"{source}: an edit file is a list of mappings (- {{op: remove, track: 3}}), "
                         f"got {type(data).__name__}")
    out = []
    for i, item in enumerate(data, start=1):
        where = f"{source}: edit {i}"
        if not isinstance(item, dict):
            raise InputError(f"{where}: each edit is a mapping with 'op', got {item!r}")
        if "op" not in item:
            raise InputError(f"{where}: missing 'op' (one of {', '.join(FIELDS)})")
        op = item["op"]
        if op not in FIELDS:
            raise InputError(f"{where}: unknown op {op!r}{_hint(str(op), FIELDS)}; use one of {', '.join(FIELDS)}")
        where = f"{source}: edit {i} ({op})"
        allowed = FIELDS[op]
        fields = {k: v for k, v in item.items() if k != "op"}
        for k, v in fields.items():
            if k not in allowed:
                names = ", ".join(allowed) or "none"
                raise InputError(f"{where}: unknown field {k!r}{_hint(str(k), allowed)}; fields of {op}: {names}")
            if k == "select":
                if not isinstance(v, dict) or not v:
                    raise InputError(f"{where}: select must be a mapping of {', '.join(SELECT_FIELDS)}")
                for sk, sv in v.items():
                    if sk not in SELECT_FIELDS:
                        raise InputError(f"{where}: unknown select field {sk!r}{_hint(str(sk), SELECT_FIELDS)}; "
                                         f"use {', '.join(SELECT_FIELDS)}")
                    _check_value(where, f"select.{sk}", SELECT_FIELDS[sk], sv)
                for lo_k, hi_k in (("min_distance_m", "max_distance_m"), ("from_s", "to_s")):
                    if lo_k in v and hi_k in v and v[lo_k] > v[hi_k]:
                        raise InputError(f"{where}: select.{lo_k} {v[lo_k]:g} is above select.{hi_k} {v[hi_k]:g}")
            else:
                _check_value(where, k, allowed[k], v)
        _check_required(where, op, fields)
        out.append(Edit(index=i, op=op, fields=fields))
    return out


def _check_required(where: str, op: str, f: dict) -> None:
    if op in TARGETED and ("track" in f) == ("select" in f):
        raise InputError(f"{where}: give exactly one of track or select")
    if op == "move" and not any(k in f for k in ("lateral_m", "longitudinal_m")):
        raise InputError(f"{where}: give lateral_m and/or longitudinal_m")
    if op == "move" and ("from_s" in f) != ("to_s" in f):
        raise InputError(f"{where}: a smooth change needs both from_s and to_s")
    if op == "retime" and not any(k in f for k in ("speed_scale", "time_offset_s", "freeze", "reverse")):
        raise InputError(f"{where}: give speed_scale, time_offset_s, freeze or reverse")
    if op == "swap" and ("with_track" in f) == ("type" in f):
        raise InputError(f"{where}: give either with_track or type (with an optional colour)")
    if op == "insert":
        if ("copy_of" in f) == ("waypoints" in f):
            raise InputError(f"{where}: give either copy_of or waypoints")
        if "waypoints" in f and "type" not in f and "asset" not in f:
            raise InputError(f"{where}: waypoints need a type (and colour) or an asset track")
    if "colour" in f and "type" not in f:
        raise InputError(f"{where}: colour goes with type")


MAX_EDIT_BYTES = 4 << 20
"""Largest edit file read (thousands of edits are tens of KB)."""


def load_edits(path: str | os.PathLike) -> list[Edit]:
    """Read and check an edit file (.json as JSON, anything else as YAML, which also reads JSON), through
    the bounded readers of :mod:`core.validate` (size, depth, alias expansion, finite numbers)."""
    from core.validate import load_json_text, load_yaml_text, read_bounded_text

    p = Path(path)
    text = read_bounded_text(p, "edit file", limit=MAX_EDIT_BYTES)
    data = load_json_text(text, str(p)) if p.suffix.lower() == ".json" else load_yaml_text(text, str(p))
    return parse_edits(data, source=str(p))
