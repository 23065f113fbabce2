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
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml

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


def load_edits(path: str | os.PathLike) -> list[Edit]:
    """Read and check an edit file (.json as JSON, anything else as YAML, which also reads JSON)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such edit file")
    text = p.read_text(encoding="utf-8")
    try:
        if p.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            data = yaml.safe_load(text)
    except (json.JSONDecodeError, ValueError) as e:
        raise InputError(f"{p}: not valid JSON: {e}") from None
    except yaml.YAMLError as e:
        first = str(e).strip().splitlines()
        raise InputError(f"{p}: not valid YAML: {' '.join(s.strip() for s in first[:3])}") from None
    return parse_edits(data, source=str(p))
