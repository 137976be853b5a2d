"""Training: one step lowers each stage's loss, checkpoints load with weights_only and resume exactly, the CLI."""

import numpy as np
import pytest
import torch

from calib_app.cli import main
from calib_app.data import make_dataset, protocol_config
from calib_app.data.kitti import write_toy_dataset
from calib_app.errors import InputError
from calib_app.mafree.model import MaFreeI2P, ModelConfig, load_model
from calib_app.train import (
    TrainConfig,
    average_checkpoints,
    collate,
    export_checkpoint,
    load_init,
    save_checkpoint,
    stage1_losses,
    stage2_candidates,
    stage2_losses,
    train,
    training_pairs,
)

TINY = ModelConfig(feat_dim=8, image_channels=(8, 8, 16, 16), point_channels=(8, 16, 16), knn=8, attn_dim=16,
                   attn_heads=2, attn_layers=1)


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return write_toy_dataset(tmp_path_factory.mktemp("toy"), sequences=2, frames=2, seed=1, n_points=3000)


def tiny_cfg(**kw):
    data = protocol_config("paper", "small", num_points=1024, train_sequences=(0, 1), test_sequences=(1,))
    base = dict(model=TINY, data=data, stage1_epochs=1, stage2_epochs=1, batch_size=2, steps_per_epoch=2,
                circle_samples=64, fs_max_candidates=27, num_workers=0, checkpoint_every=1, device="cpu")
    base.update(kw)
    return TrainConfig(**base)


def test_one_stage1_step_lowers_the_loss_on_a_fixed_batch(toy):
    cfg = tiny_cfg()
    ds = make_dataset(toy, "paper", "small", split="test", num_points=1024, test_sequences=(1,))
    batch = collate([ds[0], ds[1]])
    torch.manual_seed(0)
    model = MaFreeI2P(TINY).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    before = stage1_losses(model, batch, cfg, torch.Generator().manual_seed(0))
    assert {"circle_2d", "circle_3d", "circle", "focal_2d", "focal_3d", "focal", "loss"} <= set(before)
    opt.zero_grad()
    before["loss"].backward()
    opt.step()
    after = stage1_losses(model, batch, cfg, torch.Generator().manual_seed(0))
    assert float(after["loss"].detach()) < float(before["loss"].detach())


def test_stage2_candidates_contain_the_truth_and_a_step_lowers_ce(toy):
    cfg = tiny_cfg()
    rng = np.random.default_rng(0)
    T_true = np.eye(4)
    T_true[:3, 3] = (1.0, 0.0, -2.0)
    for _ in range(20):
        T, target = stage2_candidates(T_true, rng, cfg)
        assert T.shape == (27, 4, 4) and 0 <= target < 27
        d = np.linalg.norm(T[:, :3, 3] - T_true[:3, 3], axis=1)
        assert d[target] <= np.sort(d)[min(3, len(d) - 1)] + 1e-9  # the target is among the nearest
    assert_one_stage2_step_lowers_ce(toy, cfg)


def test_stage2_distances_and_the_expected_distance_term(toy):
    cfg = tiny_cfg()
    T_true = np.eye(4)
    T, target, d = stage2_candidates(T_true, np.random.default_rng(3), cfg, with_distance=True)
    T2, target2 = stage2_candidates(T_true, np.random.default_rng(3), cfg)  # the same draw without distances
    np.testing.assert_array_equal(T, T2)
    assert target == target2 == int(np.argmin(d)) and d.shape == (len(T),) and np.all(d >= 0)
    ds = make_dataset(toy, "paper", "small", split="test", num_points=1024, test_sequences=(1,))
    batch = collate([ds[0]])
    torch.manual_seed(0)
    model = MaFreeI2P(cfg.model)
    plain = stage2_losses(model, model.similarity, batch, cfg, np.random.default_rng(1))
    both = stage2_losses(model, model.similarity, batch, cfg.replace(fs_expected_weight=0.5), np.random.default_rng(1))
    plain, both = ({k: float(v.detach()) for k, v in losses.items()} for losses in (plain, both))  # values only
    assert float(plain["loss"]) == pytest.approx(float(plain["similarity_ce"]))
    assert float(both["loss"]) == pytest.approx(float(both["similarity_ce"]) + 0.5 * float(both["expected_distance"]),
                                                rel=1e-6)
    assert float(both["expected_distance"]) > 0


def test_level_bias_draws_the_late_levels_more_often():
    from calib_app.retrieval.schedule import load_schedule
    from calib_app.train import training_level

    steps = [lv.trans_range_m[0] for lv in load_schedule("paper").levels]

    def counts(bias):  # how often each paper level is drawn (ranges unjittered, so a level is its range)
        rng = np.random.default_rng(0)
        drawn = [training_level(rng, ("paper",), 0.0, bias).trans_range_m[0] for _ in range(3000)]
        return np.array([np.isclose(drawn, r).sum() for r in steps])

    uniform, late = counts(0.0), counts(1.5)
    assert uniform.sum() == late.sum() == 3000
    assert abs(uniform[-1] - uniform[0]) < 120  # ~333 each
    expected_ratio = np.exp(1.5)  # last / first level
    assert 0.75 * expected_ratio < late[-1] / late[0] < 1.3 * expected_ratio
    assert np.all(np.diff(late[::2]) > 0)  # rising with the level


def test_end_to_end_stage2_trains_the_backbone_through_the_cost_volume(toy):
    from calib_app.train import _make_optimizer, _set_lr, _set_stage

    ds = make_dataset(toy, "paper", "small", split="test", num_points=1024, test_sequences=(1,))
    batch = collate([ds[0]])

    def step(cfg):
        torch.manual_seed(0)
        model = MaFreeI2P(cfg.model)
        _set_stage(model, 2, cfg)
        opt = _make_optimizer(model, 2, cfg)
        _set_lr(opt, cfg, 0)
        backbone = {n: p.detach().clone() for n, p in model.named_parameters() if not n.startswith("similarity.")}
        before = stage2_losses(model, model.similarity, batch, cfg, np.random.default_rng(1))
        opt.zero_grad()
        before["loss"].backward()
        reached = [n for n, p in model.named_parameters()
                   if n in backbone and p.grad is not None and float(p.grad.abs().sum()) > 0]
        opt.step()
        after = stage2_losses(model, model.similarity, batch, cfg, np.random.default_rng(1))
        moved = [n for n, p in model.named_parameters() if n in backbone and not torch.equal(p.detach(), backbone[n])]
        values = [{k: float(v.detach()) for k, v in losses.items()} for losses in (before, after)]
        return opt, *values, reached, moved

    e2e = tiny_cfg(fs_train_backbone=True, fs_stage1_weight=0.1, fs_backbone_lr_scale=0.5)
    opt, before, after, reached, moved = step(e2e)
    assert [g["lr"] for g in opt.param_groups] == [pytest.approx(e2e.lr), pytest.approx(0.5 * e2e.lr)]
    assert {"circle", "focal"} <= set(before)
    total = float(before["similarity_ce"]) + 0.1 * (float(before["circle"]) + float(before["focal"]))
    assert float(before["loss"]) == pytest.approx(total, rel=1e-5)
    # the similarity loss reaches both branches (image stem and point encoder) and the step lowers the loss
    assert any(n.startswith("backbone.image.") for n in reached), reached
    assert any(n.startswith("backbone.points.") for n in reached), reached
    assert moved and float(after["loss"]) < float(before["loss"])
    # the seed's stage 2: the backbone gets no gradient and does not move
    opt, before, after, reached, moved = step(tiny_cfg())
    assert len(opt.param_groups) == 1 and not reached and not moved and "circle" not in before
    with pytest.raises(ValueError, match="fs_backbone_lr_scale"):
        tiny_cfg(fs_backbone_lr_scale=0.0)


def assert_one_stage2_step_lowers_ce(toy, cfg):
    ds = make_dataset(toy, "paper", "small", split="test", num_points=1024, test_sequences=(1,),
                      feature_stride=cfg.data.feature_stride)
    batch = collate([ds[0]])
    torch.manual_seed(0)
    model = MaFreeI2P(cfg.model)
    fs = model.similarity
    opt = torch.optim.Adam(fs.parameters(), lr=1e-3)
    before = stage2_losses(model, fs, batch, cfg, np.random.default_rng(1))
    opt.zero_grad()
    before["loss"].backward()
    opt.step()
    after = stage2_losses(model, fs, batch, cfg, np.random.default_rng(1))
    assert float(after["similarity_ce"].detach()) < float(before["similarity_ce"].detach())


def test_checkpoint_weights_only_and_exact_resume(toy, tmp_path):
    cfg = tiny_cfg(stage1_epochs=2, steps_per_epoch=2)
    full = train(cfg, toy, tmp_path / "full", progress=False, log=lambda s: None)
    assert full["final"] and not full["stopped"]
    # a run killed after 3 steps (stage 1, epoch 2, step 1) then resumed
    part = train(cfg, toy, tmp_path / "part", progress=False, log=lambda s: None, max_steps=3)
    assert part["stopped"]
    ck = torch.load(tmp_path / "part" / "last.pt", weights_only=True)
    assert (ck["stage"], ck["epoch"], ck["step_in_epoch"], ck["global_step"]) == (1, 1, 1, 3)
    assert ck["optimizer"]["state"] and ck["model_config"]["feat_dim"] == 8
    assert int(next(iter(ck["optimizer"]["state"].values()))["step"]) == 3
    done = train(cfg, toy, tmp_path / "part", resume=True, progress=False, log=lambda s: None)
    a = torch.load(full["final"], weights_only=True)
    b = torch.load(done["final"], weights_only=True)
    assert a["global_step"] == b["global_step"] == 2 * 2 + 2
    for k in a["model"]:
        assert torch.allclose(a["model"][k].float(), b["model"][k].float(), atol=1e-5), k
    assert [h["epoch"] for h in b["history"]] == [1, 2, 1]
    shipped = export_checkpoint(done["final"], tmp_path / "ship.pt")
    assert torch.load(shipped, weights_only=True)["optimizer"] == {}
    assert isinstance(load_model(shipped), MaFreeI2P)
    # fine-tuning: a new run that starts from the shipped weights
    ft = train(cfg, toy, tmp_path / "ft", progress=False, log=lambda s: None, max_steps=1, init=shipped)
    assert ft["stopped"]
    assert torch.load(tmp_path / "ft" / "last.pt", weights_only=True)["history"][0]["init"] == str(shipped)
    # a new F_s shape: the backbone and heads come from --init, F_s starts fresh; any other change is refused
    src = torch.load(shipped, weights_only=True)["model"]
    wide = MaFreeI2P(cfg.model.replace(fs_channels=(8, 8, 8, 8, 8, 8, 8, 8, 16)))
    fresh_fs = {k: v.clone() for k, v in wide.state_dict().items() if k.startswith("similarity.")}
    _, fs_loaded = load_init(wide, shipped)
    assert fs_loaded is False
    for k, v in wide.state_dict().items():
        want = fresh_fs[k] if k.startswith("similarity.") else src[k]
        assert torch.equal(v, want), k
    same = MaFreeI2P(cfg.model)
    assert load_init(same, shipped)[1] is True
    assert all(torch.equal(v, src[k]) for k, v in same.state_dict().items())
    with pytest.raises(InputError, match="beyond F_s"):
        load_init(MaFreeI2P(cfg.model.replace(knn=3)), shipped)


def test_cli_train_bad_inputs_exit_2(toy, tmp_path, capsys):
    assert main(["train", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "no such dataset folder" in capsys.readouterr().err
    assert main(["train", "--data", str(toy), "--out", str(tmp_path / "o"), "--resume"]) == 2
    assert "nothing to resume" in capsys.readouterr().err
    assert main(["train", "--config", str(tmp_path / "missing.yaml"), "--data", str(toy), "--out", "x"]) == 2
    (tmp_path / "bad.yaml").write_text("stage1_epochz: 3\n")
    assert main(["train", "--config", str(tmp_path / "bad.yaml"), "--data", str(toy), "--out", "x"]) == 2
    assert "unknown key" in capsys.readouterr().err
    assert main(["train", "--print-config"]) == 0
    assert "stage1_epochs" in capsys.readouterr().out


def real_cfg(**kw):
    """tiny_cfg on the real rigs' default time split, images scaled to a 180 px focal length."""
    data = protocol_config("paper", "small", num_points=1024, focal_px=180.0, train_sequences=(0, 1),
                           test_sequences=(1,))
    return tiny_cfg(data=data, real_fraction=0.5, **kw)


def test_a_stage1_step_on_real_training_pairs_lowers_the_loss(toy, real_rigs):
    cfg = real_cfg()
    mixed = training_pairs(cfg, toy, real_rigs)
    real = [j for j in range(len(mixed)) if mixed.locate(j)[0] == 1][:2]
    items = [mixed[j] for j in real]
    assert {it["source"] for it in items} == {"real"}
    assert {it["sequence"] for it in items} <= {"kitti_raw_2011_09_26", "nuscenes_scene-0523"}  # training rigs
    batch = collate(items)
    torch.manual_seed(0)
    model = MaFreeI2P(TINY).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    before = stage1_losses(model, batch, cfg, torch.Generator().manual_seed(0))
    for _ in range(2):
        opt.zero_grad()
        stage1_losses(model, batch, cfg, torch.Generator().manual_seed(0))["loss"].backward()
        opt.step()
    after = stage1_losses(model, batch, cfg, torch.Generator().manual_seed(0))
    assert float(after["loss"].detach()) < float(before["loss"].detach())


def test_train_with_real_pairs_runs_resumes_and_refuses_a_zero_fraction(toy, real_rigs, tmp_path, capsys):
    cfg = real_cfg(steps_per_epoch=1, stage2_epochs=0)
    out = train(cfg, toy, tmp_path / "r", progress=False, log=lambda s: None, real_root=real_rigs)
    assert out["final"] and torch.load(out["final"], weights_only=True)["train_config"]["real_fraction"] == 0.5
    with pytest.raises(InputError, match="real_fraction is 0"):
        training_pairs(cfg.replace(real_fraction=0.0), toy, real_rigs)
    assert main(["train", "--data", str(toy), "--real", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "--real" in capsys.readouterr().err
    assert main(["train", "--data", str(toy), "--real", str(real_rigs), "--real-fraction", "1.5",
                 "--out", str(tmp_path / "o")]) == 2
    assert "real_fraction" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def _ddp_worker(rank, world, port, cfg_dict, data, out):
    import os

    os.environ.update(WORLD_SIZE=str(world), RANK=str(rank), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    torch.set_num_threads(1)
    train(TrainConfig.from_dict(cfg_dict), data, out, progress=False, log=lambda s: None)
    torch.distributed.destroy_process_group()


def _spawn_ddp(cfg: TrainConfig, data, out) -> None:
    """Train ``cfg`` in 2 processes joined as torchrun would (env vars, a free local port)."""
    import socket

    import torch.multiprocessing as mp

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mp.spawn(_ddp_worker, args=(2, port, cfg.to_dict(), str(data), str(out)), nprocs=2, join=True)


@pytest.mark.slow
@pytest.mark.parametrize("end_to_end", [False, True])
def test_ddp_two_processes_on_cpu(toy, tmp_path, end_to_end):
    _spawn_ddp(tiny_cfg(steps_per_epoch=1, fs_train_backbone=end_to_end, fs_stage1_weight=0.1), toy,
               tmp_path / "ddp")
    ck = torch.load(tmp_path / "ddp" / "final.pt", weights_only=True)
    assert ck["global_step"] == 2
    s1 = torch.load(tmp_path / "ddp" / "stage1.pt", weights_only=True)["model"]
    stem = [k for k in s1 if k.startswith("backbone.image.") and k.endswith("weight")][0]
    # stage 2 moves the backbone only end to end (its gradients averaged by hand across the processes)
    assert torch.equal(ck["model"][stem], s1[stem]) != end_to_end


def test_init_into_the_correlation_input_keeps_the_scorer(toy, tmp_path):
    """A checkpoint without F_s's correlation input loaded into a config with it: every weight is kept, the new
    input channel starts at zero weight, so the new F_s scores every unit exactly as the old one did."""
    from calib_app.geometry.camera import PinholeCamera
    from calib_app.mafree.cost_volume import PoseCostVolume
    from calib_app.train import save_checkpoint

    cfg = tiny_cfg()
    torch.manual_seed(0)
    old = MaFreeI2P(TINY)
    path = save_checkpoint(tmp_path / "old.pt", old, cfg, None, 2, 1, 0, 4, [])
    new = MaFreeI2P(TINY.replace(fs_correlation=True))
    assert new.similarity.in_channels == old.similarity.in_channels + 1 == 2 * 8 + 3
    _, fs_loaded = load_init(new, path)
    assert fs_loaded is True
    w_new = new.state_dict()["similarity.first.weight"]
    assert torch.equal(w_new[:, :-1], old.state_dict()["similarity.first.weight"]) and not w_new[:, -1].any()
    rng = np.random.default_rng(0)
    cam = PinholeCamera(16, 8, np.array([[10.0, 0, 8], [0, 10.0, 4], [0, 0, 1]]))
    pts = rng.uniform([-3, -2, 2], [3, 2, 9], (300, 3))
    F2d, F3d = rng.normal(size=(8, 8, 16)), rng.normal(size=(300, 8))
    T = np.tile(np.eye(4), (4, 1, 1))
    T[:, 0, 3] = [0.0, 0.2, -0.3, 0.5]
    with torch.no_grad():
        s_old = old.similarity(PoseCostVolume(pts, cam, F2d, F3d).volume(T))
        s_new = new.similarity(PoseCostVolume(pts, cam, F2d, F3d, correlation=True).volume(T))
    torch.testing.assert_close(s_new, s_old)
    assert len(set(np.round(s_old.numpy(), 6))) > 1  # the scores differ between candidates: a real comparison


def test_init_stride_4_into_stride_2_and_the_stride_must_match_the_data(toy, tmp_path):
    """--init from a stride-4 checkpoint into a stride-2 config loads every weight (F_s included); a stage-2 step
    at the finer maps lowers CE; a config whose model and data strides differ is refused."""
    from calib_app.train import save_checkpoint

    cfg = tiny_cfg()
    torch.manual_seed(0)
    old = MaFreeI2P(TINY)
    path = save_checkpoint(tmp_path / "old.pt", old, cfg, None, 2, 1, 0, 4, [])
    new = MaFreeI2P(TINY.replace(feature_stride=2))
    _, fs_loaded = load_init(new, path)
    assert fs_loaded is True
    for k, v in old.state_dict().items():
        assert torch.equal(new.state_dict()[k], v), k
    cfg2 = tiny_cfg(model=TINY.replace(feature_stride=2), data=cfg.data.replace(feature_stride=2))
    assert_one_stage2_step_lowers_ce(toy, cfg2)
    with pytest.raises(ValueError, match="feature_stride"):
        tiny_cfg(model=TINY.replace(feature_stride=2))
    other = MaFreeI2P(TINY.replace(feature_stride=2, knn=4))
    with pytest.raises(InputError, match="differs"):
        load_init(other, path)


def test_stage2_step_with_the_correlation_input_lowers_ce(toy):
    assert_one_stage2_step_lowers_ce(toy, tiny_cfg(model=TINY.replace(fs_correlation=True)))


def test_average_checkpoints_is_the_elementwise_mean_and_refuses_other_networks(tmp_path):
    cfg = tiny_cfg()
    paths, states = [], []
    for seed in (0, 1, 2):
        torch.manual_seed(seed)
        m = MaFreeI2P(TINY)
        states.append({k: v.clone() for k, v in m.state_dict().items()})
        paths.append(save_checkpoint(tmp_path / f"{seed}.pt", m, cfg, None, 2, 1, 0, 10 + seed, []))
    out = average_checkpoints(paths, tmp_path / "soup.pt")
    ck = torch.load(out, weights_only=True)
    assert ck["optimizer"] == {} and ck["history"][-1] == {"averaged": [str(p) for p in paths]}
    for k, v in ck["model"].items():
        if v.is_floating_point():
            assert torch.allclose(v, sum(s[k] for s in states) / 3, atol=1e-6), k
        else:
            assert torch.equal(v, states[0][k]), k
    soup = load_model(out).state_dict()  # loads with weights_only into the stored config
    assert all(torch.equal(soup[k], v) for k, v in ck["model"].items())
    other = MaFreeI2P(TINY.replace(feat_dim=16))
    bad = save_checkpoint(tmp_path / "other.pt", other, cfg, None, 2, 1, 0, 1, [])
    with pytest.raises(InputError, match="model config differs"):
        average_checkpoints([paths[0], bad], tmp_path / "no.pt")
    assert not (tmp_path / "no.pt").exists()


# --------------------------------------------------------------------------------------------------------- CUDA
# The same training on a GPU. CI has none, so these run only where torch sees CUDA (`make test` on a GPU machine);
# on a machine without one the CUDA request itself must fail cleanly (last test).
needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")


@needs_cuda
def test_one_step_on_cuda_lowers_each_stage_loss(toy):
    from calib_app.train import batch_to_device

    cfg = tiny_cfg(device="cuda", fs_train_backbone=True, fs_stage1_weight=0.1)
    ds = make_dataset(toy, "paper", "small", split="test", num_points=1024, test_sequences=(1,))
    batch = batch_to_device(collate([ds[0], ds[1]]), "cuda")
    assert batch["image"].is_cuda and not batch["T_cam_cloud"].is_cuda  # the truth stays on the host
    torch.manual_seed(0)
    model = MaFreeI2P(TINY).cuda().train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    before = stage1_losses(model, batch, cfg, torch.Generator().manual_seed(0))
    assert before["loss"].is_cuda
    opt.zero_grad()
    before["loss"].backward()
    opt.step()
    after = stage1_losses(model, batch, cfg, torch.Generator().manual_seed(0))
    assert float(after["loss"].detach()) < float(before["loss"].detach())
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)  # end to end: F_s and the backbone through the cost volume
    before = stage2_losses(model, model.similarity, batch, cfg, np.random.default_rng(1))
    opt.zero_grad()
    before["loss"].backward()
    assert all(p.grad is None or p.grad.is_cuda for p in model.parameters())
    opt.step()
    after = stage2_losses(model, model.similarity, batch, cfg, np.random.default_rng(1))
    assert float(after["loss"].detach()) < float(before["loss"].detach())


@needs_cuda
@pytest.mark.slow
@pytest.mark.parametrize("end_to_end", [False, True])
def test_train_on_cuda_resumes_and_its_checkpoint_loads_on_the_cpu(toy, tmp_path, end_to_end):
    cfg = tiny_cfg(device="cuda", stage1_epochs=2, fs_train_backbone=end_to_end, fs_stage1_weight=0.1)
    full = train(cfg, toy, tmp_path / "full", progress=False, log=lambda s: None)
    assert train(cfg, toy, tmp_path / "part", progress=False, log=lambda s: None, max_steps=3)["stopped"]
    done = train(cfg, toy, tmp_path / "part", resume=True, progress=False, log=lambda s: None)
    a = torch.load(full["final"], weights_only=True, map_location="cpu")
    b = torch.load(done["final"], weights_only=True, map_location="cpu")
    assert a["global_step"] == b["global_step"] == 2 * 2 + 2
    for k in a["model"]:  # cuDNN need not be bit-exact, so close rather than equal
        assert torch.allclose(a["model"][k].float(), b["model"][k].float(), atol=1e-4), k
    assert all(np.isfinite(h["loss"]) for h in b["history"] if "loss" in h)
    # the GPU-trained network loads where there is no GPU (weights_only) and computes the same features there
    ds = make_dataset(toy, "paper", "small", split="test", num_points=1024, test_sequences=(1,))
    item = ds[0]
    with torch.no_grad():
        on_cpu = load_model(done["final"]).features(item["image"][None], item["points"])
        on_gpu = load_model(done["final"], "cuda").features(item["image"][None].cuda(), item["points"].cuda())
    for k in ("F2d", "F3d"):
        assert torch.allclose(on_cpu[k], on_gpu[k].cpu(), atol=1e-4), k


@pytest.mark.slow
@pytest.mark.skipif(torch.cuda.device_count() < 2, reason="needs two CUDA devices")
def test_ddp_two_processes_on_two_gpus(toy, tmp_path):
    _spawn_ddp(tiny_cfg(steps_per_epoch=1, device="cuda"), toy, tmp_path / "ddp")  # nccl, a GPU per LOCAL_RANK
    assert torch.load(tmp_path / "ddp" / "final.pt", weights_only=True)["global_step"] == 2


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is present")
def test_cli_train_on_cuda_without_a_gpu_exits_2_and_writes_nothing(toy, tmp_path, capsys):
    assert main(["train", "--data", str(toy), "--out", str(tmp_path / "o"), "--device", "cuda"]) == 2
    err = capsys.readouterr().err
    assert "CUDA is not available" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()
