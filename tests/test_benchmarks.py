"""The benchmark's baseline must compute what the runtime computes, only slower: the same
pillars and the same boxes from the same weights, or its ratio means nothing."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from agopp.export.onnx import export_fp32  # noqa: E402
from agopp.runtime.config import with_overrides  # noqa: E402
from agopp.runtime.model_files import DEFAULT_MODEL_DIR, SHIPPED_CHECKPOINT  # noqa: E402
from agopp.runtime.pipeline.backproject import CropRange, backproject_within_capacity  # noqa: E402
from agopp.runtime.pipeline.detector import Detector  # noqa: E402
from agopp.runtime.pipeline.pillars import PillarBuffers, pillarize  # noqa: E402
from agopp.runtime.sources.replay import DatasetReplay  # noqa: E402
from benchmarks.baseline import BaselineDetector, numpy_backproject, numpy_pillarize  # noqa: E402
from tiny_models import spread_model  # noqa: E402

SAMPLE = "runtime/data/sample"
ROOT = Path(__file__).parents[1]


def sample_frame(i=0):
    return DatasetReplay.open(SAMPLE).read(f"{i:06d}")


def test_numpy_preprocessing_equals_the_runtime(tiny_config):
    cfg = tiny_config
    frame = sample_frame()
    got_pts = numpy_backproject(frame, cfg)
    result = backproject_within_capacity(frame.depth, frame.intrinsics, frame.depth_scale, frame.mount,
                                         image=frame.image, stride=cfg.grid.pixel_stride,
                                         crop=CropRange.from_grid(cfg.grid),
                                         out=np.empty((cfg.grid.max_points, 4), np.float32))
    assert result.stride > cfg.grid.pixel_stride  # this small grid's buffer needs the coarser stride
    want = result.points
    np.testing.assert_allclose(got_pts, want, atol=1e-5)
    feats, cells, n_points = numpy_pillarize(want, cfg)
    p = pillarize(want, cfg.grid, PillarBuffers.allocate(cfg.grid, cfg.network.n_point_features), True)
    np.testing.assert_array_equal(cells, p.cells)
    np.testing.assert_array_equal(n_points, p.n_points)
    np.testing.assert_allclose(feats, p.features, atol=1e-5)


def test_baseline_finds_the_runtimes_boxes(tmp_path, tiny_config):
    cfg = tiny_config
    model = spread_model(cfg)
    export_fp32(model, cfg, tmp_path / "m")
    torch.save({"model": model.state_dict(), "config": cfg.to_dict()}, tmp_path / "m" / "model.pth")
    ours = Detector(tmp_path / "m")
    ungated = Detector(tmp_path / "m", post=dataclasses.replace(cfg.post, pothole_min_depression_m=0.0))
    base = BaselineDetector(tmp_path / "m" / "model.pth")
    n_gated = 0
    for i in (0, 3):
        frame = sample_frame(i)
        got = ours.detect(frame)
        n_gated += len(ungated.detect(frame)) - len(got)
        boxes, scores, labels, times = base.detect(frame)
        assert len(got) > 0 and set(times) == {"backproject", "pillarize", "network", "decode", "nms", "box_fusion", "pothole_heights"}
        np.testing.assert_array_equal(labels, got.labels)
        np.testing.assert_allclose(boxes, got.boxes, atol=1e-3)
        np.testing.assert_allclose(scores, got.scores, atol=1e-4)
    assert n_gated > 0  # the depression gate dropped boxes, the same in both


def test_hz_writes_the_documented_json(tmp_path, tiny_config):
    from benchmarks.hz import main

    model = spread_model(tiny_config)
    export_fp32(model, tiny_config, tmp_path / "m")
    torch.save({"model": model.state_dict(), "config": tiny_config.to_dict()}, tmp_path / "m" / "model.pth")
    assert main(["--data", SAMPLE, "--model", str(tmp_path / "m"), "--frames", "4", "--warmup", "1",
                 "--json", str(tmp_path / "hz.json")]) == 0
    out = json.loads((tmp_path / "hz.json").read_text())
    assert set(out["hz"]) == {"fp32"} and out["default"] == "fp32" and out["frames"] == 8
    assert set(out["stages_ms"]["fp32"]) == {"backproject", "pillarize", "pfn", "scatter", "backbone_head", "decode", "nms", "box_fusion", "pothole_heights"}
    assert out["baseline_hz"] > 0 and out["ratio_vs_baseline"] > 0 and out["threads"] >= 1
    # --mirror-pass adds each precision with the second pass, its stages timed under the same names
    assert main(["--data", SAMPLE, "--model", str(tmp_path / "m"), "--frames", "4", "--warmup", "1", "--no-baseline",
                 "--mirror-pass", "--json", str(tmp_path / "hz2.json")]) == 0
    out = json.loads((tmp_path / "hz2.json").read_text())
    assert set(out["hz"]) == {"fp32", "fp32 mirror pass"} and "baseline_hz" not in out
    assert set(out["stages_ms"]["fp32 mirror pass"]) == set(out["stages_ms"]["fp32"])
    assert out["pfn_backend"] == {"fp32": "numba", "fp32 mirror pass": "numba"}
    assert out["mirror_pass"] == {"fp32": False, "fp32 mirror pass": True}
    # --onnx-pfn adds every setup again with the PFN in onnxruntime
    assert main(["--data", SAMPLE, "--model", str(tmp_path / "m"), "--frames", "4", "--warmup", "1", "--no-baseline",
                 "--onnx-pfn", "--json", str(tmp_path / "hz3.json")]) == 0
    out = json.loads((tmp_path / "hz3.json").read_text())
    assert out["pfn_backend"] == {"fp32": "numba", "fp32 onnxruntime pfn": "onnxruntime (asked for)"}


def test_cpu_isa_from_the_flags_line():
    from benchmarks.hz import cpu_isa

    epyc = "processor\t: 0\nmodel name\t: AMD EPYC\nflags\t\t: fpu sse2 avx fma avx2 bmi2\n\nprocessor\t: 1\n"
    assert cpu_isa(epyc) == {"AVX2": True, "FMA": True, "AVX-512": False, "VNNI": False, "AMX": False}
    xeon = "flags\t\t: avx2 fma avx512f avx512_vnni amx_bf16 amx_tile amx_int8\n"
    assert cpu_isa(xeon) == dict.fromkeys(("AVX2", "FMA", "AVX-512", "VNNI", "AMX"), True)
    assert cpu_isa("flags\t\t: avx2 avx_vnni\n")["VNNI"] and not cpu_isa("")["AVX2"]


def test_hz_engines_two_calls_and_roofline_in_one_run(tmp_path, tiny_config):
    """A mirror-pass model: the batched default against --two-calls, each with every engine of
    --engines (interleaved frame by frame), the ISA and the backbone's share of a plain conv's GFLOP/s."""
    pytest.importorskip("openvino")
    cfg = with_overrides(tiny_config, ["post.mirror_pass=true"])
    export_fp32(spread_model(cfg), cfg, tmp_path / "m")
    # in a child process: OpenVINO stays out of the shared test process (tests/runtime/test_engines.py)
    r = subprocess.run([sys.executable, "-m", "benchmarks.hz", "--data", SAMPLE, "--model", str(tmp_path / "m"),
                        "--frames", "4", "--warmup", "1", "--no-baseline", "--two-calls", "--engines",
                        "onnxruntime,openvino", "--interleave", "--json", str(tmp_path / "hz.json")],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads((tmp_path / "hz.json").read_text())
    names = {"fp32", "fp32 two calls", "fp32 openvino", "fp32 two calls openvino"}
    assert set(out["hz"]) == names and set(out["cpu_ms"]) == names and min(out["cpu_ms"].values()) > 0
    assert out["batched"] == {"fp32": True, "fp32 two calls": False, "fp32 openvino": True,
                              "fp32 two calls openvino": False}
    assert out["engine"]["fp32 openvino"] == "openvino" and out["engine"]["fp32 two calls"] == "onnxruntime"
    assert out["same_counts_as_reference"] == dict.fromkeys(names - {"fp32"}, True)
    assert set(out["machine"]["isa"]) == {"AVX2", "FMA", "AVX-512", "VNNI", "AMX"} and out["machine"]["openvino"]
    roof = out["roofline"]
    assert roof["conv_gflop_per_s"] > 0 and set(roof["setups"]) == names
    # the mirror pass's two passes over the backbone's stage time
    want = 2 * roof["backbone_gflop_per_pass"] / (out["stages_ms"]["fp32"]["backbone_head"] / 1e3)
    assert roof["setups"]["fp32"]["backbone_gflop_per_s"] == pytest.approx(want, rel=0.01)


def test_hz_of_a_model_whose_default_is_the_mirror_pass(tmp_path, tiny_config):
    from benchmarks.hz import main

    cfg = with_overrides(tiny_config, ["post.mirror_pass=true"])
    model = spread_model(cfg)
    export_fp32(model, cfg, tmp_path / "m")
    torch.save({"model": model.state_dict(), "config": cfg.to_dict()}, tmp_path / "m" / "model.pth")
    args = ["--data", SAMPLE, "--model", str(tmp_path / "m"), "--frames", "4", "--warmup", "1"]
    # the plain setup is the model's default, the mirror pass; the baseline (one pass) needs --one-pass for its ratio
    assert main([*args, "--json", str(tmp_path / "a.json")]) == 0
    out = json.loads((tmp_path / "a.json").read_text())
    assert out["mirror_pass"] == {"fp32": True} and "ratio_vs_baseline" not in out and out["baseline_hz"] > 0
    assert out["baseline_same_counts"] is None
    assert main([*args, "--one-pass", "--json", str(tmp_path / "b.json")]) == 0
    out = json.loads((tmp_path / "b.json").read_text())
    assert out["mirror_pass"] == {"fp32": True, "fp32 one pass": False}
    assert out["ratio_of"] == "fp32 one pass" and out["ratio_vs_baseline"] > 0
    assert isinstance(out["baseline_same_counts"], bool)


def test_resized_frame_keeps_each_pixels_ray():
    from benchmarks.scaling import resized

    frame = sample_frame()
    big = resized(frame, 1280, 800)
    # the centre of pixel (u, v) of the original covers pixels around (u + 0.5) * s - 0.5 in the resized
    i, j = frame.intrinsics, big.intrinsics
    s = 1280 / frame.depth.shape[1]
    for u in (0.0, 100.0, 847.0):
        assert (u - i.cx) / i.fx == pytest.approx((((u + 0.5) * s - 0.5) - j.cx) / j.fx)
    assert big.depth.shape == (800, 1280) and big.image.shape == (800, 1280, 3)


def test_soak_reports_memory_and_latency_and_leaves_whole_outputs(tmp_path):
    from benchmarks.soak import soak

    r = soak(Path(SAMPLE), None, 12, tmp_path, DEFAULT_MODEL_DIR, "int8")
    assert r["frames"] == 12 and r["window"] == 6
    assert r["rss_mb"]["first"] > 0 and r["latency_ms"]["first"]["p50"] > 0
    assert len(r["_series"]["rss_mb"]) == 12
    lines = (tmp_path / "soak.jsonl").read_text().splitlines()
    assert len(lines) == 12 and all(json.loads(l)["frame"] for l in lines)
    import cv2

    cap = cv2.VideoCapture(str(tmp_path / "soak.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 12
    assert sorted(p.name for p in (tmp_path / "kitti").iterdir()) == [f"{i:06d}.txt" for i in range(8)]


def test_ablation_table_scores_each_run_and_export_by_the_user_commands(tmp_path):
    from agopp.trainer.eval.cli import main as eval_main
    from benchmarks import ablation

    run = tmp_path / "ago"
    run.mkdir()
    (run / "model.pth").write_bytes((SHIPPED_CHECKPOINT).read_bytes())
    (run / "log.json").write_text(json.dumps([{"epoch": 1, "seconds": 60.0, "val_mAP": None, "loss_total": 2.0},
                                              {"epoch": 2, "seconds": 60.0, "val_mAP": 12.5, "loss_total": 1.5}]))
    out, md = tmp_path / "ablation.json", tmp_path / "ablation.md"
    assert ablation.main(["--data", SAMPLE, "--split", "train", "--run", f"ago={run}", "--model", str(DEFAULT_MODEL_DIR),
                          "--no-image", "--json", str(out), "--markdown", str(md), "--png", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    got = json.loads(out.read_text())
    names = [r["name"] for r in got["rows"]]
    assert names[0] == "ago" and names[1].startswith("runtime fp32") and names[2].startswith("runtime int8")
    assert got["rows"][0]["epochs"] == 2 and got["rows"][0]["train_minutes"] == 2.0
    assert got["rows"][0]["val_mAP"] == {"2": 12.5}
    assert got["rows"][0]["command"].startswith("agopp-eval --model ")
    assert got["rows"][1]["command"].startswith("agopp-run --replay ")
    # each row is what agopp-eval itself reports for that model
    want = tmp_path / "want.json"
    assert eval_main(["--model", str(run / "model.pth"), "--data", SAMPLE, "--split", "train", "--json", str(want),
                      "--no-progress"]) == 0
    assert got["rows"][0]["figures"] == json.loads(want.read_text())
    # the runtime's fp32 export reproduces the PyTorch checkpoint it came from
    assert got["rows"][1]["figures"]["mAP"] == pytest.approx(got["rows"][0]["figures"]["mAP"], abs=0.05)
    # without image_2 the frames are the same and the model's r input is 0 throughout
    blind_pred = tmp_path / "blind_pred"
    from agopp.runtime.cli import main as run_main
    blind = ablation.without_images(Path(SAMPLE), tmp_path / "w")
    assert not (blind / "training" / "image_2").exists() and (blind / "training" / "depth").is_dir()
    assert run_main(["--replay", str(blind), "--split", "train", "--precision", "fp32", "--score-threshold", "0.1",
                     "--kitti-out", str(blind_pred)]) == 0
    assert eval_main(["--data", SAMPLE, "--split", "train", "--pred", str(blind_pred), "--json", str(want)]) == 0
    assert got["rows"][1]["no_image"]["figures"] == json.loads(want.read_text())
    table = md.read_text().splitlines()
    assert table[0].startswith("| model |") and "no image_2" in table[0]
    assert len([l for l in table if l.startswith("| ")]) == 4
    assert ablation.main(["--data", SAMPLE, "--run", f"x={tmp_path / 'none'}"]) == 2


def test_a_geometry_only_model_ignores_the_image_in_the_runtime_and_the_baseline(tmp_path, tiny_config):
    import dataclasses

    from agopp.runtime.config import with_overrides

    cfg = with_overrides(tiny_config, ["network.use_intensity=false"])
    model = spread_model(cfg)
    export_fp32(model, cfg, tmp_path / "m")
    torch.save({"model": model.state_dict(), "config": cfg.to_dict()}, tmp_path / "m" / "model.pth")
    ours = Detector(tmp_path / "m")
    frame = sample_frame(0)
    assert frame.image is not None
    with_image = ours.detect(frame)
    points_with_image = ours.last_points.copy()
    without = ours.detect(dataclasses.replace(frame, image=None))
    assert len(with_image) > 0
    np.testing.assert_array_equal(points_with_image[:, 3], 0.0)
    np.testing.assert_array_equal(with_image.boxes, without.boxes)
    np.testing.assert_array_equal(with_image.scores, without.scores)
    # the baseline's numpy back-projection drops the image the same way
    np.testing.assert_allclose(numpy_backproject(frame, cfg), points_with_image, atol=1e-4)
    # the same weights reading the image's grey value see other points
    lit = Detector(tmp_path / "m")
    lit.config = tiny_config
    lit.detect(frame)
    assert lit.last_points[:, 3].max() > 0


def test_box_errors_finds_a_known_vertical_shift(tmp_path):
    import dataclasses

    from agopp.runtime.formats.kitti import read_imageset, read_labels, write_labels
    from agopp.trainer.eval.score import load_gt_frame
    from benchmarks.box_errors import box_errors

    # predictions: the truth raised 5 cm (rect y points down), nothing else changed
    ids = read_imageset(SAMPLE, "train")
    for fid in ids:
        labels = read_labels(Path(SAMPLE) / "training" / "label_2" / f"{fid}.txt")
        write_labels(tmp_path / f"{fid}.txt", [dataclasses.replace(l, y=l.y - 0.05, score=0.9) for l in labels])
    got = box_errors(Path(SAMPLE), "train", tmp_path, 0.1, 0.3, progress=False)
    pot = got["classes"]["Pothole"]
    assert pot["matched"] == pot["gt"] > 0
    assert pot["errors"]["z"]["median"] == pytest.approx(0.05, abs=2e-4)
    for name in ("x", "y", "dx", "dy", "dz", "heading"):
        assert abs(pot["errors"][name]["median"]) < 1e-3 and pot["errors"][name]["mad"] < 1e-3
    # same footprint, so 3D IoU = vertical IoU = (h - 0.05) / (h + 0.05) >= 0.5 exactly when h >= 0.15
    heights = np.concatenate([
        g.boxes[np.array([t == "Pothole" for t in g.types], bool) & ~g.ignored & (g.boxes[:, 0] <= 6.0), 5]
        for g in (load_gt_frame(SAMPLE, fid)[0] for fid in ids)])
    share = got["classes"]["Pothole"]["share_reaching_3d_iou_0.5"]
    assert share["as predicted"] == pytest.approx(np.mean(heights >= 0.15), abs=1e-4)  # reported to 4 places
    assert share["z, dz exact"] == 1.0 and share["heading, z, dz exact"] == 1.0
    assert share["heading exact"] == share["as predicted"]
    assert 0.0 < got["pothole_depth_seen"]["median"] <= 1.0
    # by kind of hole, from the scene files: the label file lists the labelled Pothole objects in the
    # scene's order, an independent way to the same kinds as box_errors' match by box centre
    kinds, scored = [], []
    for fid in ids:
        g = load_gt_frame(SAMPLE, fid)[0]
        pot = np.array([t == "Pothole" for t in g.types], bool)
        scene = json.loads((Path(SAMPLE) / "training" / "scene" / f"{fid}.json").read_text())
        objs = [o for o in scene["objects"] if o["kind"] == "Pothole" and o["labelled"]]
        assert len(objs) == pot.sum()
        keep = ~g.ignored[pot] & (g.boxes[pot, 0] <= 6.0)
        kinds += [("water" if o["has_water"] else "leaves" if o["under_leaves"] else "dry")
                  for o, k in zip(objs, keep) if k]
        scored.append(g.boxes[pot][keep, 5])
    kinds, h = np.array(kinds), np.concatenate(scored)
    by_kind = got["pothole_by_kind"]
    assert sum(v["gt"] for v in by_kind.values()) == len(h)
    for name, v in by_kind.items():
        assert v["gt"] == int((kinds == name).sum()) and v["paired"] == 1.0
        assert v["share_reaching_3d_iou_0.5"] == pytest.approx(np.mean(h[kinds == name] >= 0.15), abs=1e-4)


def test_eca_weights_are_the_sigmoid_of_the_channel_means_convolved(tiny_config):
    from agopp.trainer.data import FrameDataset, collate
    from agopp.trainer.model import scatter_to_pseudo_image
    from benchmarks.eca_weights import eca_weights, summarize

    model = spread_model(tiny_config)  # the ago variant: ECA on the pseudo-image
    ds = FrameDataset(SAMPLE, "train", tiny_config)
    w = eca_weights(model, ds, batch_size=3, progress=False)
    assert w.shape == (len(ds), tiny_config.network.pfn_channels)
    # frame 1, by hand: channel means of its pseudo-image, cross-correlated with the kernel
    b = collate([ds[1]])
    with torch.no_grad():
        pseudo = scatter_to_pseudo_image(model.pillar_net(b.features, b.n_points), b.cells, b.batch_index, 1,
                                         *tiny_config.grid.shape)
    m = pseudo.mean(dim=(2, 3))[0].numpy().astype(np.float64)
    k = model.backbone_head.eca.conv.weight.detach().numpy().reshape(-1).astype(np.float64)
    pad = len(k) // 2
    padded = np.concatenate([np.zeros(pad), m, np.zeros(pad)])
    want = 1 / (1 + np.exp(-np.array([padded[c:c + len(k)] @ k for c in range(len(m))])))
    np.testing.assert_allclose(w[1], want, rtol=1e-5, atol=1e-6)
    # a zero kernel weighs every channel of every frame 0.5: no spread at all
    with torch.no_grad():
        model.backbone_head.eca.conv.weight.zero_()
    flat = summarize(eca_weights(model, ds, progress=False))
    assert flat["mean"] == 0.5 and flat["std_across_frames"]["max"] == 0.0 and flat["std_across_channels"] == 0.0


def test_pothole_gate_benchmark_scores_each_setting_as_the_scorer_does(tmp_path):
    from agopp.runtime.cli import main as run_main
    from agopp.trainer.eval.cli import main as eval_main
    from benchmarks.pothole_gate import main as gate_main

    pred = tmp_path / "pred"
    assert run_main(["--replay", str(SAMPLE), "--split", "train", "--no-pothole-gate", "--score-threshold", "0.1",
                     "--precision", "fp32", "--kitti-out", str(pred), "--quiet"]) == 0
    assert gate_main(["--data", str(SAMPLE), "--split", "train", "--pred", str(pred), "--json", str(tmp_path / "g.json")]) == 0
    rows = json.loads((tmp_path / "g.json").read_text())["rows"]
    assert eval_main(["--data", str(SAMPLE), "--split", "train", "--pred", str(pred), "--json", str(tmp_path / "e.json"),
                      "--no-progress"]) == 0
    want = json.loads((tmp_path / "e.json").read_text())
    off = rows[0]
    assert (off["min_depression_m"], off["noise_factor"]) == (0.0, 0.0)
    assert off["mAP"] == want["mAP"] and off["pothole_3d@0.5"] == want["Pothole"]["3d@0.5"]
    counts = [r["n_pothole_boxes"] for r in rows if r["noise_factor"] == 0.0]
    assert counts == sorted(counts, reverse=True) and counts[0] > counts[-1]
    # the gate off counts false Potholes as the field checks do on the same files
    from benchmarks.field_checks import main as field_main
    assert field_main(["--data", str(SAMPLE), "--split", "train", "--pred", str(pred), "--min-score", "0.3",
                       "--json", str(tmp_path / "f.json")]) == 0
    field = json.loads((tmp_path / "f.json").read_text())
    assert off["false_potholes_per_frame"] == field["false_potholes_per_frame"]
    false = [r["false_potholes_per_frame"] for r in rows if r["noise_factor"] == 0.0]
    assert false == sorted(false, reverse=True)


def test_hz_exact_check_against_saved_detections(tmp_path, tiny_config, capsys):
    """--save-detections then --compare-detections: the same code gives the same boxes bit for bit; a
    saved score moved by one float32 step is found; a file without this run's frames is refused."""
    from benchmarks.hz import main

    export_fp32(spread_model(tiny_config), tiny_config, tmp_path / "m")
    args = ["--data", SAMPLE, "--model", str(tmp_path / "m"), "--frames", "10", "--warmup", "1", "--no-baseline",
            "--no-roofline"]
    assert main([*args, "--save-detections", str(tmp_path / "d.npz")]) == 0
    assert main([*args, "--compare-detections", str(tmp_path / "d.npz"), "--json", str(tmp_path / "a.json")]) == 0
    assert json.loads((tmp_path / "a.json").read_text())["same_detections_as_saved"] == {
        "fp32": {"identical": True, "max_abs_diff": 0.0}}
    with np.load(tmp_path / "d.npz") as z:
        saved = {k: z[k] for k in z.files}
    key = next(k for k in sorted(saved) if k.endswith("|scores") and len(saved[k]))
    step = np.spacing(saved[key][0])
    saved[key][0] = saved[key][0] + step
    np.savez(tmp_path / "moved.npz", **saved)
    assert main([*args, "--compare-detections", str(tmp_path / "moved.npz"), "--json", str(tmp_path / "b.json")]) == 0
    got = json.loads((tmp_path / "b.json").read_text())["same_detections_as_saved"]["fp32"]
    assert got["identical"] is False and got["max_abs_diff"] == pytest.approx(float(step), rel=1e-6)
    np.savez(tmp_path / "other.npz", **{k: v for k, v in saved.items() if "|000003|" not in k})
    capsys.readouterr()
    assert main([*args, "--compare-detections", str(tmp_path / "other.npz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "frame 000003" in err


def test_in_flight_gives_the_same_detections_as_one_after_another(tmp_path):
    """Two Detectors, front() in a second thread for the next frame: the same boxes as detect()."""
    from benchmarks.in_flight import main

    assert main(["--frames", "6", "--blocks", "1", "--json", str(tmp_path / "f.json")]) == 0
    out = json.loads((tmp_path / "f.json").read_text())
    assert out["same_detections"] is True and out["frames"] == 6 and out["mirror_pass"] is True
    assert set(out) >= {"one after another", "two in flight"} and out["two in flight"]["hz"] > 0
    assert main(["--frames", "0"]) == 2


def test_against_commit_of_this_runtime_gives_the_same_detections(tmp_path):
    """This checkout's runtime copied as the 'other commit': the same boxes bit for bit, in every setup."""
    from benchmarks.against_commit import main

    tree = tmp_path / "tree"
    (tree / "runtime").mkdir(parents=True)
    archive = subprocess.run(["git", "archive", "HEAD", "runtime"], cwd=ROOT, capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    assert main(["--tree", str(tree), "--frames", "8", "--warmup", "1", "--json", str(tmp_path / "c.json")]) == 0
    out = json.loads((tmp_path / "c.json").read_text())
    assert set(out["setups"]) == {"int8 mirror pass", "int8 one pass", "fp32 mirror pass", "fp32 one pass"}
    assert all(s["same_detections"] and s["median_frame_ratio"] > 0 for s in out["setups"].values())
    assert main(["--tree", str(tmp_path / "nowhere")]) == 2
