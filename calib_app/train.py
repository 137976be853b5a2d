"""Two-stage training of MaFreeI2P, checkpoints that resume, and single- or multi-process (DDP) runs.

Stage 1 trains the backbone and heads with circle + focal losses; stage 2 freezes them and trains F_s with the
cross-entropy over candidate sets drawn from the retrieval engine's sampler and cost volume, at ranges and steps that
cover every level of the ``paper`` schedule and of the ``fine`` 6-DoF schedule. With ``fs_train_backbone`` stage 2
trains end to end instead: the cost volume keeps its graph, so F_s's loss reaches the backbone too. Adam at ``lr``,
×``lr_decay`` every ``lr_step_epochs`` epochs (restarted for stage 2).

Checkpoints (``OUT/last.pt`` during a run, ``OUT/stage1.pt`` and ``OUT/final.pt`` at stage ends) are written
atomically and are plain dicts of tensors and primitives, loadable with ``torch.load(weights_only=True)``:
    format, model_config, train_config (plain dicts), model (state_dict), optimizer (state_dict), stage (1 | 2),
    epoch, step_in_epoch, global_step, torch_rng, history (list of per-epoch loss dicts).
A killed run continues from ``last.pt`` with ``--resume``: same stage, epoch, batch order and optimiser state.
Under torchrun (WORLD_SIZE > 1) each process trains on its DistributedSampler shard with DistributedDataParallel
(gloo on CPU, nccl on CUDA); only rank 0 writes.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
import torch.distributed as dist

from calib_app.config import Config
from calib_app.data.mix import MixedPairs
from calib_app.data.protocol import PairDataset, ProtocolConfig, protocol_config
from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.metrics import registration_summary, rre_geodesic_deg, rte_m
from calib_app.io.atomic import atomic_path
from calib_app.mafree.cost_volume import PoseCostVolume
from calib_app.mafree.model.losses import circle_loss, expected_distance, focal_losses, similarity_ce
from calib_app.mafree.model.mafree import (
    CHECKPOINT_FORMAT,
    MODEL_PRESETS,
    MaFreeI2P,
    ModelConfig,
    load_model,
    read_checkpoint,
)
from calib_app.mafree.scorers import CostVolumeScorer
from calib_app.retrieval.frames import Frame
from calib_app.retrieval.sampling import apply_offsets, sample_candidates
from calib_app.retrieval.schedule import Level, load_schedule
from calib_app.retrieval.solver import retrieve


@dataclass(frozen=True)
class TrainConfig(Config):
    """Everything a training run needs; stored in every checkpoint."""

    name: str = "small"
    model: ModelConfig = ModelConfig()
    data: ProtocolConfig = dataclasses.field(default_factory=lambda: protocol_config("paper", "small"))
    stage1_epochs: int = 32
    stage2_epochs: int = 2
    batch_size: int = 2
    steps_per_epoch: int = 0  # 0 = one pass over the training split
    stage2_steps_per_epoch: int = 0  # 0 = as stage 1 (F_s converges fast; fewer steps save time)
    lr: float = 1e-3
    lr_decay: float = 0.8
    lr_step_epochs: int = 3
    weight_decay: float = 0.0
    circle_samples: int = 256  # in-frustum points per pair for the circle loss
    circle_radius_px: float = 1.0  # positive radius, in feature-map pixels (F2d at 1/4)
    circle_gamma: float = 10.0
    circle_delta_p: float = 0.1
    circle_delta_n: float = 1.4
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    circle_weight: float = 1.0
    focal_weight: float = 1.0
    fs_schedules: tuple[str, ...] = ("paper", "fine")
    fs_max_candidates: int = 243  # candidates scored per pair in stage 2 (the closest one always kept)
    fs_range_jitter: float = 0.3  # each level's ranges are scaled by U(1 - j, 1 + j)
    # level k of n drawn with weight exp(bias * k / (n - 1)): > 0 trains the late (fine-step) levels more often,
    # where the translation error is decided; 0 = uniform over levels
    fs_level_bias: float = 0.0
    # stage-2 loss = CE + fs_expected_weight * the softmax-expected normalised distance of the candidates
    # (losses.expected_distance; 0 = the seed's Eq. 8 alone)
    fs_expected_weight: float = 0.0
    # stage 2 end to end: the backbone and heads train too, through the cost volume, at lr x fs_backbone_lr_scale
    # (their BatchNorm statistics stay frozen), and the stage-1 losses of the same forward pass are added with
    # fs_stage1_weight (keeps F2d / F3d matching while F_s's loss reshapes them); False = the seed's frozen backbone
    fs_train_backbone: bool = False
    fs_backbone_lr_scale: float = 0.1
    fs_stage1_weight: float = 0.0
    # share of the training pairs drawn from the real rig folders given to ``train(real_root=...)`` (``calib-app train
    # --real DIR``: their ``data.rig_train_frames`` split), the rest from ``--data``; 0 = no real pairs
    real_fraction: float = 0.0
    num_workers: int = 0
    cache_frames: bool = True  # keep voxelised clouds and resized images in memory (worth it for small sets)
    seed: int = 0
    checkpoint_every: int = 100  # steps
    device: str = "auto"  # auto | cpu | cuda

    def __post_init__(self) -> None:
        if not 0.0 <= self.real_fraction < 1.0:
            raise ValueError(f"real_fraction must be in [0, 1), got {self.real_fraction}")
        if not self.fs_backbone_lr_scale > 0:
            raise ValueError(f"fs_backbone_lr_scale must be > 0, got {self.fs_backbone_lr_scale}")
        if self.fs_stage1_weight < 0:
            raise ValueError(f"fs_stage1_weight must be >= 0, got {self.fs_stage1_weight}")
        if self.model.feature_stride != self.data.feature_stride:
            raise ValueError(f"model.feature_stride ({self.model.feature_stride}) and data.feature_stride "
                             f"({self.data.feature_stride}) must be equal: the labels are made at the network's stride")


def train_preset(name: str) -> TrainConfig:
    """``small``: CPU-sized (8192 points, 80x256 images); ``paper``: the seed's sizes and 32 + 2 epochs."""
    if name == "small":
        return TrainConfig(name="small", model=MODEL_PRESETS["small"], data=protocol_config("paper", "small"),
                           stage1_epochs=6, stage2_epochs=2, batch_size=2, num_workers=0)
    if name == "paper":
        return TrainConfig(name="paper", model=MODEL_PRESETS["paper"], data=protocol_config("paper", "paper"),
                           stage1_epochs=32, stage2_epochs=2, batch_size=8, num_workers=4, fs_max_candidates=729)
    raise ValueError(f"unknown training preset {name!r}; expected small, paper or a YAML file")


def load_train_config(name_or_path: str) -> TrainConfig:
    if name_or_path in ("small", "paper"):
        return train_preset(name_or_path)
    return TrainConfig.load(name_or_path)


# ------------------------------------------------------------------------------------------------------- processes
@dataclass
class Runtime:
    device: torch.device
    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def setup_runtime(device: str = "auto") -> Runtime:
    """Pick the device and, when WORLD_SIZE > 1 (torchrun), join the process group."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    use_cuda = torch.cuda.is_available() if device == "auto" else device == "cuda"
    if device == "cuda" and not torch.cuda.is_available():
        raise InputError(None, "device cuda requested but CUDA is not available")
    if world > 1:
        rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
        if not dist.is_initialized():
            dist.init_process_group("nccl" if use_cuda else "gloo")
        if use_cuda:
            torch.cuda.set_device(local)
        return Runtime(torch.device(f"cuda:{local}" if use_cuda else "cpu"), rank, world)
    return Runtime(torch.device("cuda" if use_cuda else "cpu"))


class EpochSampler(torch.utils.data.Sampler):
    """This rank's indices for one epoch, a permutation fixed by (seed, epoch), minus ``skip`` already done."""

    def __init__(self, n: int, seed: int, epoch: int, rank: int, world: int, count: int, skip: int = 0):
        g = torch.Generator().manual_seed(seed * 100003 + epoch)
        reps = math.ceil(count * world / n) if n else 1
        perm = torch.cat([torch.randperm(n, generator=g) for _ in range(max(1, reps))])
        self.indices = perm[rank::world][:count][skip:].tolist()

    def __iter__(self):
        return iter(self.indices)

    def __len__(self) -> int:
        return len(self.indices)


def collate(items: list[dict]) -> dict:
    out: dict[str, Any] = {}
    for k in items[0]:
        v = [it[k] for it in items]
        out[k] = torch.stack(v) if isinstance(v[0], torch.Tensor) else v
    return out


# ----------------------------------------------------------------------------------------------------------- steps
def batch_to_device(batch: dict, device: torch.device | str) -> dict:
    """The batch's tensors on ``device``, except the truth and K_feat: stage 2 reads them as numpy on the host."""
    return {k: (v.to(device) if isinstance(v, torch.Tensor) and k not in ("T_cam_cloud", "K_feat") else v)
            for k, v in batch.items()}


def stage1_losses(model: torch.nn.Module, batch: dict, cfg: TrainConfig, gen: torch.Generator | None = None,
                  out: dict | None = None) -> dict[str, torch.Tensor]:
    """Backbone step: forward a batch, circle loss on up to ``circle_samples`` in-frustum points per pair, focal
    loss on both heads. Returns the named losses with "loss" the weighted total. ``out``: the model's output for
    this batch when the caller already has it (the end-to-end stage 2)."""
    if out is None:
        out = model(batch["image"], batch["points"])
    f2d, f3d = out["F2d"], out["F3d"]  # (B, f, h, w), (B, N, f)
    c2d, c3d, n_ok = 0.0, 0.0, 0
    for b in range(f2d.shape[0]):
        inside = torch.nonzero(batch["y3d"][b] > 0.5)[:, 0]
        if inside.numel() < 2:
            continue
        perm = torch.randperm(inside.numel(), generator=gen)[: cfg.circle_samples].to(inside.device)
        idx = inside[perm]  # (Ns,)
        uv = batch["uv_feat"][b, idx]  # (Ns, 2)
        u = torch.floor(uv[:, 0] + 0.5).long().clamp(0, f2d.shape[3] - 1)  # the engine's pixel rounding
        v = torch.floor(uv[:, 1] + 0.5).long().clamp(0, f2d.shape[2] - 1)
        c = circle_loss(f2d[b][:, v, u].T, f3d[b, idx], uv, cfg.circle_radius_px, cfg.circle_gamma,
                        cfg.circle_delta_p, cfg.circle_delta_n)
        c2d, c3d, n_ok = c2d + c["circle_2d"], c3d + c["circle_3d"], n_ok + 1
    zero = f2d.sum() * 0.0
    c2d = c2d / n_ok if n_ok else zero
    c3d = c3d / n_ok if n_ok else zero
    foc = focal_losses(out["y2d"], batch["y2d"], out["y3d"], batch["y3d"], cfg.focal_alpha, cfg.focal_gamma)
    losses = {"circle_2d": c2d, "circle_3d": c3d, "circle": c2d + c3d, **foc}
    losses["loss"] = cfg.circle_weight * losses["circle"] + cfg.focal_weight * losses["focal"]
    return losses


def candidate_distance(T_cand: np.ndarray, T_true: np.ndarray, rot_scale_deg: float, trans_scale_m: float
                       ) -> np.ndarray:
    """(M,) normalised pose distance: geodesic angle / rot_scale + translation error / trans_scale (RTE of the
    evaluation, |t of inv(T_cand) @ T_true|)."""
    return rre_geodesic_deg(T_cand, T_true) / rot_scale_deg + rte_m(T_cand, T_true) / trans_scale_m


def training_level(rng: np.random.Generator, schedules: tuple[str, ...], jitter: float, bias: float = 0.0):
    """A random level of a random schedule, its ranges scaled by U(1 - jitter, 1 + jitter) (counts kept).

    bias: level k of n is drawn with weight exp(bias * k / (n - 1)) (0 = uniform)."""
    sched = load_schedule(str(schedules[int(rng.integers(len(schedules)))]))
    n = len(sched.levels)
    if bias == 0.0 or n == 1:
        k = int(rng.integers(n))
    else:
        w = np.exp(bias * np.arange(n) / (n - 1))
        k = int(rng.choice(n, p=w / w.sum()))
    lv = sched.levels[k]
    s = float(rng.uniform(1 - jitter, 1 + jitter))
    rot = tuple(min(179.0, r * s) for r in lv.rot_range_deg)
    return Level(rot_range_deg=rot, rot_counts=lv.rot_counts,
                 trans_range_m=tuple(r * s for r in lv.trans_range_m), trans_counts=lv.trans_counts)


def stage2_candidates(T_true: np.ndarray, rng: np.random.Generator, cfg: TrainConfig, with_distance: bool = False):
    """A candidate set around a centre whose grid contains the truth: returns (T (M, 4, 4), target index), and with
    ``with_distance`` also each kept candidate's normalised distance to the truth (M,) (``candidate_distance`` in
    units of the level's largest steps).

    The centre is the truth moved by a uniform offset within the level's half-ranges (so the truth lies inside the
    grid as during inference); at most ``fs_max_candidates`` are kept, always including the closest."""
    level = training_level(rng, cfg.fs_schedules, cfg.fs_range_jitter, cfg.fs_level_bias)
    ranges = np.r_[np.radians(level.rot_range_deg), level.trans_range_m]
    off = rng.uniform(-1, 1, 6) * ranges
    T_center = apply_offsets(T_true, -off[None])[0]
    grid = sample_candidates(T_center, level)
    steps_r = [s for s in level.rot_step_deg if s > 0] or [1.0]
    steps_t = [s for s in level.trans_step_m if s > 0] or [0.1]
    d = candidate_distance(grid.T, T_true, max(steps_r), max(steps_t))
    target = int(np.argmin(d))
    keep = np.arange(grid.n)
    if grid.n > cfg.fs_max_candidates:
        others = rng.choice(np.delete(keep, target), cfg.fs_max_candidates - 1, replace=False)
        keep = np.sort(np.r_[others, target])
    out = grid.T[keep], int(np.nonzero(keep == target)[0][0])
    return (*out, d[keep]) if with_distance else out


def stage2_losses(model: MaFreeI2P, fs: torch.nn.Module, batch: dict, cfg: TrainConfig, rng: np.random.Generator
                  ) -> dict[str, torch.Tensor]:
    """F_s step: backbone features, one candidate set per pair, cost volume by the engine, CE on the scores.

    The backbone is frozen (no graph) unless ``cfg.fs_train_backbone``: then the cost volume keeps the graph
    (``PoseCostVolume(differentiable=True)``), the loss reaches F2d, F3d, y2d and y3d, and
    ``cfg.fs_stage1_weight`` x the stage-1 losses of the same forward pass is added. BatchNorm runs on its stored
    statistics either way (eval mode)."""
    e2e = cfg.fs_train_backbone
    model.eval()
    with torch.set_grad_enabled(e2e and torch.is_grad_enabled()):
        out = model(batch["image"], batch["points"])
    ces, tops, exps = [], [], []
    for b in range(batch["image"].shape[0]):
        T_true = batch["T_cam_cloud"][b].numpy()
        T_cand, target, dist = stage2_candidates(T_true, rng, cfg, with_distance=True)
        f, h, w = out["F2d"][b].shape
        cam = PinholeCamera(w, h, batch["K_feat"][b].numpy())
        volume = PoseCostVolume(batch["points"][b].cpu(), cam, out["F2d"][b].cpu(), out["F3d"][b].cpu(),
                                out["y2d"][b].cpu(), out["y3d"][b].cpu(),
                                correlation=model.similarity.correlation,  # fs may be a DDP wrapper
                                differentiable=e2e)
        units = volume.volume(T_cand).to(batch["image"].device)  # (M, C, h, w)
        scores = fs(units)[None]  # (1, M)
        l = similarity_ce(scores, torch.tensor([target], device=scores.device))
        ces.append(l["similarity_ce"])
        tops.append(l["similarity_top1"])
        exps.append(expected_distance(scores, torch.as_tensor(dist, device=scores.device)[None]))
    ce = torch.stack(ces).mean()
    expd = torch.stack(exps).mean()
    loss = ce + cfg.fs_expected_weight * expd if cfg.fs_expected_weight else ce
    losses = {"similarity_ce": ce, "similarity_top1": torch.stack(tops).mean(), "expected_distance": expd.detach()}
    if e2e and cfg.fs_stage1_weight > 0:
        s1 = stage1_losses(model, batch, cfg, out=out)
        loss = loss + cfg.fs_stage1_weight * s1["loss"]
        losses.update(circle=s1["circle"].detach(), focal=s1["focal"].detach())
    losses["loss"] = loss
    return losses


# ----------------------------------------------------------------------------------------------------- checkpoints
def save_checkpoint(path: str | Path, model: MaFreeI2P, cfg: TrainConfig, optimizer: torch.optim.Optimizer | None,
                    stage: int, epoch: int, step_in_epoch: int, global_step: int, history: list[dict]) -> Path:
    """Atomic write of a weights_only-loadable checkpoint."""
    ckpt = {"format": CHECKPOINT_FORMAT, "model_config": model.cfg.to_dict(), "train_config": cfg.to_dict(),
            "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
            "optimizer": optimizer.state_dict() if optimizer is not None else {},
            "stage": int(stage), "epoch": int(epoch), "step_in_epoch": int(step_in_epoch),
            "global_step": int(global_step), "torch_rng": torch.get_rng_state(), "history": list(history)}
    with atomic_path(path) as tmp:
        torch.save(ckpt, tmp)
    return Path(path)


def export_checkpoint(src: str | Path, dst: str | Path) -> Path:
    """Copy a checkpoint without the optimiser state (the shipped form), atomically."""
    ckpt = read_checkpoint(src)
    ckpt["optimizer"] = {}
    with atomic_path(dst) as tmp:
        torch.save(ckpt, tmp)
    return Path(dst)


def average_checkpoints(srcs: list[str | Path], dst: str | Path) -> Path:
    """Write the element-wise mean of checkpoints' floating-point weights (a model soup: fine-tunes of one starting
    point averaged) atomically, without optimiser state; everything else comes from the first. InputError unless
    all share one model config and one set of weight names and shapes."""
    if len(srcs) < 2:
        raise ValueError("average_checkpoints needs at least two checkpoints")
    ckpts = [read_checkpoint(p) for p in srcs]
    first = ckpts[0]
    for path, ck in zip(srcs[1:], ckpts[1:]):
        if ck["model_config"] != first["model_config"]:
            raise InputError(path, f"its model config differs from {srcs[0]}'s: weights of different networks "
                                   "cannot be averaged")
        shapes = {k: tuple(v.shape) for k, v in ck["model"].items()}
        if shapes != {k: tuple(v.shape) for k, v in first["model"].items()}:
            raise InputError(path, f"its weight names or shapes differ from {srcs[0]}'s")
    out = dict(first, optimizer={}, model={})
    for k, v in first["model"].items():
        if v.is_floating_point():  # weights and BatchNorm statistics; integer counters stay the first's
            out["model"][k] = torch.stack([ck["model"][k].double() for ck in ckpts]).mean(0).to(v.dtype)
        else:
            out["model"][k] = v.clone()
    out["history"] = list(first.get("history", [])) + [{"averaged": [str(p) for p in srcs]}]
    with atomic_path(dst) as tmp:
        torch.save(out, tmp)
    return Path(dst)


def _lr_at(cfg: TrainConfig, epoch: int) -> float:
    return cfg.lr * cfg.lr_decay ** (epoch // max(1, cfg.lr_step_epochs))


def _make_optimizer(model: MaFreeI2P, stage: int, cfg: TrainConfig) -> torch.optim.Optimizer:
    """Adam over the stage's trainable parameters; in an end-to-end stage 2 the backbone and heads form a second
    group at ``fs_backbone_lr_scale`` x the learning rate (its ``lr_scale``, applied by ``_set_lr``)."""
    fs_ids = {id(p) for p in model.similarity.parameters()}
    groups = [{"params": [p for p in model.parameters() if p.requires_grad and (stage == 1 or id(p) in fs_ids)],
               "lr_scale": 1.0}]
    if stage == 2 and cfg.fs_train_backbone:
        groups.append({"params": [p for p in model.parameters() if p.requires_grad and id(p) not in fs_ids],
                       "lr_scale": cfg.fs_backbone_lr_scale})
    return torch.optim.Adam(groups, lr=cfg.lr, weight_decay=cfg.weight_decay)


def _set_lr(opt: torch.optim.Optimizer, cfg: TrainConfig, epoch: int) -> None:
    for g in opt.param_groups:
        g["lr"] = _lr_at(cfg, epoch) * g.get("lr_scale", 1.0)


def _set_stage(model: MaFreeI2P, stage: int, cfg: TrainConfig | None = None) -> list[torch.nn.Parameter]:
    """Freeze what the stage does not train (nothing in an end-to-end stage 2); returns the trainable parameters."""
    everything = stage == 1 or (stage == 2 and cfg is not None and cfg.fs_train_backbone)
    for p in model.parameters():
        p.requires_grad_(everything)
    for p in model.similarity.parameters():
        p.requires_grad_(stage == 2)
    return [p for p in model.parameters() if p.requires_grad]


def _allreduce_grads(params: list[torch.nn.Parameter], rt: Runtime) -> None:
    """Average the gradients over processes by hand: the end-to-end stage 2 calls the backbone and F_s as separate
    modules, so one DistributedDataParallel wrapper would not see the whole forward pass."""
    for p in params:
        if p.grad is None:  # every process must join every all_reduce, in the same order
            p.grad = torch.zeros_like(p)
        dist.all_reduce(p.grad)
        p.grad /= rt.world


def _reduce_mean(x: float, rt: Runtime) -> float:
    if rt.world == 1:
        return x
    t = torch.tensor([x], dtype=torch.float64, device=rt.device)
    dist.all_reduce(t)
    return float(t.item()) / rt.world


# ------------------------------------------------------------------------------------------------------------ train
def load_init(model: MaFreeI2P, path: str | Path, say: Callable[[str], None] = lambda s: None) -> tuple[dict, bool]:
    """Load ``--init`` weights into ``model``; returns (the checkpoint, whether F_s was loaded too).

    The model configs must match, except that F_s may have a new shape: then the backbone and heads are loaded and
    F_s keeps its fresh initialisation (stage 2 trains it anyway). Two exceptions: a checkpoint without the
    correlation input into a config with it loads F_s too, the new input channel at zero weight; and a stride-4
    checkpoint into a stride-2 config loads everything, the new pyramid level starting as a plain upsampling."""
    src = read_checkpoint(path)
    src_cfg = ModelConfig.from_dict(src["model_config"], f"{path}:model_config")
    if src_cfg == model.cfg:
        model.load_state_dict(src["model"])
        return src, True
    if src_cfg.feature_stride == 4 and model.cfg.feature_stride == 2 \
            and dataclasses.replace(src_cfg, feature_stride=2) == model.cfg:
        missing, unexpected = model.load_state_dict(src["model"], strict=False)
        if unexpected or any(not k.startswith(("backbone.fpn.lat2.", "backbone.fpn.smooth2.")) for k in missing):
            raise InputError(path, f"--init weights do not fit the stride-2 network (missing {missing[:3]}, "
                                   f"unexpected {unexpected[:3]})")
        say(f"--init {path}: all weights loaded; the new 1/2-scale pyramid level starts as an upsampling")
        return src, True
    if dataclasses.replace(src_cfg, fs_channels=model.cfg.fs_channels, fs_strides=model.cfg.fs_strides,
                           fs_correlation=model.cfg.fs_correlation) != model.cfg:
        raise InputError(path, "--init checkpoint's model config differs from --config's (beyond F_s)")
    state = {k: v for k, v in src["model"].items() if not k.startswith("similarity.")}
    if dataclasses.replace(src_cfg, fs_correlation=model.cfg.fs_correlation) == model.cfg and model.cfg.fs_correlation:
        # F_s gains the correlation input: keep the trained F_s and give the new channel zero weight, so the run
        # starts from exactly the old scorer and learns how much to use it
        fs = {k: v for k, v in src["model"].items() if k.startswith("similarity.")}
        w = fs["similarity.first.weight"]  # (c1, 2f + 2, 1, 1)
        fs["similarity.first.weight"] = torch.cat([w, torch.zeros_like(w[:, :1])], dim=1)  # (c1, 2f + 3, 1, 1)
        model.load_state_dict({**state, **fs})
        say(f"--init {path}: backbone, heads and F_s loaded; F_s's new correlation channel starts at zero weight")
        return src, True
    model.load_state_dict({**model.state_dict(), **state})
    say(f"--init {path}: backbone and heads loaded; F_s has a new shape and starts fresh")
    return src, False


def _step(model: MaFreeI2P, module: torch.nn.Module, batch: dict, cfg: TrainConfig, st: int, rng, opt,
          sync_params, rt) -> dict:
    """One optimiser step of stage ``st`` on a batch already on the device: its losses. ``sync_params``: all-reduce
    these gradients by hand (stage 2 with the backbone under DDP), None: DDP (or one process) does it."""
    if st == 1:
        model.train()
        losses = stage1_losses(module, batch, cfg)
    else:
        module.train()
        losses = stage2_losses(model, module, batch, cfg, rng)
    opt.zero_grad(set_to_none=True)
    losses["loss"].backward()
    if sync_params is not None:
        _allreduce_grads(sync_params, rt)
    opt.step()
    return losses


def _begin(model: MaFreeI2P, cfg: TrainConfig, rt, out_dir: Path, resume: bool, init, say) -> tuple:
    """Where a run starts: (stage, epoch, step_in_epoch, global_step, history, optimiser state, torch RNG state),
    from ``out_dir/last.pt`` when resuming (its weights loaded into ``model``), else a new run (``init``'s weights
    when given; config.yaml written)."""
    last = out_dir / "last.pt"
    stage, epoch, step_in_epoch, global_step, history = 1, 0, 0, 0, []
    opt_state, rng_state = None, None
    if resume:
        if not last.is_file():
            raise InputError(last, "nothing to resume (no last.pt in --out)")
        ckpt = read_checkpoint(last)
        saved = TrainConfig.from_dict(ckpt["train_config"], f"{last}:train_config")
        if saved.model != cfg.model:
            raise InputError(last, "checkpoint model config differs from --config; resume with the same config")
        model.load_state_dict(ckpt["model"])
        stage, epoch, step_in_epoch = ckpt["stage"], ckpt["epoch"], ckpt["step_in_epoch"]
        global_step, history = ckpt["global_step"], list(ckpt["history"])
        opt_state = ckpt["optimizer"]
        rng_state = ckpt["torch_rng"]
        say(f"resuming stage {stage} epoch {epoch} step {step_in_epoch} (global step {global_step})")
    else:
        if init is not None:
            src, fs_loaded = load_init(model, init, say)
            history = [{"init": str(init), "init_global_step": int(src.get("global_step", 0)), "init_fs": fs_loaded}]
        if rt.main:
            out_dir.mkdir(parents=True, exist_ok=True)
            cfg.save(out_dir / "config.yaml")
    return stage, epoch, step_in_epoch, global_step, history, opt_state, rng_state


def training_pairs(cfg: TrainConfig, data_root: str | Path, real_root: str | Path | None = None):
    """The training split of ``data_root`` (KITTI Odometry layout or rig folders), mixed with the training frames of
    the rig folders ``real_root`` at ``cfg.real_fraction`` (``data.mix.MixedPairs``) when given. InputError when
    either side has no training pairs, or when ``real_root`` comes without a real_fraction."""
    cache = cfg.cache_frames and cfg.num_workers == 0
    base = PairDataset(data_root, cfg.data, "train", cache=cache)
    if real_root is None:
        return base
    if cfg.real_fraction <= 0:
        raise InputError(real_root, "real pairs given but real_fraction is 0 (set it in the config or with "
                                    "--real-fraction)")
    real = PairDataset(real_root, cfg.data, "train", cache=cache)
    return MixedPairs(base, real, cfg.real_fraction)


def train(cfg: TrainConfig, data_root: str | Path, out_dir: str | Path, resume: bool = False,
          progress: bool = True, log: Callable[[str], None] | None = None,
          max_steps: int | None = None, init: str | Path | None = None,
          real_root: str | Path | None = None) -> dict:
    """Run (or continue) both stages; returns {"final": path, "history": [...]}.

    ``max_steps`` stops after that many optimiser steps in this call (tests; a later ``resume`` continues).
    ``init``: start a new run from that checkpoint's weights (fine-tuning; same model config, fresh optimiser).
    ``real_root``: rig folders whose training frames make ``cfg.real_fraction`` of the pairs (``training_pairs``)."""
    from tqdm import tqdm

    out_dir = Path(out_dir)
    rt = setup_runtime(cfg.device)
    say = log or (lambda s: print(s, file=sys.stderr, flush=True))
    last = out_dir / "last.pt"
    torch.manual_seed(cfg.seed + 1000 * rt.rank)
    model = MaFreeI2P(cfg.model)
    stage, epoch, step_in_epoch, global_step, history, opt_state, rng_state = _begin(model, cfg, rt, out_dir,
                                                                                     resume, init, say)
    model.to(rt.device)

    dataset = training_pairs(cfg, data_root, real_root)
    dataset[0]  # fail here, with a clean InputError, on a dataset the protocol cannot use
    n_steps_1 = cfg.steps_per_epoch or max(1, len(dataset) // (cfg.batch_size * rt.world))
    steps_done_this_call = 0
    if rng_state is not None:
        torch.set_rng_state(rng_state)  # after the dataset check above, so a resumed run draws what the original did

    for st in (1, 2):
        if st < stage:
            continue
        n_epochs = cfg.stage1_epochs if st == 1 else cfg.stage2_epochs
        n_steps = n_steps_1 if st == 1 or not cfg.stage2_steps_per_epoch else cfg.stage2_steps_per_epoch
        params = _set_stage(model, st, cfg)
        module: torch.nn.Module = model if st == 1 else model.similarity
        manual_sync = rt.world > 1 and st == 2 and cfg.fs_train_backbone
        if rt.world > 1 and not manual_sync:
            module = torch.nn.parallel.DistributedDataParallel(
                module, device_ids=[rt.device.index] if rt.device.type == "cuda" else None)
        opt = _make_optimizer(model, st, cfg)
        if opt_state and st == stage:
            opt.load_state_dict(opt_state)
        ep0 = epoch if st == stage else 0
        for ep in range(ep0, n_epochs):
            _set_lr(opt, cfg, ep)
            skip = step_in_epoch if (st == stage and ep == ep0) else 0
            sampler = EpochSampler(len(dataset), cfg.seed + 7919 * st, ep, rt.rank, rt.world,
                                   n_steps * cfg.batch_size, skip * cfg.batch_size)
            loader = torch.utils.data.DataLoader(dataset, batch_size=cfg.batch_size, sampler=sampler,
                                                 num_workers=cfg.num_workers, collate_fn=collate,
                                                 generator=torch.Generator().manual_seed(
                                                     cfg.seed * 1009 + st * 101 + ep * 7 + skip))
            rng = np.random.default_rng([cfg.seed, st, ep, skip, rt.rank])
            sums: dict[str, float] = {}
            count = 0
            bar = tqdm(loader, total=n_steps, initial=skip, desc=f"stage {st} epoch {ep + 1}/{n_epochs}",
                       disable=not (progress and rt.main), dynamic_ncols=True, file=sys.stderr,
                       mininterval=0.1 if sys.stderr.isatty() else 30.0)  # a log file gets a line every 30 s
            step = skip
            t0 = time.time()
            for batch in bar:
                losses = _step(model, module, batch_to_device(batch, rt.device), cfg, st, rng, opt,
                               params if manual_sync else None, rt)
                step += 1
                global_step += 1
                steps_done_this_call += 1
                count += 1
                for k, v in losses.items():
                    sums[k] = sums.get(k, 0.0) + float(v.detach())
                bar.set_postfix({k: f"{sums[k] / count:.3f}" for k in ("loss", "circle", "focal", "similarity_ce",
                                                                        "expected_distance", "similarity_top1")
                                 if k in sums},
                                refresh=False)
                if rt.main and (step % cfg.checkpoint_every == 0):
                    save_checkpoint(last, model, cfg, opt, st, ep, step, global_step, history)
                if max_steps is not None and steps_done_this_call >= max_steps:
                    if rt.main:
                        save_checkpoint(last, model, cfg, opt, st, ep, step, global_step, history)
                    bar.close()
                    return {"final": None, "history": history, "stopped": True, "last": str(last)}
            bar.close()
            means = {k: _reduce_mean(v / max(count, 1), rt) for k, v in sums.items()}
            rec = {"stage": st, "epoch": ep + 1, "steps": count, "seconds": round(time.time() - t0, 1),
                   "lr": _lr_at(cfg, ep), **{k: round(v, 5) for k, v in means.items()}}
            history.append(rec)
            if rt.main:
                say("epoch " + " ".join(f"{k}={v}" for k, v in rec.items()))
                nxt = (st, ep + 1, 0) if ep + 1 < n_epochs else (st + 1, 0, 0)
                save_checkpoint(last, model, cfg, opt if nxt[0] == st else None, *nxt, global_step, history)
        if rt.main and st == 1:
            save_checkpoint(out_dir / "stage1.pt", model, cfg, None, 2, 0, 0, global_step, history)
        stage, epoch, step_in_epoch, opt_state = st + 1, 0, 0, None
    final = out_dir / "final.pt"
    if rt.main:
        save_checkpoint(final, model, cfg, None, 3, 0, 0, global_step, history)
        say(f"wrote {final}")
    if rt.world > 1:
        dist.barrier()
    return {"final": str(final), "history": history, "stopped": False, "last": str(last)}


# ------------------------------------------------------------------------------------------- retrieval with a model
def scorer_from_model(model: MaFreeI2P, **kwargs):
    """The engine's learned scorer (``CostVolumeScorer``) over a MaFreeI2P: its ``features`` and its F_s."""
    model.eval()
    return CostVolumeScorer(model.features, model.similarity, **kwargs)


def scorer_from_checkpoint(path: str | Path, device: str = "cpu", **kwargs):
    """``CostVolumeScorer`` from a checkpoint written by ``calib-app train`` (kwargs go to CostVolumeScorer)."""
    return scorer_from_model(load_model(path, device), **kwargs)


def sample_frame(sample: dict):
    """A protocol item -> the engine's Frame (the cloud in its own frame, the cropped image and its camera)."""
    img = (sample["image"].permute(1, 2, 0).numpy() * 255.0).round().astype(np.uint8)  # (h, w, 3)
    cam = PinholeCamera(img.shape[1], img.shape[0], sample["K"].numpy())
    return Frame(points=sample["points"].numpy(), image=img, camera=cam)


def evaluate_retrieval(scorer, dataset, schedule: str = "paper", limit: int | None = None,
                       n_iterations: int | None = None, progress: bool = False) -> dict:
    """Retrieve every pair of ``dataset`` (a PairDataset) from its T_cam_cloud_init with ``schedule``.

    Returns registration_summary (RR, RTE, RRE mean/std over successes, 5 m / 10 deg) plus per-pair arrays
    "T_pred" (n, 4, 4) and "T_gt" (n, 4, 4) and "seconds_per_pair"."""
    from tqdm import tqdm

    n = len(dataset) if limit is None else min(limit, len(dataset))
    preds, gts = [], []
    t0 = time.time()
    for i in tqdm(range(n), disable=not progress, desc="retrieve", file=sys.stderr):
        s = dataset[i]
        trace = retrieve(scorer, sample_frame(s), s["T_cam_cloud_init"].numpy(), schedule, n_iterations=n_iterations)
        preds.append(trace.T_final)
        gts.append(s["T_cam_cloud"].numpy())
    T_pred, T_gt = np.stack(preds), np.stack(gts)
    out = registration_summary(T_pred, T_gt)
    out.update(T_pred=T_pred, T_gt=T_gt, seconds_per_pair=(time.time() - t0) / max(n, 1))
    return out
