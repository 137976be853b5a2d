"""calib-app report: Write a session's QA report (one self-contained HTML file)."""

from __future__ import annotations

import argparse

HELP = "Write a session's QA report: sessions/NAME/report.html, self-contained."
DESCRIPTION = '''For every frame and camera of the session: the overlay at the start and at the result, the edge view,
the edge score before / after, the per-axis uncertainty of the last repeatability check, the method and provenance,
and the errors when a reference is known. Images are embedded: the file opens in a browser without a server.
  calib-app report --session NAME'''


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--session', required=True, help='the session name')
    p.add_argument('--sessions-root', help='folder holding the sessions (default $CALIB_APP_SESSIONS or ./sessions)')


def run(args: argparse.Namespace) -> int:
    from calib_app.app.report import write_report
    from calib_app.sessions import Session

    session = Session.open(args.session, args.sessions_root)
    with session.lock():
        path = write_report(session)
    print(f"calib-app: report written to {path}")
    return 0
