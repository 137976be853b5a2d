import json

import numpy as np
import pytest
import torch

from calib_app.bench import BenchSimilarity, conv_flops, run_bench, synthetic_scan
from calib_app.cli import main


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
    res = run_bench(n_points=2000, f=4, image_size=(128, 40), scaling_points=(1000, 2000), repeats=2,
                    scaling_candidates=(81,), gemm_n=256)
    r = res["retrieval"]
    assert r["candidates"] == 9 * 729 and len(r["iterations"]) == 9 and r["runs"] == 2
    assert r["total_s"] > 0 and r["score_s"] > 0 and r["project_scatter_s"] > 0
    assert 0 < r["scoring_fraction_of_gemm"] and r["peak_rss_mb"] > 0
    assert res["model"]["scored_flops_per_unit"] > 0
    assert [row["points"] for row in res["scaling"]["points"]] == [1000, 2000]
    assert res["scaling"]["candidates"][0]["candidates"] == 81
    # the steered trajectory converges, so per-iteration costs are those of a real run
    assert r["final_error"]["rte_m"] < 0.5 and r["final_error"]["rre_geodesic_deg"] < 1.0
    json.dumps(res)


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
