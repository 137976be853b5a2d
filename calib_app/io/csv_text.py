"""Rows of dicts as CSV text (the per-run and per-pair tables of the benchmarks)."""

from __future__ import annotations

import csv
import io
from typing import Any, Iterable, Sequence


def rows_to_csv(rows: Iterable[dict[str, Any]], fields: Sequence[str], float_digits: int) -> str:
    """CSV text with a header of ``fields``; keys outside them are left out, floats written with ``float_digits``
    significant digits (``%g``), ``\\n`` line ends."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fields), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.{float_digits}g}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()
