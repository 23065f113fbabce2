"""core/validate.py: bounded reads, limited YAML and JSON, number checks."""

from __future__ import annotations

import os
import threading
import time

import pytest

from core.errors import InputError
from core.validate import (
    MAX_DEPTH,
    check_array,
    check_number,
    load_json_text,
    load_yaml_text,
    read_bounded_bytes,
    read_bounded_text,
)


def test_devices_folders_and_oversize_files_are_refused_unread(tmp_path):
    with pytest.raises(InputError, match="is a device"):
        read_bounded_bytes("/dev/zero", "intrinsics file")
    with pytest.raises(InputError, match="is a folder"):
        read_bounded_bytes(tmp_path, "calib file")
    big = tmp_path / "big.txt"
    big.write_bytes(b"x" * 2000)
    with pytest.raises(InputError, match="2000 bytes; at most 1000"):
        read_bounded_bytes(big, "edit file", limit=1000)
    with pytest.raises(InputError, match="does not exist"):
        read_bounded_bytes(tmp_path / "nothere", "edit file")


def test_a_pipe_is_read_once_to_its_end_and_bounded(tmp_path):
    fifo = tmp_path / "p"
    os.mkfifo(fifo)

    def write(data: bytes):
        with open(fifo, "wb") as f:
            f.write(data)

    t = threading.Thread(target=write, args=(b"P2: 1 2 3\n",))
    t.start()
    assert read_bounded_text(fifo, "calib") == "P2: 1 2 3\n"
    t.join()
    t = threading.Thread(target=write, args=(b"y" * 5000,), daemon=True)
    t.start()
    with pytest.raises(InputError, match="more than 100 bytes"):
        read_bounded_bytes(fifo, "calib", limit=100)


def test_text_that_is_not_utf8_names_the_byte(tmp_path):
    p = tmp_path / "e.yaml"
    p.write_bytes("caf\xe9".encode("latin-1"))
    with pytest.raises(InputError, match="not UTF-8 text .byte 0xe9 at offset 3"):
        read_bounded_text(p, "edit file")


def test_billion_laughs_is_refused_in_milliseconds():
    laughs = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    laughs += [f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
    t0 = time.perf_counter()
    with pytest.raises(InputError, match="aliases expand to more than"):
        load_yaml_text("\n".join(laughs), "x.yaml")
    assert time.perf_counter() - t0 < 2.0
    # A few shared anchors, as people write them, are fine.
    assert load_yaml_text("a: &v [1, 2]\nb: *v\n", "x.yaml") == {"a": [1, 2], "b": [1, 2]}


@pytest.mark.parametrize("text", ["a: " + "[" * 100_000 + "]" * 100_000,
                                  "".join("  " * i + f"k{i}:\n" for i in range(3000)) + "  " * 3000 + "v: 1\n"])
def test_deep_yaml_is_refused_without_recursion_error(text):
    with pytest.raises(InputError, match=f"nested more than {MAX_DEPTH}"):
        load_yaml_text(text, "x.yaml")


@pytest.mark.parametrize("text, match", [
    ("[" * 100_000 + "]" * 100_000, "nested more than"),
    ('{"fx": NaN}', "NaN is not a finite number"),
    ('{"fx": -Infinity}', "Infinity is not a finite number"),
    ('{"fx": 1e400}', "1e400 is not a finite number"),
    ('{"fx": ', "not valid JSON"),
])
def test_json_depth_and_non_finite_numbers_are_refused(text, match):
    with pytest.raises(InputError, match=match):
        load_json_text(text, "x.json")


def test_brackets_inside_strings_do_not_count_as_nesting():
    assert load_json_text('{"note": "' + "[" * 1000 + '"}', "x.json") == {"note": "[" * 1000}


def test_yaml_nan_and_tags_that_build_objects_are_refused():
    with pytest.raises(InputError, match="nan is not a finite number"):
        load_yaml_text("lateral_m: .nan\n", "e.yaml")
    with pytest.raises(InputError, match="not valid YAML"):
        load_yaml_text("- !!python/object/apply:os.system ['true']\n", "e.yaml")


def test_number_and_array_checks():
    assert check_number(3, "x", 0, 5) == 3.0
    for bad, match in ((True, "must be a number"), (float("nan"), "finite"), (7, "between 0 and 5"),
                       ("3", "must be a number")):
        with pytest.raises(InputError, match=match):
            check_number(bad, "x", 0, 5)
    with pytest.raises(InputError, match="an integer"):
        check_number(1.5, "id", integer=True)
    with pytest.raises(InputError, match="must be Nx3 numbers"):
        check_array([[1, 2]], "translations", (None, 3))
    with pytest.raises(InputError, match="holds nan or inf"):
        check_array([[1, 2, float("inf")]], "translations", (None, 3))
    with pytest.raises(InputError, match="above 10"):
        check_array([1, 20], "dims", (2,), 0, 10)
