"""calib-app demo: Open the demo calibration session in the browser (synthetic scene, shipped checkpoint)."""

from __future__ import annotations

import argparse

from calib_app.commands import not_built

HELP = 'Open the demo calibration session in the browser (synthetic scene, shipped checkpoint).'
DESCRIPTION = 'Starts the viser web app on a simulator scene with known ground truth and the shipped checkpoint;\nneeds no input file. Prints the URL to open.'


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--port', type=int, default=8080, help='port to listen on (default 8080)')
    p.add_argument('--host', default='127.0.0.1', help='address to listen on (default 127.0.0.1: this machine only)')


def run(args: argparse.Namespace) -> int:
    return not_built('demo', 6)
