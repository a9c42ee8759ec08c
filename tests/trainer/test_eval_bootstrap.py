"""The bootstrap over frames: each draw scored exactly as score_frames scores those frames."""

import json

import numpy as np
import pytest

from agopp.runtime.errors import AgoppError
from agopp.trainer.eval.bootstrap import per_frame_headline, bootstrap_map, bootstrap_map_difference, resampled_map
from agopp.trainer.eval.cli import main as eval_main
from agopp.trainer.eval.score import FrameBoxes, score_frames

from test_evaluate import write_dataset


def varied_frames(n=24, seed=0):
    """Frames of potholes and trees, the predictions the truth moved by noise that differs by frame,
    with misses, false positives and an ignored box: per-frame quality varies, so draws differ."""
    rng = np.random.default_rng(seed)
    gts, preds = [], []
    for f in range(n):
        n_p, n_t = int(rng.integers(1, 4)), int(rng.integers(1, 5))
        gt = np.array([[rng.uniform(1, 5.5), rng.uniform(-1, 1), -0.08, rng.uniform(0.3, 0.8), rng.uniform(0.3, 0.6),
                        0.15, rng.uniform(-np.pi, np.pi)] for _ in range(n_p)]
                      + [[rng.uniform(1, 5.5), rng.choice([-2.0, 2.0]) + rng.uniform(-0.3, 0.3), 1.3, 1.2, 1.0,
                          2.6, rng.uniform(-0.2, 0.2)] for _ in range(n_t)])
        types = ("Pothole",) * n_p + ("Tree",) * n_t
        ignored = np.zeros(len(gt), bool)
        ignored[-1] = f % 7 == 0
        noise = rng.normal(0, [0.03, 0.03, 0.01, 0.05, 0.05, 0.02, 0.1], gt.shape) * rng.uniform(0.2, 2.0)
        keep = rng.random(len(gt)) > 0.15
        pred = (gt + noise)[keep]
        pred[:, 3:6] = np.abs(pred[:, 3:6])
        ptypes = tuple(t for t, k in zip(types, keep) if k)
        fp = np.array([[rng.uniform(1, 5.5), rng.uniform(-1, 1), -0.08, 0.5, 0.4, 0.15, 0.0]])
        pred, ptypes = np.vstack([pred, fp]), ptypes + ("Pothole",)
        scores = rng.uniform(0.1, 1.0, len(pred))
        gts.append(FrameBoxes(f"{f:06d}", gt, types, ignored=ignored))
        preds.append(FrameBoxes(f"{f:06d}", pred, ptypes, scores=scores))
    return gts, preds


def test_a_draw_is_scored_as_score_frames_scores_those_frames():
    gts, preds = varied_frames()
    per_class = {name: per_frame_headline(gts, preds, name) for name in ("Pothole", "Tree")}
    everything = np.arange(len(gts))
    assert resampled_map(per_class, everything) == pytest.approx(score_frames(gts, preds).mAP, abs=1e-12)
    rng = np.random.default_rng(5)
    for _ in range(4):
        idx = rng.integers(0, len(gts), len(gts))  # repeats: the same frame twice counts twice
        want = score_frames([gts[i] for i in idx], [preds[i] for i in idx]).mAP
        assert resampled_map(per_class, idx) == pytest.approx(want, abs=1e-12)


def test_interval_spreads_over_varied_frames_and_is_seeded():
    gts, preds = varied_frames()
    a = bootstrap_map(gts, preds, resamples=60, seed=3)
    assert a.mAP == pytest.approx(score_frames(gts, preds).mAP)
    assert a.samples.shape == (60,) and len(np.unique(a.samples)) > 10
    assert a.low < a.high
    assert (a.low, a.high) == tuple(np.percentile(a.samples, [2.5, 97.5]))
    b = bootstrap_map(gts, preds, resamples=60, seed=3)
    np.testing.assert_array_equal(a.samples, b.samples)
    assert not np.array_equal(a.samples, bootstrap_map(gts, preds, resamples=60, seed=4).samples)
    d = a.to_json_dict()
    assert d["resamples"] == 60 and d["seed"] == 3 and d["level"] == 0.95 and d["low"] <= d["high"]


def test_identical_frames_leave_no_spread():
    gts, preds = varied_frames(1)
    gts = [FrameBoxes(f"{i:06d}", gts[0].boxes, gts[0].types, ignored=gts[0].ignored) for i in range(12)]
    preds = [FrameBoxes(f"{i:06d}", preds[0].boxes, preds[0].types, scores=preds[0].scores) for i in range(12)]
    r = bootstrap_map(gts, preds, resamples=20)
    assert r.low == pytest.approx(r.mAP) and r.high == pytest.approx(r.mAP)


def test_paired_difference_scores_both_on_the_same_draws():
    gts, preds = varied_frames()
    worse = [FrameBoxes(p.frame_id, p.boxes + np.array([0.06, -0.04, 0.02, 0, 0, 0, 0.2]), p.types, scores=p.scores)
             for p in preds]
    d = bootstrap_map_difference(gts, preds, worse, resamples=40, seed=7)
    assert d.difference == pytest.approx(score_frames(gts, preds).mAP - score_frames(gts, worse).mAP)
    # the draws are bootstrap_map's for the same seed, so each difference is the two draws' mAPs apart
    a = bootstrap_map(gts, preds, resamples=40, seed=7).samples
    b = bootstrap_map(gts, worse, resamples=40, seed=7).samples
    assert (d.low, d.high) == pytest.approx(tuple(np.percentile(a - b, [2.5, 97.5])))
    assert d.share_above_zero == pytest.approx(np.mean(a - b > 0))
    assert d.difference > 0 and d.low > 0  # shifted boxes are worse on every draw here
    same = bootstrap_map_difference(gts, preds, preds, resamples=10)
    assert (same.difference, same.low, same.high, same.share_above_zero) == (0.0, 0.0, 0.0, 0.0)


def test_bad_arguments_are_refused():
    gts, preds = varied_frames(4)
    with pytest.raises(AgoppError, match="at least 2 draws"):
        bootstrap_map(gts, preds, resamples=1)
    with pytest.raises(AgoppError, match="level must lie in"):
        bootstrap_map(gts, preds, resamples=10, level=1.0)
    with pytest.raises(AgoppError, match="no frames"):
        bootstrap_map([], [], resamples=10)
    with pytest.raises(AgoppError, match="frame ids differ"):
        bootstrap_map(gts, preds[::-1], resamples=10)


def test_cli_adds_the_interval_to_the_table_and_the_json(tmp_path, capsys):
    write_dataset(tmp_path)
    out = tmp_path / "eval.json"
    args = ["--data", str(tmp_path), "--split", "test", "--pred", str(tmp_path / "pred"), "--no-progress"]
    assert eval_main(args + ["--json", str(out), "--bootstrap", "30", "--bootstrap-seed", "2"]) == 0
    table = capsys.readouterr().out
    assert "interval over frames" in table
    d = json.loads(out.read_text())
    assert d["mAP"] == 61.25 and d["mAP_interval"]["mAP"] == 61.25
    assert d["mAP_interval"]["resamples"] == 30 and d["mAP_interval"]["seed"] == 2
    assert d["mAP_interval"]["low"] <= d["mAP_interval"]["high"]
    assert eval_main(args + ["--json", str(out)]) == 0 and "mAP_interval" not in json.loads(out.read_text())
    capsys.readouterr()
    assert eval_main(args + ["--bootstrap", "1"]) == 2
    assert "at least 2 draws" in capsys.readouterr().err
    # the folder against itself: a difference of exactly 0 on every draw
    assert eval_main(args + ["--json", str(out), "--bootstrap", "10", "--compare-pred", str(tmp_path / "pred")]) == 0
    assert "mAP difference +0.00" in capsys.readouterr().out
    diff = json.loads(out.read_text())["mAP_difference"]
    assert diff["difference"] == diff["low"] == diff["high"] == 0.0 and diff["against"] == str(tmp_path / "pred")
    assert eval_main(args + ["--compare-pred", str(tmp_path / "pred")]) == 2
    assert "--compare-pred needs --bootstrap N" in capsys.readouterr().err
