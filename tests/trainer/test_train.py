"""The training loop: it learns, it resumes exactly, it refuses bad runs, it runs under torchrun."""

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from agopp.runtime.config import ModelConfig, with_overrides  # noqa: E402
from agopp.trainer.augment import AugmentConfig  # noqa: E402
from agopp.trainer.checkpoint import read_model_checkpoint  # noqa: E402
from agopp.trainer.eval.predict import predict_split  # noqa: E402
from agopp.trainer.eval.score import load_gt_frames  # noqa: E402
from agopp.trainer.train import main, read_checkpoint, run_training  # noqa: E402
from agopp.trainer.train_config import TrainConfig  # noqa: E402
from synthetic_scenes import write_dataset  # noqa: E402


def post_of(ckpt, **changes):
    """The checkpoint's own post-processing with `changes` (what agopp-eval's switches build)."""
    return dataclasses.replace(read_model_checkpoint(ckpt)[1].post, **changes)


SMALL_NET = ["network.pfn_channels=32", "network.layer_nums=[1,2,2]", "network.layer_channels=[32,64,128]",
             "network.up_channels=[64,64,64]"]


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("data"), 4, seed=5, width=106, height=60)


def tiny_train_config(**kw):
    base = dict(epochs=3, batch_size=2, lr=1e-3, workers=0, eval_every=2, augment=AugmentConfig(sample_counts=(2, 1)))
    base.update(kw)
    return TrainConfig(**base)


def tiny_model_config():
    cfg = with_overrides(ModelConfig(), ["grid.pixel_stride=1", "network.pfn_channels=16", "network.layer_nums=[1,1,1]",
                                         "network.layer_channels=[16,32,64]", "network.up_channels=[16,16,16]",
                                         "grid.x_range_m=[0.0,4.48]", "grid.y_range_m=[-2.24,2.24]"])
    return cfg


def state_equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def optimizer_states_equal(a: dict, b: dict) -> bool:
    if a["param_groups"] != b["param_groups"] or a["state"].keys() != b["state"].keys():
        return False
    return all(state_equal(a["state"][k], b["state"][k]) for k in a["state"])


def test_interrupted_run_resumes_with_identical_state(tiny_dataset, tmp_path):
    cfg, tcfg = tiny_model_config(), tiny_train_config()
    run_training(tiny_dataset, tmp_path / "whole", cfg, tcfg, progress=False)
    whole = read_checkpoint(tmp_path / "whole" / "model.pth")

    def interrupt(epoch, step, parts):
        if epoch == 1 and step == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_training(tiny_dataset, tmp_path / "cut", cfg, tcfg, progress=False, on_step=interrupt)
    cut = read_checkpoint(tmp_path / "cut" / "model.pth")
    assert cut["epoch"] == 1 and len(cut["history"]) == 1
    assert sorted(p.name for p in (tmp_path / "cut").iterdir()) == ["log.csv", "log.json", "loss.png", "model.pth"]
    # the CLI resumes it, with the checkpoint's own configs
    assert main(["--data", str(tiny_dataset), "--out", str(tmp_path / "cut"), "--resume", "--no-progress"]) == 0
    resumed = read_checkpoint(tmp_path / "cut" / "model.pth")
    assert resumed["epoch"] == whole["epoch"] == 3
    assert state_equal(resumed["model"], whole["model"])
    assert optimizer_states_equal(resumed["optimizer"], whole["optimizer"])
    assert resumed["scheduler"] == whole["scheduler"]
    assert [r["loss_total"] for r in resumed["history"]] == [r["loss_total"] for r in whole["history"]]
    # best.pth is the evaluated epoch with the best val mAP; the log has every epoch
    best = read_checkpoint(tmp_path / "cut" / "best.pth")
    assert best["epoch"] in (2, 3) and best["best_mAP"] == max(r["val_mAP"] for r in whole["history"] if r["val_mAP"] is not None)
    lines = (tmp_path / "cut" / "log.csv").read_text().splitlines()
    assert lines[0].startswith("epoch,lr,loss_total,loss_cls,loss_box,loss_dir,val_mAP") and len(lines) == 4
    assert (tmp_path / "cut" / "loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_checkpoint_layout_loads_weights_only(tiny_dataset, tmp_path):
    cfg = tiny_model_config()
    run_training(tiny_dataset, tmp_path, cfg, tiny_train_config(epochs=1, augment=None), progress=False)
    ckpt = torch.load(tmp_path / "model.pth", weights_only=True)
    assert {"model", "config", "train", "optimizer", "scheduler", "epoch", "rng"} <= set(ckpt)
    assert ModelConfig.from_dict(ckpt["config"]) == cfg
    assert ckpt["train"]["augment"] is None and ckpt["train"]["epochs"] == 1
    assert isinstance(ckpt["rng"]["torch"], torch.Tensor)


def test_cli_refusals(tiny_dataset, tmp_path, capsys):
    args = ["--data", str(tiny_dataset), "--out", str(tmp_path), "--no-progress", "--workers", "0"]
    assert main(args + ["--set", "grid.pillar_size_m=0.07"]) == 2
    assert "not a whole number of pillars" in capsys.readouterr().err
    assert main(args + ["--resume"]) == 2
    assert "no checkpoint to resume" in capsys.readouterr().err
    assert main(["--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r"), "--no-progress"]) == 2
    assert "error:" in capsys.readouterr().err
    # a run folder that is a dangling symlink (its target not made yet): one clear line
    (tmp_path / "link").symlink_to(tmp_path / "missing" / "run")
    assert main(["--data", str(tiny_dataset), "--out", str(tmp_path / "link"), "--no-progress", "--epochs", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "link: cannot create the run folder" in err and len(err.splitlines()) == 1
    small = args + ["--epochs", "1", "--batch-size", "2", "--no-augment", "--set", "grid.pixel_stride=1",
                    "--set", "network.layer_nums=[1,1,1]", "--set", "network.pfn_channels=16",
                    "--set", "network.layer_channels=[16,32,64]", "--set", "network.up_channels=[16,16,16]"]
    assert main(small) == 0
    assert main(small) == 2
    assert "exists: pass --resume" in capsys.readouterr().err
    assert main(args + ["--resume", "--variant", "pointpillars"]) == 2
    assert "network.variant=ago, the command line has pointpillars" in capsys.readouterr().err
    assert main(args + ["--resume", "--lr", "0.1"]) == 2
    assert "trained with lr=0.0003" in capsys.readouterr().err


def test_keep_epochs_writes_each_epochs_weights_for_averaging(tiny_dataset, tmp_path, capsys):
    from agopp.trainer.weight_average import main as average_main

    cfg = tiny_model_config()
    args = ["--data", str(tiny_dataset), "--no-progress", "--workers", "0", "--batch-size", "2", "--no-augment",
            "--epochs", "2", "--eval-every", "5", "--seed", "3", "--set", "grid.pixel_stride=1",
            "--set", "network.pfn_channels=16", "--set", "network.layer_nums=[1,1,1]",
            "--set", "network.layer_channels=[16,32,64]", "--set", "network.up_channels=[16,16,16]",
            "--set", "grid.x_range_m=[0.0,4.48]", "--set", "grid.y_range_m=[-2.24,2.24]"]
    assert main(args + ["--out", str(tmp_path / "kept"), "--keep-epochs"]) == 0
    kept = {n: torch.load(tmp_path / "kept" / f"epoch_00{n}.pth", weights_only=True) for n in (1, 2)}
    assert all(set(k) == {"model", "config", "epoch"} and k["epoch"] == n for n, k in kept.items())
    assert ModelConfig.from_dict(kept[1]["config"]) == cfg
    # the same run without the flag: its model.pth after epoch 1 (read as epoch 2 begins) and after epoch 2
    tcfg = TrainConfig.from_dict(read_checkpoint(tmp_path / "kept" / "model.pth")["train"])
    after_first = {}

    def grab(epoch, step, parts):
        if epoch == 1 and step == 0:
            after_first.update(read_checkpoint(tmp_path / "plain" / "model.pth")["model"])

    run_training(tiny_dataset, tmp_path / "plain", cfg, tcfg, progress=False, on_step=grab)
    assert state_equal(kept[1]["model"], after_first)
    assert state_equal(kept[2]["model"], read_checkpoint(tmp_path / "plain" / "model.pth")["model"])
    assert not state_equal(kept[1]["model"], kept[2]["model"])
    assert not list((tmp_path / "plain").glob("epoch_*.pth"))
    assert average_main([str(tmp_path / "kept" / "epoch_001.pth"), str(tmp_path / "kept" / "epoch_002.pth"),
                         "--out", str(tmp_path / "swa.pth")]) == 0
    swa = torch.load(tmp_path / "swa.pth", weights_only=True)["model"]
    k = "backbone_head.conv_cls.weight"
    assert torch.equal(swa[k], ((kept[1]["model"][k].double() + kept[2]["model"][k].double()) / 2).float())
    capsys.readouterr()
    # a --keep-epochs run cut after epoch 1 and resumed without the flag still writes epoch 2's file,
    # the same weights as the uncut run's
    def interrupt(epoch, step, parts):
        if epoch == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_training(tiny_dataset, tmp_path / "cut", cfg, tcfg, progress=False, on_step=interrupt, keep_epochs=True)
    assert sorted(f.name for f in (tmp_path / "cut").glob("epoch_*.pth")) == ["epoch_001.pth"]
    assert main(["--data", str(tiny_dataset), "--out", str(tmp_path / "cut"), "--no-progress", "--resume"]) == 0
    resumed = torch.load(tmp_path / "cut" / "epoch_002.pth", weights_only=True)
    assert resumed["epoch"] == 2 and state_equal(resumed["model"], kept[2]["model"])
    assert read_checkpoint(tmp_path / "plain" / "model.pth").get("keep_epochs") is None
    capsys.readouterr()


def test_init_from_starts_with_the_source_weights_and_a_fresh_schedule(tiny_dataset, tmp_path, capsys):
    cfg = tiny_model_config()
    run_training(tiny_dataset, tmp_path / "src", cfg, tiny_train_config(epochs=2, augment=None), progress=False)
    src = read_checkpoint(tmp_path / "src" / "model.pth")
    # the CLI takes the source's model config; an lr this small moves no weight measurably,
    # so the warm-started run's weights are the source's and a fresh run's are not
    args = ["--data", str(tiny_dataset), "--no-progress", "--workers", "0", "--epochs", "1", "--batch-size", "2",
            "--no-augment", "--lr", "1e-12", "--init-from", str(tmp_path / "src" / "model.pth")]
    assert main(args + ["--out", str(tmp_path / "warm")]) == 0
    warm = read_checkpoint(tmp_path / "warm" / "model.pth")
    assert ModelConfig.from_dict(warm["config"]) == cfg
    assert warm["epoch"] == 1 and len(warm["history"]) == 1 and warm["train"]["lr"] == 1e-12
    assert warm["init_from"] == {"path": str(tmp_path / "src" / "model.pth"), "epochs": 2}
    weights = [k for k, v in src["model"].items() if v.dtype.is_floating_point and "running" not in k]
    assert max(float((warm["model"][k] - src["model"][k]).abs().max()) for k in weights) < 1e-8
    fresh_args = [a for a in args if a != str(tmp_path / "src" / "model.pth") and a != "--init-from"]
    for flag in ("--set", "grid.pixel_stride=1", "--set", "network.pfn_channels=16", "--set", "network.layer_nums=[1,1,1]",
                 "--set", "network.layer_channels=[16,32,64]", "--set", "network.up_channels=[16,16,16]",
                 "--set", "grid.x_range_m=[0.0,4.48]", "--set", "grid.y_range_m=[-2.24,2.24]"):
        fresh_args.append(flag)
    assert main(fresh_args + ["--out", str(tmp_path / "fresh")]) == 0
    fresh = read_checkpoint(tmp_path / "fresh" / "model.pth")
    assert max(float((fresh["model"][k] - src["model"][k]).abs().max()) for k in weights) > 1e-3
    assert "init_from" not in fresh
    capsys.readouterr()
    # a change that keeps the weights' shapes is the fine-tune's to make
    assert main(args + ["--out", str(tmp_path / "gray"), "--set", "network.use_intensity=false"]) == 0
    gray = read_checkpoint(tmp_path / "gray" / "model.pth")
    assert ModelConfig.from_dict(gray["config"]) == with_overrides(cfg, ["network.use_intensity=false"])
    # refusals: weights that do not fit the model asked for, both flags at once, no such file
    assert main(args + ["--out", str(tmp_path / "x"), "--variant", "pointpillars"]) == 2
    assert ("network.variant=ago, the command line has pointpillars: its weights do not fit this run's model"
            in capsys.readouterr().err)
    assert main(args + ["--out", str(tmp_path / "warm"), "--resume"]) == 2
    assert "pass one of them" in capsys.readouterr().err
    assert main(args[:-1] + [str(tmp_path / "none.pth"), "--out", str(tmp_path / "y")]) == 2
    assert "none.pth: checkpoint does not exist" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_init_partial_loads_what_fits_and_widens_the_head(tiny_dataset, tmp_path, capsys):
    import dataclasses

    from agopp.trainer.model import AgoPointPillars
    from agopp.trainer.widen_head import widen_head

    cfg = tiny_model_config()
    run_training(tiny_dataset, tmp_path / "src", cfg, tiny_train_config(epochs=1, augment=None), progress=False)
    src = read_checkpoint(tmp_path / "src" / "model.pth")
    # two sizes per class where the source has one: 8 anchors per cell instead of 4
    two = dataclasses.replace(cfg, anchors=tuple(
        a for spec in cfg.anchors for a in (spec, dataclasses.replace(spec, size_m=tuple(1.5 * v for v in spec.size_m)))))
    two = two.validate()
    assert (cfg.n_anchors_per_cell, two.n_anchors_per_cell) == (4, 8)
    (tmp_path / "two.json").write_text(json.dumps(two.to_dict()))
    args = ["--data", str(tiny_dataset), "--no-progress", "--workers", "0", "--epochs", "1", "--batch-size", "2",
            "--no-augment", "--lr", "1e-12", "--init-from", str(tmp_path / "src" / "model.pth"),
            "--config", str(tmp_path / "two.json")]
    assert main(args + ["--out", str(tmp_path / "x")]) == 2  # without --init-partial: refused as before
    assert "--init-partial loads the tensors that do" in capsys.readouterr().err
    assert main(args + ["--init-partial", "--out", str(tmp_path / "warm")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    head = ("backbone_head.conv_cls.weight", "backbone_head.conv_cls.bias", "backbone_head.conv_box.weight",
            "backbone_head.conv_box.bias", "backbone_head.conv_dir.weight", "backbone_head.conv_dir.bias")
    n_src = len(src["model"])
    assert f"--init-partial: loaded {n_src} tensors of {tmp_path / 'src' / 'model.pth'}; left initialised 0: none" in err
    assert ("--init-partial: the head's output convs widened to 8 anchors per cell, each a copy of its class's "
            "nearest source anchor that decodes to the same box") in err
    warm = read_checkpoint(tmp_path / "warm" / "model.pth")
    assert ModelConfig.from_dict(warm["config"]) == two
    assert warm["epoch"] == 1 and len(warm["history"]) == 1 and np.isfinite(warm["history"][0]["loss_total"])
    assert warm["init_from"]["path"] == str(tmp_path / "src" / "model.pth") and warm["init_from"]["epochs"] == 1
    assert warm["init_from"]["skipped"] == [] and warm["init_from"]["widened"] == list(head)
    # every weight but the head's output convs is the source's (an lr of 1e-12 moves nothing
    # measurably; BatchNorm's running statistics do move with the step's batch)
    weights = [k for k, v in src["model"].items() if v.dtype.is_floating_point and "running" not in k]
    assert max(float((warm["model"][k] - src["model"][k]).abs().max()) for k in weights if k not in head) < 1e-8
    # and the head's are the source's widened (tests/trainer/test_widen_head.py checks the widening
    # itself), not a fresh model's
    widened = widen_head(src["model"], cfg, two)
    assert max(float((warm["model"][k] - widened[k]).abs().max()) for k in head) < 1e-8
    torch.manual_seed(0)
    fresh = AgoPointPillars(two).state_dict()
    assert min(float((warm["model"][k] - fresh[k]).abs().max()) for k in head) > 1e-4
    assert warm["model"]["backbone_head.conv_cls.weight"].shape == (16, 48, 1, 1)
    # refusals: a model the source hardly fills, and --init-partial without --init-from
    assert main(args + ["--init-partial", "--out", str(tmp_path / "y"), "--set", "network.layer_channels=[24,48,96]",
                        "--set", "network.pfn_channels=24"]) == 2
    assert "of the model's weights fit (at least 50 % needed)" in capsys.readouterr().err
    assert main(args[:-4] + ["--init-partial", "--out", str(tmp_path / "z")]) == 2
    assert "--init-partial goes with --init-from PTH" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists() and not (tmp_path / "z").exists()


def test_agopp_eval_model_scores_a_checkpoint(tiny_dataset, tmp_path, capsys):
    from agopp.trainer.eval import score as evaluate
    from agopp.trainer.eval.cli import main as eval_main

    cfg = tiny_model_config()
    run_training(tiny_dataset, tmp_path / "run", cfg, tiny_train_config(epochs=1, augment=None), progress=False)
    ckpt = tmp_path / "run" / "model.pth"
    rc = eval_main(["--model", str(ckpt), "--data", str(tiny_dataset), "--split", "test",
                        "--json", str(tmp_path / "eval.json"), "--no-progress"])
    assert rc == 0
    got = json.loads((tmp_path / "eval.json").read_text())
    preds = predict_split(ckpt, tiny_dataset, "test", progress=False)
    want = evaluate.score_frames(load_gt_frames(tiny_dataset, [p.frame_id for p in preds], False), preds).to_json_dict()
    assert got == want and set(got) == {"Pothole", "Tree", "mAP"}
    assert [p.frame_id for p in preds] == ["000000", "000001", "000002", "000003"]
    # --raw-heights: the network's own pothole z and dz, everything else as measured
    raw = predict_split(ckpt, tiny_dataset, "test", progress=False, post=post_of(ckpt, pothole_heights_from_points=False))
    for r, p in zip(raw, preds):
        assert r.types == p.types and np.array_equal(r.scores, p.scores)
        np.testing.assert_array_equal(r.boxes[:, [0, 1, 3, 4, 6]], p.boxes[:, [0, 1, 3, 4, 6]])
    assert eval_main(["--model", str(ckpt), "--data", str(tiny_dataset), "--split", "test", "--raw-heights",
                          "--json", str(tmp_path / "raw.json"), "--no-progress"]) == 0
    want_raw = evaluate.score_frames(load_gt_frames(tiny_dataset, [p.frame_id for p in raw], False), raw)
    assert json.loads((tmp_path / "raw.json").read_text()) == want_raw.to_json_dict()
    # --no-box-fusion: the boxes NMS kept, with the same labels and scores
    kept = predict_split(ckpt, tiny_dataset, "test", progress=False, post=post_of(ckpt, box_fusion=False))
    for k, p in zip(kept, preds):
        assert k.types == p.types and np.array_equal(k.scores, p.scores)
    assert eval_main(["--model", str(ckpt), "--data", str(tiny_dataset), "--split", "test", "--no-box-fusion",
                          "--json", str(tmp_path / "kept.json"), "--no-progress"]) == 0
    want_kept = evaluate.score_frames(load_gt_frames(tiny_dataset, [p.frame_id for p in kept], False), kept)
    assert json.loads((tmp_path / "kept.json").read_text()) == want_kept.to_json_dict()
    # --mirror-pass: both passes joined, every score the mean of the passes' best
    mirrored = predict_split(ckpt, tiny_dataset, "test", progress=False, post=post_of(ckpt, mirror_pass=True))
    # (this barely trained model scores nothing above 0.1: compare the low-score candidates)
    low = predict_split(ckpt, tiny_dataset, "test", progress=False, score_threshold=0.0)
    low_mirrored = predict_split(ckpt, tiny_dataset, "test", progress=False, score_threshold=0.0,
                                 post=post_of(ckpt, mirror_pass=True))
    assert sum(len(p.scores) for p in low) > 0
    assert any(len(m.scores) != len(p.scores) or not np.allclose(m.scores, p.scores) for m, p in zip(low_mirrored, low))
    assert eval_main(["--model", str(ckpt), "--data", str(tiny_dataset), "--split", "test", "--mirror-pass",
                          "--json", str(tmp_path / "mirror.json"), "--no-progress"]) == 0
    want_mirror = evaluate.score_frames(load_gt_frames(tiny_dataset, [p.frame_id for p in mirrored], False), mirrored)
    assert json.loads((tmp_path / "mirror.json").read_text()) == want_mirror.to_json_dict()
    capsys.readouterr()
    for flag in ("--raw-heights", "--no-box-fusion", "--mirror-pass"):
        assert eval_main(["--pred", str(tmp_path), "--data", str(tiny_dataset), flag, "--no-progress"]) == 2
        assert f"{flag} applies to --model only" in capsys.readouterr().err
    assert eval_main(["--data", str(tiny_dataset), "--no-progress"]) == 2
    assert "exactly one of --pred" in capsys.readouterr().err
    assert eval_main(["--model", str(tmp_path / "none.pth"), "--data", str(tiny_dataset), "--no-progress"]) == 2
    assert "checkpoint does not exist" in capsys.readouterr().err


SAMPLE = Path(__file__).parents[2] / "runtime" / "data" / "sample"


@pytest.mark.slow
def test_training_learns_the_shipped_sample(tmp_path):
    """A small model memorises the simulator's 8 sample frames (848x480, the default grid)
    on the CPU: the loss falls by more than half and the mean over the classes of 3D AP@0.25
    on those frames passes 50. (The sample has 22 valid potholes: R40 caps a perfect pothole
    AP at 21/40 = 52.5, so each class is held to 25.)"""
    root = tmp_path / "sample"
    shutil.copytree(SAMPLE, root)
    from agopp.runtime.formats.kitti import read_imageset, write_imageset

    ids = sorted({i for split in ("train", "val", "test") for i in read_imageset(root, split)})
    write_imageset(root, "train", ids)
    cfg = with_overrides(ModelConfig(), SMALL_NET)
    tcfg = TrainConfig(epochs=40, batch_size=2, lr=3e-3, workers=0, eval_every=40, augment=None, cache_frames=True,
                       val_split="train")
    run_training(root, tmp_path / "run", cfg, tcfg, progress=False)
    history = json.loads((tmp_path / "run" / "log.json").read_text())
    assert history[-1]["loss_total"] < 0.5 * history[0]["loss_total"]
    from agopp.trainer.eval.cli import main as eval_main

    assert eval_main(["--model", str(tmp_path / "run" / "model.pth"), "--data", str(root), "--split", "train",
                          "--json", str(tmp_path / "eval.json"), "--no-progress"]) == 0
    result = json.loads((tmp_path / "eval.json").read_text())
    mean_ap25 = (result["Pothole"]["3d@0.25"] + result["Tree"]["3d@0.25"]) / 2
    assert mean_ap25 > 50 and result["Pothole"]["3d@0.25"] > 25 and result["Tree"]["3d@0.25"] > 25, result


@pytest.mark.slow
def test_torchrun_two_processes_end_with_identical_weights(tiny_dataset, tmp_path):
    script = tmp_path / "ddp_run.py"
    script.write_text(textwrap.dedent(f"""
        import os, sys, torch
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_train import tiny_model_config, tiny_train_config
        from agopp.trainer.train import run_training
        model = run_training({str(tiny_dataset)!r}, {str(tmp_path / 'run')!r}, tiny_model_config(),
                             tiny_train_config(epochs=2, eval_every=5), progress=False)
        torch.save(model.state_dict(), {str(tmp_path)!r} + f"/rank{{os.environ['RANK']}}.pt")
    """))
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(Path(__file__).parents[1]))
    torchrun = shutil.which("torchrun") or str(Path(sys.executable).parent / "torchrun")
    r = subprocess.run([torchrun, "--standalone", "--nproc_per_node", "2", str(script)], capture_output=True,
                       text=True, env=env, timeout=110)
    assert r.returncode == 0, r.stderr[-3000:]
    a = torch.load(tmp_path / "rank0.pt", weights_only=True)
    b = torch.load(tmp_path / "rank1.pt", weights_only=True)
    params = [k for k in a if not k.endswith(("running_mean", "running_var", "num_batches_tracked"))]
    assert all(torch.equal(a[k], b[k]) for k in params)
    # and they moved away from the initialisation together
    assert read_checkpoint(tmp_path / "run" / "model.pth")["epoch"] == 2
    assert not np.allclose(a["backbone_head.conv_cls.weight"].numpy(), 0)
