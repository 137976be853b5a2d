"""One module per ``calib-app`` subcommand (see calib_app/cli.py for the contract)."""

import sys


def not_built(name: str, issue: int) -> int:
    """What a reserved subcommand does until its issue lands: say so and exit 2."""
    print(f"calib-app {name}: not built yet (issue {issue}); nothing was done", file=sys.stderr)
    return 2
