"""The ``calib-app`` command: argument parsing and exit codes only.

Each subcommand lives in ``calib_app/commands/<name>.py`` with ``HELP``, ``DESCRIPTION``, ``add_arguments(parser)``
and ``run(args) -> int``; those modules import heavy libraries inside ``run`` so ``--help`` stays fast.
Exit codes: 0 success, 1 failure of the task itself (e.g. a calibration that did not converge), 2 bad input.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from calib_app import __version__
from calib_app.errors import InputError
from calib_app.io.paths import os_error

COMMANDS = ("demo", "serve", "report", "calibrate", "frames", "overlay", "synth", "train", "eval", "bench", "study")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="calib-app",
        description="Camera-LiDAR calibration and visual QA in the browser, built on MaFreeI2P pose retrieval. "
                    "Convention: p_cam = T_cam_lidar @ p_lidar, camera frame x right, y down, z forward.")
    parser.add_argument("--version", action="version", version=f"calib-app {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        module = importlib.import_module(f"calib_app.commands.{name.replace('-', '_')}")
        p = sub.add_parser(name, help=module.HELP, description=module.DESCRIPTION,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    _log_notes(args.command)
    try:
        return int(args._run(args) or 0)
    except InputError as e:
        print(f"calib-app {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # the file system said no (permissions, a full disk, a folder where a file was expected)
        print(f"calib-app {args.command}: error: {os_error(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"calib-app {args.command}: interrupted", file=sys.stderr)
        return 130


def _log_notes(command: str, prog: str = "calib-app") -> None:
    """The package's logged warnings (e.g. dropped no-return points) as one stderr line each, once per process."""
    logger = logging.getLogger("calib_app")
    for h in [h for h in logger.handlers if getattr(h, "calib_app_cli", False)]:
        logger.removeHandler(h)
    handler = logging.StreamHandler(sys.stderr)
    where = f"{prog} {command}" if command else prog
    handler.setFormatter(logging.Formatter(f"{where}: note: %(message)s"))
    handler.setLevel(logging.WARNING)
    handler.calib_app_cli = True
    logger.addHandler(handler)


def entry() -> None:
    sys.exit(main())


if __name__ == "__main__":
    entry()
