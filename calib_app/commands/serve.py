"""calib-app serve: Serve a calibration session in the browser."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from calib_app.errors import InputError
from calib_app.recordings.options import add_recording_arguments

HELP = 'Serve a calibration session in the browser.'
DESCRIPTION = '''Opens (or creates) a session under sessions/NAME and serves the web app with viser.
  calib-app serve --session NAME                                 reopen a session exactly as it was left
  calib-app serve [--session NAME] --cloud F --image F --intrinsics F [--init F] [--gt F]   start a new one
      [--ego-speed M_PER_S]                                      (a scan taken driving: de-skew the cloud)
  calib-app serve --session NAME --cloud A B ... --image A B ... --intrinsics F [--init F]   many frames, one camera
  calib-app serve --session NAME --rig DIR [--camera NAME ...] [--init F ...]   every frame and camera of a rig
      folder (docs/inputs.md); --init gives one initial guess per camera, in --camera order
  calib-app serve [--session NAME] --bag REC [--init-from-tf] [--frames N] [--frame K]   a new one on the frames
      picked from a recording, showing the K-th (also --kitti-raw DIR, --nuscenes DIR --scene NAME;
      docs/recordings.md)
Sessions live under $CALIB_APP_SESSIONS (default ./sessions). The URL is printed; Ctrl-C stops the server.'''


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--host', default='127.0.0.1', help='address to listen on (default 127.0.0.1: this machine only)')
    p.add_argument('--allow-origin', action='append', default=[], metavar='ORIGIN',
                   help='another browser origin allowed to connect, e.g. http://localhost:9000 for an ssh tunnel '
                        '(repeatable); without it only the address the server listens on is accepted')
    p.add_argument('--port', type=int, default=8080, help='port (default 8080; 0 picks a free one)')
    p.add_argument('--session', help='session name ([A-Za-z0-9_-], up to 64): reopen it, or the name of a new one')
    p.add_argument('--cloud', nargs='+', help='point cloud(s): KITTI .bin, .pcd, .ply, .npy or .npz (several: one '
                                              'per frame, with one --image each)')
    p.add_argument('--image', nargs='+', help='camera image(s) (PNG or JPEG), one per --cloud')
    p.add_argument('--intrinsics', nargs='+', help='camera_info YAML, OpenCV YAML or KITTI calib file (one for all '
                                                   'images, or one per image)')
    p.add_argument('--rig', metavar='DIR', help='a rig folder: every frame and camera in one session')
    p.add_argument('--init', nargs='+', help='initial T_cam_lidar: calibration YAML, 3x4/4x4 text matrix or KITTI '
                                             'calib (with --rig: one per camera)')
    p.add_argument('--gt', help='ground-truth T_cam_lidar, same formats as --init (the app then shows errors)')
    p.add_argument('--method', help='scorer for Run (default: edge with --init; without it learned when the shipped '
                                     'checkpoint exists, else edge)')
    p.add_argument('--schedule', help='fine (default with --init) or paper (default without)')
    p.add_argument('--ego-speed', metavar='M_PER_S', help='new session: the rig\'s forward speed when the scan was '
                        'taken; the cloud is de-skewed for it in everything the app does (default 0: standing still)')
    p.add_argument('--sweep-hz', type=float, help='LiDAR sweep rate for --ego-speed (default 10)')
    p.add_argument('--spin', choices=('cw', 'ccw'), help='LiDAR spin seen from above for --ego-speed (default cw)')
    p.add_argument('--copy-inputs', action='store_true', help='copy the input files into the session folder')
    p.add_argument('--sessions-root', help='folder holding the sessions (default $CALIB_APP_SESSIONS or ./sessions)')
    p.add_argument('--init-from-tf', action='store_true', help='with a recording: start from its LiDAR -> camera '
                                                              'transform (/tf_static, a dataset\'s calibration)')
    p.add_argument('--frame', type=int, default=0, metavar='K',
                   help='with a recording: which of the picked frames the session shows first (default 0)')
    add_recording_arguments(p, frames_default=4, intrinsics=False)
    camera = next(a for a in p._actions if '--camera' in a.option_strings)  # the recordings' --camera, also --rig's
    camera.nargs, camera.metavar = '+', 'NAME'
    camera.help = 'with --rig: only these cameras (default all); ' + camera.help


def run(args: argparse.Namespace) -> int:
    from calib_app.app.launch import create_session_from_files, serve_forever, start_app
    from calib_app.sessions import Session

    if not 0 <= args.port <= 65535:
        raise InputError(None, f"--port must be 0..65535, got {args.port}")
    from calib_app.recordings.options import has_recording

    if has_recording(args):
        return _serve_recording(args)
    if args.rig or (args.cloud and len(args.cloud) > 1):
        return _serve_frames(args)
    for k in ("cloud", "image", "intrinsics", "init"):
        value = getattr(args, k)
        if value is not None and len(value) > 1:
            raise InputError(None, f"--{k}: one file for a one-image session (several --cloud for several frames)")
        setattr(args, k, value[0] if value else None)
    if args.camera:
        raise InputError(None, "--camera applies to --rig only")
    files = {k: getattr(args, k) for k in ("cloud", "image", "intrinsics")}
    given = [k for k, v in files.items() if v]
    if not given:
        if not args.session:
            raise InputError(None, "give --session NAME, or --cloud, --image and --intrinsics for a new session")
        for k in ("init", "gt", "method", "schedule", "ego_speed", "sweep_hz", "spin"):
            if getattr(args, k) is not None:
                raise InputError(None, f"--{k.replace('_', '-')} only applies to a new session (with "
                                       f"--cloud/--image/--intrinsics)")
        session = Session.open(args.session, args.sessions_root)
    else:
        missing = [k for k in files if not files[k]]
        if missing:
            raise InputError(None, "a new session needs --cloud, --image and --intrinsics; missing "
                                   + ", ".join(f"--{k}" for k in missing))
        session = create_session_from_files(args.session, **files, init=args.init, gt=args.gt, method=args.method,
                                            schedule=args.schedule, copy_inputs=args.copy_inputs,
                                            root=args.sessions_root, ego_speed=args.ego_speed,
                                            sweep_hz=10.0 if args.sweep_hz is None else args.sweep_hz,
                                            spin=args.spin or "cw")
    app = start_app(session, host=args.host, port=args.port, root=args.sessions_root,
                    allow_origins=tuple(args.allow_origin))
    return serve_forever(app)


def _serve_frames(args: argparse.Namespace) -> int:
    """A new session of several frames (``--cloud A B ...``) or of a rig folder's frames and cameras (``--rig``)."""
    from calib_app.app.launch import create_rig_session, file_frames, rig_frames, serve_forever, start_app
    from calib_app.io.extrinsics import read_extrinsic

    for k in ("gt", "ego_speed", "sweep_hz", "spin"):
        if getattr(args, k) is not None and (args.rig or k != "gt"):
            raise InputError(None, f"--{k.replace('_', '-')} does not apply to a session of several frames"
                                   + (" (a rig's references come from its T_cam_lidar.txt files)" if k == "gt" else ""))
    if args.rig:
        if args.cloud or args.image or args.intrinsics:
            raise InputError(None, "give --rig or --cloud/--image/--intrinsics, not both")
        frames, cameras = rig_frames(args.rig, args.camera)
        source = args.rig
    else:
        if args.camera:
            raise InputError(None, "--camera applies to --rig only")
        if not args.image or not args.intrinsics:
            raise InputError(None, "several frames need --image (one per --cloud) and --intrinsics")
        frames, cameras, source = file_frames(args.cloud, args.image, args.intrinsics, args.gt), ["camera"], None
    inits = args.init or []
    if inits and len(inits) != len(cameras):
        raise InputError(None, f"--init: give one initial guess per camera ({len(cameras)}: {', '.join(cameras)}), "
                               f"got {len(inits)}")
    T_inits = {c: read_extrinsic(f) for c, f in zip(cameras, inits)}
    session = create_rig_session(args.session, frames, cameras, T_inits=T_inits, method=args.method,
                                 schedule=args.schedule, root=args.sessions_root, source=source,
                                 copy_inputs=args.copy_inputs)
    app = start_app(session, host=args.host, port=args.port, root=args.sessions_root,
                    allow_origins=tuple(args.allow_origin))
    return serve_forever(app, f"{len(frames)} frames of")


def _serve_recording(args: argparse.Namespace) -> int:
    """A new session on every frame picked from the recording, written as a rig folder and copied into the
    session (``inputs/``), showing frame --frame; the recording's /tf extrinsic is the start with --init-from-tf,
    never a reference."""
    from calib_app.app.launch import serve_forever, start_app
    from calib_app.recordings.options import read_recording

    T_init, T_gt, deskew = _check_recording_args(args)
    rec = read_recording(args)
    if not 0 <= args.frame < len(rec.frames):
        raise InputError(rec.source, f"--frame {args.frame}: the recording gave {len(rec.frames)} frames "
                                     f"(0..{len(rec.frames) - 1})")
    if args.init_from_tf:
        from calib_app.recordings.to_calibrate import tf_start

        T_init = tf_start(rec)
    session = _recording_session(args, rec, T_init, T_gt, deskew)
    app = start_app(session, host=args.host, port=args.port, root=args.sessions_root,
                    allow_origins=tuple(args.allow_origin))
    return serve_forever(app, f"{len(session.state['rig']['frames'])} frames of")


def _check_recording_args(args: argparse.Namespace) -> tuple:
    """(T_init from --init or None, T_gt as a list or None, the de-skew settings or None), every option checked
    before the recording is read (InputError naming the option; a taken session name too)."""
    from calib_app.app.launch import check_deskew
    from calib_app.io.extrinsics import read_extrinsic
    from calib_app.sessions import Session

    if args.cloud or args.image or args.rig:
        raise InputError(None, "give either a recording or --cloud/--image/--rig, not both")
    if args.init and len(args.init) > 1:
        raise InputError(None, "--init: one file with a recording")
    if args.init and args.init_from_tf:
        raise InputError(None, "give --init or --init-from-tf, not both")
    if args.camera and len(args.camera) > 1:
        raise InputError(None, "--camera: one camera with a recording")
    args.camera = args.camera[0] if args.camera else None
    T_init = read_extrinsic(args.init[0]) if args.init else None
    T_gt = read_extrinsic(args.gt).tolist() if args.gt else None
    deskew = check_deskew(args.ego_speed, 10.0 if args.sweep_hz is None else args.sweep_hz, args.spin or "cw")
    if args.session and Session.exists(args.session, args.sessions_root):
        raise InputError(None, f"session {args.session!r} already exists: open it with --session {args.session} alone")
    return T_init, T_gt, deskew


def _recording_session(args: argparse.Namespace, rec, T_init, T_gt, deskew):
    """The rig session of ``rec``'s picked frames (their files copied in), showing frame --frame."""
    from calib_app import session_rig
    from calib_app.app.launch import create_rig_session, rig_frames
    from calib_app.recordings.rig_writer import write_rig

    with tempfile.TemporaryDirectory() as tmp:
        frames, cameras = rig_frames(write_rig(Path(tmp) / "frames", rec))
        for f in frames:
            for v in f["views"].values():
                v["T_gt"] = T_gt  # the recording's own extrinsic is what is being checked, not a reference
        session = create_rig_session(args.session, frames, cameras, method=args.method, schedule=args.schedule,
                                     T_inits={} if T_init is None else {cameras[0]: T_init},
                                     root=args.sessions_root, source=str(rec.source), copy_inputs=True,
                                     extra=None if deskew is None else {"deskew": deskew})
    st = session.state
    if session_rig.show(st, args.frame, session_rig.shown(st)[1]):
        session.save()
        session.log("show", frame=session_rig.frame_names(st)[args.frame])  # as the app's Frame selector logs it
    return session
