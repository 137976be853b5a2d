import json

import numpy as np
import pytest
import torch

from calib_app.bench import BenchConfig, BenchSimilarity, conv_flops, format_report, run_bench, synthetic_scan
from calib_app.cli import main
from calib_app.mafree import native


def test_bench_similarity_has_10_convs_and_factored_hooks_match_forward():
    net = BenchSimilarity(10)
    assert sum(isinstance(m, torch.nn.Conv2d) for m in net.modules()) == 10
    x = torch.randn(3, 10, 40, 128)
    with torch.no_grad():
        w, b = net.first_layer_linear()
        z = torch.einsum("oc,mchw->mohw", w, x) + b[None, :, None, None]
        np.testing.assert_allclose(net.forward_after_first(z).numpy(), net(x).numpy(), rtol=1e-5, atol=1e-6)
    # 2 * Cin * Cout * k * k * Hout * Wout summed over the layers
    first = 2 * 10 * 8 * 40 * 128
    assert conv_flops(net, x, net) > first
    assert conv_flops(net, x, net) - conv_flops(net.forward_after_first, torch.zeros(1, 8, 40, 128), net) == first


def test_synthetic_scan_surrounds_the_sensor():
    pts = synthetic_scan(5000, seed=1)
    assert pts.shape == (5000, 3) and pts.dtype == np.float32
    az = np.arctan2(pts[:, 1], pts[:, 0])
    assert np.histogram(az, bins=8, range=(-np.pi, np.pi))[0].min() > 200
    assert np.linalg.norm(pts, axis=1).max() < 80


def test_bench_smoke_tiny_sizes(tmp_path):
    res = run_bench(BenchConfig(n_points=2000, f=4, image_size=(128, 40), scaling_points=(1000, 2000), repeats=2,
                                scaling_candidates=(81,), gemm_n=256))
    r = res["retrieval"]
    assert r["candidates"] == 9 * 729 and len(r["iterations"]) == 9 and r["runs"] == 2
    assert r["total_s"] > 0 and r["score_s"] > 0 and r["project_scatter_s"] > 0
    assert 0 < r["scoring_fraction_of_gemm"] and r["peak_rss_mb"] > 0
    for g in (res["gemm_before"], res["gemm_after"]):  # the bound is the faster of both matrix products
        assert g["gflops"] == max(g["matmul_gflops"], g["conv1x1_gflops"]) > 0
    assert r["gemm_gflops"] == max(res["gemm_before"]["gflops"], res["gemm_after"]["gflops"])
    assert "GEMM float32" in format_report(res) and "1x1 convolution" in format_report(res)
    assert res["model"]["scored_flops_per_unit"] > 0
    assert res["setup"]["fused_kernel"] == (native.library() is not None)  # which projection path was timed
    assert [row["points"] for row in res["scaling"]["points"]] == [1000, 2000]
    assert res["scaling"]["candidates"][0]["candidates"] == 81
    # the steered trajectory converges, so per-iteration costs are those of a real run
    assert r["final_error"]["rte_m"] < 0.5 and r["final_error"]["rre_geodesic_deg"] < 1.0
    json.dumps(res)


def test_bench_with_the_correlation_channel(tmp_path):
    res = run_bench(BenchConfig(n_points=1500, f=4, image_size=(128, 40), scaling_points=(), scaling_candidates=(),
                                repeats=1, gemm_n=128, correlation=True))
    assert res["setup"]["correlation"] is True and res["model"]["parameters"] == sum(
        p.numel() for p in BenchSimilarity(2 * 4 + 3).parameters())
    assert res["naive_vs_factored_last_level"]["naive"]["seconds"] > 0


def test_factored_and_materialised_scores_agree_with_the_correlation_channel():
    from calib_app.bench import T_CAM_LIDAR_BENCH, _frame_and_features, bench_camera
    from calib_app.mafree.scorers import CostVolumeScorer
    from calib_app.retrieval.sampling import sample_candidates
    from calib_app.retrieval.schedule import paper_schedule

    frame, feats = _frame_and_features(3000, 4, 0, bench_camera(128, 40))
    sim = BenchSimilarity(2 * 4 + 3, correlation=True)
    with torch.no_grad():
        sim.first.weight[:, -1] *= 50.0  # let the correlation input drive the scores
    T = sample_candidates(T_CAM_LIDAR_BENCH, paper_schedule().levels[-1]).T
    scores = []
    for factored in (True, False):
        sc = CostVolumeScorer(feats, sim, factored=factored, workers=2)
        scores.append(sc.score(sc.prepare(frame), T))
    assert np.ptp(scores[0]) > 5e-5  # a random net: small but real differences between candidates
    np.testing.assert_allclose(scores[0], scores[1], rtol=0, atol=1e-3 * np.ptp(scores[0]))


@pytest.mark.slow
def test_bench_command_writes_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--repeats", "1", "--points", "1500", "--f", "4", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["setup"]["points"] == 1500 and res["arguments"]["quick"] is True
    assert "GEMM" in capsys.readouterr().out


def test_bench_command_bad_inputs_exit_2(capsys):
    assert main(["bench", "--points", "5"]) == 2
    assert "--points: must be >= 100" in capsys.readouterr().err
    assert main(["bench", "--model", "no_such_module:make"]) == 2
    assert "cannot load the model factory" in capsys.readouterr().err


def test_calibrate_plans_and_bad_plans_exit_2(capsys):
    from calib_app.bench_calibrate import CalibrateBenchConfig, plan_config

    fast = plan_config("fast")
    assert (fast.method, fast.search, fast.start_hypothesis, fast.heading_flip) == ("auto", "fine", False, False)
    assert plan_config("default").start_hypothesis and plan_config("global").method == "learned"
    CalibrateBenchConfig(plans=("fast", "global")).check()
    assert main(["bench", "--calibrate", "fast,quick"]) == 2
    assert "unknown plan 'quick'" in capsys.readouterr().err
    assert main(["bench", "--calibrate", "fast", "--calibrate-frames", "0"]) == 2
    assert "--calibrate-frames: must be >= 1" in capsys.readouterr().err


@pytest.mark.slow
def test_calibrate_bench_times_the_global_plan_on_a_rig_test_frame(checkpoint, real_rigs):
    from calib_app.bench_calibrate import CalibrateBenchConfig, format_calibrate_report, run_calibrate_bench

    res = run_calibrate_bench(CalibrateBenchConfig(plans=("global",), data=str(real_rigs), checkpoint=str(checkpoint),
                                                   cameras=("image_02",)))
    (row,) = res["runs"]
    assert row["frame"].startswith("kitti_raw_2011_09_26/image_02/") and row["seconds"] > 0 and row["cpu_s"] > 0
    assert 0 <= row["rot_deg"] <= 180 and res["plans"]["global"]["frames"] == 1
    assert "global" in format_calibrate_report(res)
