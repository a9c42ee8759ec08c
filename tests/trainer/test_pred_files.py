"""agopp-eval --save-pred's files: the ground truth written as predictions reads back as the same
labels (to the files' 4 decimals) with their scores, and scores as perfect predictions."""

import numpy as np
import pytest

from agopp.runtime.errors import AgoppError
from agopp.runtime.formats.kitti import read_labels
from agopp.trainer.eval.pred_files import write_pred_files
from agopp.trainer.eval.score import FrameBoxes, load_gt_frame, load_split, score_frames
from synthetic_scenes import write_dataset


def test_ground_truth_written_as_predictions_reads_back_as_its_labels(tmp_path):
    root = write_dataset(tmp_path / "data", 3, seed=3)
    ids = ["000000", "000001", "000002"]
    gts = [load_gt_frame(root, i)[0] for i in ids]
    preds = [FrameBoxes(g.frame_id, g.boxes, g.types, scores=np.linspace(0.9, 0.5, len(g.boxes))) for g in gts]
    preds[1] = FrameBoxes("000001", np.zeros((0, 7)), (), scores=np.zeros(0))  # a frame without boxes
    out = tmp_path / "pred"
    write_pred_files(root, preds, out, progress=False)
    assert sorted(p.name for p in out.iterdir()) == [f"{i}.txt" for i in ids]
    assert (out / "000001.txt").read_text() == ""
    for i, pred in zip(ids, preds):
        if i == "000001":
            continue
        truth = read_labels(root / "training" / "label_2" / f"{i}.txt", allow_score=False)
        written = read_labels(out / f"{i}.txt")
        assert len(truth) == len(written) > 0
        for t, w, score in zip(truth, written, pred.scores):
            assert w.type == t.type and w.occluded == t.occluded
            np.testing.assert_allclose([w.h, w.w, w.l, w.x, w.y, w.z, w.rotation_y, w.alpha, w.truncated, *w.bbox],
                                       [t.h, t.w, t.l, t.x, t.y, t.z, t.rotation_y, t.alpha, t.truncated, *t.bbox],
                                       atol=1.01e-2)  # bbox and truncation at 2 decimals, the rest at 4
            np.testing.assert_allclose([w.h, w.w, w.l, w.x, w.y, w.z, w.rotation_y],
                                       [t.h, t.w, t.l, t.x, t.y, t.z, t.rotation_y], atol=1.01e-4)
            assert w.score == pytest.approx(score, abs=1e-6)
    # scored: frames 0 and 2 perfect, frame 1's boxes all missed
    _, read_back = load_split(root, "test", out, progress=False)
    kept = [0, 2]
    result = score_frames([gts[k] for k in kept], [read_back[k] for k in kept])
    for name in ("Pothole", "Tree"):
        n = result.classes[name].n_gt
        if n:
            assert result.classes[name].ap["3d@0.5"] == pytest.approx(100.0 if n > 40 else (n - 1) / 40 * 100)


def test_predictions_without_scores_are_refused(tmp_path):
    root = write_dataset(tmp_path / "data", 1, seed=3)
    gt = load_gt_frame(root, "000000")[0]
    with pytest.raises(AgoppError, match="predictions need scores"):
        write_pred_files(root, [gt], tmp_path / "pred", progress=False)
