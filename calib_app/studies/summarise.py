"""The markdown tables of docs/objective-study.md from the study's records (``records.read_records``).

single: one row per objective and rig, in the order the file first names them (objective, then rig): the frames,
the median optimum from the reference (deg / cm), the median end of the seeded searches, and how many ends the
objective rates above the reference. multi: one row per record, grouped by frame set (the no-motion rows after
the set's own), in file order within a group: the optimum from the reference and its signed offsets about / along
the camera axes.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

SINGLE_HEADER = ("| objective | rig | frames | optimum from the reference: median deg / cm | "
                 "ends from +-2 deg / 10 cm: median deg / cm | ends rated above the reference |")
MULTI_HEADER = "| frames | objective | optimum from the reference deg / cm | rx ry rz (deg) | tx ty tz (cm) |"
NO_MOTION = "/no-motion"


def single_table(records: list[dict]) -> str:
    """The single-frame table (module docstring) of single-mode records."""
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for r in records:
        groups[(r["obj"], _rig(r))].append(r)
    rows = [SINGLE_HEADER, "|---|---|---|---|---|---|"]
    objectives = _first_seen(r["obj"] for r in records)
    rigs = _first_seen(_rig(r) for r in records)
    for (obj, rig), group in sorted(groups.items(), key=lambda kv: (objectives[kv[0][0]], rigs[kv[0][1]])):
        ends = [e for r in group for e in r["ends"]]
        opt = np.array([r["opt_from_ref"] for r in group])  # (F, 2) deg, cm
        end = np.array([e["end"] for e in ends]).reshape(-1, 2)  # (E, 2)
        above = sum(bool(e["above_ref"]) for e in ends)
        rows.append(f"| {obj} | {rig} | {len(group)} | {np.median(opt[:, 0]):.2f} / {np.median(opt[:, 1]):.1f} | "
                    f"{_median(end[:, 0], '.2f')} / {_median(end[:, 1], '.1f')} | {above}/{len(ends)} |")
    return "\n".join(rows)


def multi_table(records: list[dict]) -> str:
    """The multi-frame table (module docstring) of multi-mode records."""
    first_seen = _first_seen(_set_of(r["item"]) for r in records)
    order = sorted(range(len(records)), key=lambda i: (first_seen[_set_of(records[i]["item"])],
                                                       records[i]["item"].endswith(NO_MOTION), i))
    rows = [MULTI_HEADER, "|---|---|---|---|---|"]
    for i in order:
        r = records[i]
        axes = r["axes"]
        rot = " ".join(f"{v:+.2f}" for v in axes[:3])
        trans = " ".join(f"{100 * v:+.1f}" for v in axes[3:])
        rows.append(f"| {r['item']} | {r['obj']} | {r['opt_from_ref'][0]:.2f} / {r['opt_from_ref'][1]:.1f} | "
                    f"{rot} | {trans} |")
    return "\n".join(rows)


def _rig(record: dict) -> str:
    return record.get("rig") or record["item"].split("/")[0]


def _first_seen(names) -> dict[str, int]:
    """{name: the position of its first appearance} over an iterable of names."""
    seen: dict[str, int] = {}
    for name in names:
        seen.setdefault(name, len(seen))
    return seen


def _set_of(item: str) -> str:
    return item[:-len(NO_MOTION)] if item.endswith(NO_MOTION) else item


def _median(values: np.ndarray, fmt: str) -> str:
    return "-" if len(values) == 0 else format(float(np.median(values)), fmt)
