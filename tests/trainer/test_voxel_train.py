"""SECOND and VoxelNet through the pillar variants' tools: agopp-train trains, writes and resumes
a checkpoint, agopp-eval scores it, agopp-export refuses it; a small overfit learns the boxes."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from agopp.runtime.config import ModelConfig, with_overrides  # noqa: E402
from agopp.trainer.eval.predict import predict_split  # noqa: E402
from agopp.trainer.eval.score import load_gt_frames  # noqa: E402
from agopp.trainer.eval.score import score_frames  # noqa: E402
from agopp.trainer.train import main, read_checkpoint, run_training  # noqa: E402
from agopp.trainer.train_config import TrainConfig  # noqa: E402
from synthetic_scenes import write_dataset  # noqa: E402

# test_train.py's tiny model (a 56 x 56 grid, narrow layers) with narrow voxel encoders
TINY = ["grid.pixel_stride=1", "network.pfn_channels=16", "network.layer_nums=[1,1,1]",
        "network.layer_channels=[16,32,64]", "network.up_channels=[16,16,16]", "grid.x_range_m=[0.0,4.48]",
        "grid.y_range_m=[-2.24,2.24]", "network.voxel.vfe_channels=[16,16]", "network.voxel.middle_channels=[8,16,16]"]
VARIANTS = ("second", "voxelnet")


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("data"), 4, seed=5, width=106, height=60)


def sets(variant):
    return [a for item in TINY for a in ("--set", item)] + ["--variant", variant]


@pytest.mark.parametrize("variant", VARIANTS)
def test_train_resume_eval_and_export_refusal(variant, tiny_dataset, tmp_path, capsys):
    from agopp.export.cli import main as export_main
    from agopp.trainer.eval.cli import main as eval_main

    run = tmp_path / "run"
    args = ["--data", str(tiny_dataset), "--out", str(run), "--no-progress", "--workers", "0", "--batch-size", "2",
            "--eval-every", "1", "--seed", "1"]
    assert main(args + ["--epochs", "1"] + sets(variant)) == 0
    first = read_checkpoint(run / "model.pth")
    cfg = ModelConfig.from_dict(first["config"])
    assert cfg == with_overrides(ModelConfig(), TINY + [f"network.variant={variant}"])
    assert first["epoch"] == 1 and np.isfinite(first["history"][0]["loss_total"])
    assert first["history"][0]["val_mAP"] is not None
    # --resume continues with the checkpoint's configs (a longer schedule is a new run, so the same 1 -> 2
    # needs --epochs on the first run: here the resumed run is asked for more than it has and refuses)
    assert main(["--data", str(tiny_dataset), "--out", str(run), "--no-progress", "--resume", "--epochs", "2"]) == 2
    assert "trained with epochs=1" in capsys.readouterr().err
    assert main(["--data", str(tiny_dataset), "--out", str(run), "--no-progress", "--resume"]) == 0
    assert "already completed 1 of 1 epochs" in capsys.readouterr().err
    # a two-epoch run cut after its first epoch resumes to the second, as the pillar variants do
    two = tmp_path / "two"
    tcfg = TrainConfig(epochs=2, batch_size=2, workers=0, eval_every=5, seed=1)

    def interrupt(epoch, step, parts):
        if epoch == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_training(tiny_dataset, two, cfg, tcfg, progress=False, on_step=interrupt)
    assert read_checkpoint(two / "model.pth")["epoch"] == 1
    assert main(["--data", str(tiny_dataset), "--out", str(two), "--no-progress", "--resume"]) == 0
    resumed = read_checkpoint(two / "model.pth")
    whole = run_training(tiny_dataset, tmp_path / "whole", cfg, tcfg, progress=False).state_dict()
    assert resumed["epoch"] == 2 and len(resumed["history"]) == 2
    assert all(torch.equal(resumed["model"][k], whole[k]) for k in whole)
    # agopp-eval --model scores it as the scorer scores its predictions
    assert eval_main(["--model", str(run / "model.pth"), "--data", str(tiny_dataset), "--split", "test",
                      "--json", str(tmp_path / "eval.json"), "--no-progress"]) == 0
    preds = predict_split(run / "model.pth", tiny_dataset, "test", progress=False)
    want = score_frames(load_gt_frames(tiny_dataset, [p.frame_id for p in preds], False), preds).to_json_dict()
    assert json.loads((tmp_path / "eval.json").read_text()) == want
    # --save-pred writes one file a frame (the boxes themselves: test_pred_files.py), and the paired
    # difference of the model against its own files is 0 on every draw
    saved = tmp_path / "saved"
    assert eval_main(["--model", str(run / "model.pth"), "--data", str(tiny_dataset), "--split", "test",
                      "--save-pred", str(saved), "--bootstrap", "5", "--compare-pred", str(saved),
                      "--json", str(tmp_path / "paired.json"), "--no-progress"]) == 0
    assert sorted(f.name for f in saved.iterdir()) == sorted(f"{p.frame_id}.txt" for p in preds)
    paired = json.loads((tmp_path / "paired.json").read_text())
    assert paired["mAP"] == want["mAP"]
    d = paired["mAP_difference"]
    assert d["difference"] == d["low"] == d["high"] == 0.0 and d["against"] == str(saved)
    assert eval_main(["--pred", str(saved), "--data", str(tiny_dataset), "--split", "test",
                      "--save-pred", str(tmp_path / "again"), "--no-progress"]) == 2
    assert "--save-pred applies to --model only" in capsys.readouterr().err
    capsys.readouterr()
    # agopp-export: one error line, nothing written
    assert export_main([str(run / "model.pth"), "--out", str(tmp_path / "onnx")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.splitlines()) == 1
    assert f"network.variant {variant} is a PyTorch-only model" in err
    assert not (tmp_path / "onnx").exists()


@pytest.mark.slow
@pytest.mark.parametrize("variant", VARIANTS)
def test_small_overfit_recovers_the_boxes(variant, tiny_dataset, tmp_path):
    """Two frames memorised: the loss falls by more than 20x and 3D AP@0.25 on those frames is that of
    the ground truth inside the grid scored as predictions (R40 over a handful of boxes caps AP at
    (n - 1) / 40; boxes centred outside the grid are not trained on). One frame a step, 80 steps: the BatchNorm running statistics that eval mode
    uses need that many to catch up with the weights (40 steps of 2 frames recover few boxes).
    One torch thread: on a CPU shared with other jobs, more make every step several times slower."""
    from agopp.trainer.data import boxes_in_grid
    from agopp.trainer.eval.score import FrameBoxes

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        cfg = with_overrides(ModelConfig(), TINY + [f"network.variant={variant}"])
        tcfg = TrainConfig(epochs=40, batch_size=1, lr=3e-3, workers=0, eval_every=40, augment=None,
                           cache_frames=True, max_frames=2, val_split="train", seed=0)
        run_training(tiny_dataset, tmp_path / "run", cfg, tcfg, progress=False)
        preds = predict_split(tmp_path / "run" / "model.pth", tiny_dataset, "train", progress=False)[:2]
    finally:
        torch.set_num_threads(threads)
    history = json.loads((tmp_path / "run" / "log.json").read_text())
    assert history[-1]["loss_total"] < history[0]["loss_total"] / 20, [h["loss_total"] for h in history]
    gts = load_gt_frames(tiny_dataset, [p.frame_id for p in preds], False)
    got = score_frames(gts, preds).to_json_dict()
    # the boxes the model was trained on: centres inside the grid (data.boxes_in_grid)
    seen = [boxes_in_grid(g.boxes, cfg) for g in gts]
    ceiling = score_frames(gts, [FrameBoxes(g.frame_id, g.boxes[k], tuple(np.array(g.types)[k]), np.ones(k.sum()))
                                 for g, k in zip(gts, seen)])
    ceiling = ceiling.to_json_dict()
    assert ceiling["Pothole"]["3d@0.25"] > 0 and ceiling["Tree"]["3d@0.25"] > 0
    for name in ("Pothole", "Tree"):
        assert got[name]["3d@0.25"] == ceiling[name]["3d@0.25"], (got, ceiling)
