"""The shipped checkpoints load (weights_only) and are small; the default is the real-trained one; it retrieves poses
clearly better than an untrained network of the same shape."""

from pathlib import Path

import numpy as np
import pytest
import torch

REAL = Path(__file__).resolve().parents[3] / "static" / "checkpoints" / "mafree_small_real.pt"  # the default
SYNTH = REAL.with_name("mafree_small_synth.pt")  # trained on synthetic scenes only (docs/training.md)



@pytest.mark.parametrize("path", [SYNTH, REAL], ids=["synthetic", "real"])
def test_shipped_checkpoint_loads_weights_only_and_is_small(path):
    from calib_app.mafree.model import load_model

    raw = torch.load(path, weights_only=True)
    assert raw["format"] == "calib_app.mafree/1" and raw["optimizer"] == {}
    assert path.stat().st_size <= 10 * 2 ** 20
    model = load_model(path)
    assert model.feat_dim == raw["model_config"]["feat_dim"]


def test_the_default_checkpoint_is_the_real_trained_one_and_carries_its_view_and_yaml():
    from calib_app.calibrate import load_learned_model
    from calib_app.calibrate.inputs import default_checkpoint
    from calib_app.train import TrainConfig

    assert default_checkpoint() == REAL
    learned = load_learned_model(REAL)
    assert learned.data.focal_px == 180.0 and learned.data.rig_train_frames  # the view calibrate makes for it
    yaml_cfg = TrainConfig.load(REAL.with_suffix(".yaml"))
    assert yaml_cfg.to_dict() == torch.load(REAL, weights_only=True)["train_config"]


@pytest.mark.slow

def test_shipped_checkpoint_retrieves_better_than_untrained(tmp_path):
    generate = pytest.importorskip("calib_app.synth.generate")
    from calib_app.data import PairDataset
    from calib_app.mafree.model import MaFreeI2P, load_model
    from calib_app.train import evaluate_retrieval, scorer_from_model

    # a scene the model never saw (the training data used seed 1)
    root = generate.generate_dataset(tmp_path / "d", sequences=1, frames_per_sequence=3, seed=777, progress=False)
    trained = load_model(REAL)
    cfg = torch.load(REAL, weights_only=True)["train_config"]["data"]
    from calib_app.data.protocol import ProtocolConfig

    ds = PairDataset(root.root, ProtocolConfig.from_dict(cfg), "all")
    torch.manual_seed(0)
    untrained = MaFreeI2P(trained.cfg)
    got = evaluate_retrieval(scorer_from_model(trained), ds, "paper", limit=3)
    base = evaluate_retrieval(scorer_from_model(untrained), ds, "paper", limit=3)
    from calib_app.geometry.metrics import rre_geodesic_deg, rte_m

    t_err, b_err = rte_m(got["T_pred"], got["T_gt"]), rte_m(base["T_pred"], base["T_gt"])
    r_err, rb_err = rre_geodesic_deg(got["T_pred"], got["T_gt"]), rre_geodesic_deg(base["T_pred"], base["T_gt"])
    assert np.median(t_err) < 0.5 * np.median(b_err), (t_err, b_err)
    assert np.median(r_err) < 0.5 * np.median(rb_err), (r_err, rb_err)
