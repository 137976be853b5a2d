"""calib-app bench: Benchmark retrieval latency, throughput and memory against a GEMM bound."""

from __future__ import annotations

import argparse

from calib_app.commands import not_built

HELP = 'Benchmark retrieval latency, throughput and memory against a GEMM bound.'
DESCRIPTION = 'Per-iteration latency (projection + scatter, scoring), candidates/s, peak memory, scaling with points\nand candidates, and a same-run GEMM for the FLOP/s bound.'


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--json', help='write the results as JSON here')


def run(args: argparse.Namespace) -> int:
    return not_built('bench', 4)
