"""calib_app.studies.records: one line a measurement, appended; resumable; a torn last line is ignored and cut off;
bad lines are InputErrors naming the file and line."""

from __future__ import annotations

import json

import pytest

from calib_app.errors import InputError
from calib_app.studies.records import append_record, completed, read_records


def record(item: str, obj: str = "edge4px", mode: str = "single") -> dict:
    r = {"mode": mode, "item": item, "obj": obj, "opt_from_ref": [0.1, 2.0], "axes": [0.0] * 6}
    return r | ({"ends": [{"start": [2.0, 9.0], "end": [1.0, 5.0], "above_ref": True}]} if mode == "single" else {})


def test_appended_records_read_back_in_order_and_name_what_is_done(tmp_path):
    path = tmp_path / "sub" / "study.jsonl"
    assert read_records(path) == []
    append_record(path, record("a"))
    append_record(path, record("a", "nid"))
    assert [(r["item"], r["obj"]) for r in read_records(path, "single")] == [("a", "edge4px"), ("a", "nid")]
    assert completed(read_records(path)) == {("a", "edge4px"), ("a", "nid")}
    assert path.read_text().count("\n") == 2


def test_a_torn_last_line_is_ignored_and_cut_off_on_the_next_append(tmp_path):
    path = tmp_path / "study.jsonl"
    append_record(path, record("a"))
    with open(path, "a") as f:
        f.write('{"mode": "single", "item": "b", "ob')  # a write cut short
    assert [r["item"] for r in read_records(path)] == ["a"]
    append_record(path, record("c"))
    assert [json.loads(line)["item"] for line in path.read_text().splitlines()] == ["a", "c"]
    # a complete record without its newline is kept, and terminated
    with open(path, "a") as f:
        f.write(json.dumps(record("d")))
    append_record(path, record("e"))
    assert [r["item"] for r in read_records(path)] == ["a", "c", "d", "e"]


@pytest.mark.parametrize("text, problem", [
    ("not json\n{}\n", "line 1 is not JSON"),
    ('{"item": "a"}\n', "line 1 is not a study record"),
    (json.dumps(record("a", mode="multi")) + "\n", "line 1 is a multi record, not a single one"),
    (json.dumps(record("a") | {"ends": [{"end": [1.0]}]}) + "\n", "line 1: ends must be"),
    (json.dumps(record("a") | {"opt_from_ref": "far"}) + "\n", "line 1: opt_from_ref must be"),
    (json.dumps(record("a") | {"mode": "triple"}) + "\n", "line 1: mode 'triple'"),
])
def test_bad_lines_are_input_errors_naming_file_and_line(tmp_path, text, problem):
    path = tmp_path / "study.jsonl"
    path.write_text(text)
    with pytest.raises(InputError, match=problem) as e:
        read_records(path, "single")
    assert e.value.path == str(path)
