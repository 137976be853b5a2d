"""calib-app train: Train the MaFreeI2P network (backbone, then similarity network)."""

from __future__ import annotations

import argparse
from pathlib import Path

from calib_app.errors import InputError

HELP = 'Train the MaFreeI2P network (backbone, then similarity network).'
DESCRIPTION = ('Stage 1 trains the backbone with circle + focal losses, stage 2 the similarity network F_s on\n'
               'candidate sets covering the paper and fine schedules. Checkpoints go to OUT/last.pt (resumable),\n'
               'OUT/stage1.pt and OUT/final.pt. Under torchrun (WORLD_SIZE > 1) it trains data-parallel with DDP.\n'
               'Print a preset as YAML with --print-config, edit it, and pass the file to --config.')


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--config', default='small', help='small, paper or a training config YAML (default small)')
    p.add_argument('--data', help='dataset folder: KITTI Odometry layout or rig folders (required unless '
                                  '--print-config)')
    p.add_argument('--real', help='rig folders (e.g. ../shared/data/real) whose training frames (the config\'s '
                                  'data.rig_train_frames) are mixed into --data\'s pairs at real_fraction')
    p.add_argument('--real-fraction', type=float, help='override real_fraction: the share of real pairs (0 to <1)')
    p.add_argument('--out', help='run folder for checkpoints and logs (required unless --print-config)')
    p.add_argument('--resume', action='store_true', help='continue from the last checkpoint in --out')
    p.add_argument('--init', help='start from this checkpoint\'s weights (fine-tuning; fresh optimiser)')
    p.add_argument('--device', choices=['auto', 'cpu', 'cuda'], help='override the config device')
    p.add_argument('--stage1-epochs', type=int, help='override stage1_epochs')
    p.add_argument('--stage2-epochs', type=int, help='override stage2_epochs')
    p.add_argument('--steps-per-epoch', type=int, help='override steps_per_epoch (0 = one pass)')
    p.add_argument('--no-progress', action='store_true', help='no progress bar (log lines only)')
    p.add_argument('--print-config', action='store_true', help='print the resolved config as YAML and exit')


def run(args: argparse.Namespace) -> int:
    from calib_app.train import load_train_config, train

    try:
        cfg = load_train_config(args.config)
    except ValueError as e:
        raise InputError(args.config, str(e)) from None
    changes = {k: getattr(args, a) for k, a in (("device", "device"), ("stage1_epochs", "stage1_epochs"),
                                                 ("stage2_epochs", "stage2_epochs"),
                                                 ("steps_per_epoch", "steps_per_epoch"),
                                                 ("real_fraction", "real_fraction"))
               if getattr(args, a) is not None}
    try:
        cfg = cfg.replace(**changes)
    except ValueError as e:
        raise InputError(args.config, str(e)) from None
    if args.print_config:
        print(cfg.to_yaml(), end='')
        return 0
    if not args.data or not args.out:
        raise InputError(None, '--data and --out are required')
    data = Path(args.data)
    if not data.is_dir():
        raise InputError(data, 'no such dataset folder')
    if args.real is not None and not Path(args.real).is_dir():
        raise InputError(args.real, 'no such folder (--real)')
    if args.init and args.resume:
        raise InputError(args.init, '--init starts a new run; it cannot be combined with --resume')
    result = train(cfg, data, args.out, resume=args.resume, progress=not args.no_progress, init=args.init,
                   real_root=args.real)
    print(result['final'])
    return 0
