"""calib_app.studies.summarise and ``calib-app study summarise``: the docs' table rows from a small JSON-lines file."""

from __future__ import annotations

import json

from calib_app.cli import main
from calib_app.studies.summarise import MULTI_HEADER, SINGLE_HEADER, multi_table, single_table


def single(rig: str, frame: str, obj: str, opt: list, ends: list) -> dict:
    return {"mode": "single", "rig": rig, "item": f"{rig}_rig/{frame}/cam", "obj": obj, "opt_from_ref": opt,
            "axes": [0.0] * 6, "ends": [{"start": [2.0, 10.0], "end": e, "above_ref": a} for e, a in ends]}


SINGLE = [
    single("kitti", "f0", "nid", [0.40, 5.06], [([1.0, 10.0], True), ([3.0, 4.0], False)]),
    single("kitti", "f0", "edge4px", [0.09, 4.01], [([1.09, 10.0], False), ([0.82, 12.0], True)]),
    single("kitti", "f1", "edge4px", [0.03, 5.67], [([0.07, 8.34], True), ([1.66, 16.6], False)]),
    single("kitti", "f2", "edge4px", [0.20, 5.77], [([1.19, 6.73], False), ([1.38, 5.48], False)]),
    single("tri", "f0", "nid", [0.78, 4.9], [([1.74, 12.1], True), ([1.74, 12.1], True)]),
]


def test_single_table_rows_are_medians_per_objective_and_rig_in_file_order():
    assert single_table(SINGLE).splitlines() == [
        SINGLE_HEADER, "|---|---|---|---|---|---|",
        "| nid | kitti | 1 | 0.40 / 5.1 | 2.00 / 7.0 | 1/2 |",
        "| nid | tri | 1 | 0.78 / 4.9 | 1.74 / 12.1 | 2/2 |",
        "| edge4px | kitti | 3 | 0.09 / 5.7 | 1.14 / 9.2 | 2/6 |"]


def test_multi_table_groups_the_no_motion_rows_after_their_set():
    def multi(item, obj, opt, axes):
        return {"mode": "multi", "rig": item.split("/")[0], "item": item, "obj": obj, "opt_from_ref": opt,
                "axes": axes}

    recs = [multi("nusc/CAM_FRONT/N10", "edge4px", [0.23, 9.1], [-0.23, 0.0, -0.03, -0.05, -0.066, 0.029]),
            multi("tri/CAMERA_01/N3", "nid", [0.0, 7.7], [0.0, 0.0, 0.0, -0.002, 0.075, -0.015]),
            multi("nusc/CAM_FRONT/N10/no-motion", "nid", [0.8, 17.0], [0.8, 0.0, 0.03, -0.049, 0.139, 0.071]),
            multi("nusc/CAM_FRONT/N10", "grad", [1.2, 14.2], [0.0, 0.0, 1.2, 0.014, -0.116, 0.078])]
    assert multi_table(recs).splitlines() == [
        MULTI_HEADER, "|---|---|---|---|---|",
        "| nusc/CAM_FRONT/N10 | edge4px | 0.23 / 9.1 | -0.23 +0.00 -0.03 | -5.0 -6.6 +2.9 |",
        "| nusc/CAM_FRONT/N10 | grad | 1.20 / 14.2 | +0.00 +0.00 +1.20 | +1.4 -11.6 +7.8 |",
        "| nusc/CAM_FRONT/N10/no-motion | nid | 0.80 / 17.0 | +0.80 +0.00 +0.03 | -4.9 +13.9 +7.1 |",
        "| tri/CAMERA_01/N3 | nid | 0.00 / 7.7 | +0.00 +0.00 +0.00 | -0.2 +7.5 -1.5 |"]


def test_the_command_prints_the_table_of_a_file(tmp_path, capsys):
    path = tmp_path / "single.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in SINGLE))
    assert main(["study", "summarise", "single", str(path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == SINGLE_HEADER and out[-1] == "| edge4px | kitti | 3 | 0.09 / 5.7 | 1.14 / 9.2 | 2/6 |"
