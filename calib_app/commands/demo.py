"""calib-app demo: Open the demo calibration session in the browser (synthetic scene, shipped checkpoint)."""

from __future__ import annotations

import argparse

from calib_app.errors import InputError

HELP = 'Open the demo calibration session in the browser (synthetic scene with ground truth).'
DESCRIPTION = '''Starts the viser web app on a simulator scene with known ground truth and a perturbed initial guess;
needs no input file. Runs default to the training-free edge method (its own rotation-first fine schedule, then
point-to-line refinement), which refines an initial guess best; learned (with static/checkpoints/mafree_small_real.pt)
and auto stay in the Method menu. It prints the method and why. The scene is kept as the session sessions/demo
(reopened next time; --fresh makes a new one). Prints the URL to open.'''


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--port', type=int, default=8080, help='port to listen on (default 8080; 0 picks a free one)')
    p.add_argument('--host', default='127.0.0.1', help='address to listen on (default 127.0.0.1: this machine only)')
    p.add_argument('--allow-origin', action='append', default=[], metavar='ORIGIN',
                   help='another browser origin allowed to connect, e.g. http://localhost:9000 for an ssh tunnel '
                        '(repeatable); without it only the address the server listens on is accepted')
    p.add_argument('--session', default='demo', help='session name (default demo)')
    p.add_argument('--seed', type=int, default=0, help='simulator seed of the scene (default 0)')
    p.add_argument('--small', action='store_true',
                   help='32-beam LiDAR and a 620x188 image (~38k points): quick on slow machines and in CI')
    p.add_argument('--max-points', type=int, help='keep a random subset of at most this many points')
    p.add_argument('--fresh', action='store_true', help='replace an existing demo session with a new scene')
    p.add_argument('--sessions-root', help='folder holding the sessions (default $CALIB_APP_SESSIONS or ./sessions)')


def run(args: argparse.Namespace) -> int:
    from calib_app.app import engine
    from calib_app.app.demo import create_demo_session
    from calib_app.app.launch import serve_forever, start_app

    if not 0 <= args.port <= 65535:
        raise InputError(None, f"--port must be 0..65535, got {args.port}")
    if args.max_points is not None and args.max_points < 100:
        raise InputError(None, f"--max-points must be >= 100, got {args.max_points}")
    session = create_demo_session(args.session, args.sessions_root, seed=args.seed, small=args.small,
                                  max_points=args.max_points, fresh=args.fresh)
    method = session.state["method"]
    print(f"calib-app demo: method {method} ({engine.default_method_reason(method, True)})", flush=True)
    app = start_app(session, host=args.host, port=args.port, root=args.sessions_root,
                    allow_origins=tuple(args.allow_origin))
    return serve_forever(app, "demo session")
