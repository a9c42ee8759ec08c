"""VehicleOutputs (Detections -> the JSON line's rows and potholes) and the overlay drawing."""

import json
import math

import numpy as np
import pytest

from agopp.runtime.arrays import Detections
from agopp.runtime.errors import AgoppError
from agopp.runtime.geometry.frames import Intrinsics, Mount
from agopp.runtime.vehicle.draw import camera_projector, draw_vehicle_outputs, tilt_colour_bgr
from agopp.runtime.vehicle.outputs import VehicleFrameOutputs, VehicleOutputs
from agopp.runtime.vehicle.potholes import VehicleGeometry, pothole_report
from agopp.runtime.vehicle.row_tracker import EgoMotion, RowTracker
from agopp.runtime.vehicle.rows import fit_rows

CLASSES = ("Pothole", "Tree")
VEHICLE = VehicleGeometry(1.2, 0.25)


def tree_boxes(heading_deg=5.0, offset_m=0.3, spacing_m=3.2, slope=0.0):
    """Tree boxes of two straight rows (vehicle offset_m left of their centre line), standing on
    ground that rises by `slope` per metre ahead: box centres at varying heights."""
    th = math.radians(heading_deg)
    t, n = np.array([math.cos(th), math.sin(th)]), np.array([-math.sin(th), math.cos(th)])
    xy = np.array([-offset_m * n + lat * n + s * t for lat in (spacing_m / 2, -spacing_m / 2)
                   for s in np.arange(0.6, 6.4, 1.4)])
    z = 1.5 + slope * xy[:, 0]
    return np.column_stack([xy, z, np.full((len(xy), 3), [0.8, 0.8, 3.0]), np.zeros(len(xy))])


def pothole_boxes():
    return np.array([[3.0, 0.6, -0.05, 0.8, 0.5, 0.1, 0.0],  # left track, 2.6 m ahead
                     [1.8, 0.0, -0.04, 0.4, 0.5, 0.08, 0.0]])  # between the tracks, 1.6 m ahead


def detections(trees, potholes, tree_score=0.9):
    boxes = np.concatenate([trees, potholes]).astype(np.float32)
    labels = np.array([1] * len(trees) + [0] * len(potholes), np.int32)
    scores = np.array([tree_score] * len(trees) + [0.8] * len(potholes), np.float32)
    return Detections(boxes, labels, scores)


def test_update_gives_the_json_line_keys():
    trees, holes = tree_boxes(), pothole_boxes()
    out = VehicleOutputs(CLASSES, VEHICLE).update(detections(trees, holes))
    assert set(out) == {"rows", "potholes"}
    assert set(out["rows"]) == {"heading_deg", "offset_m", "spacing_m", "confidence", "age_frames"}
    assert out["rows"]["age_frames"] == 0
    assert out["rows"]["heading_deg"] == pytest.approx(5.0, abs=1e-3)
    assert out["rows"]["offset_m"] == pytest.approx(0.3, abs=1e-4)
    assert out["rows"]["spacing_m"] == pytest.approx(3.2, abs=1e-4)
    # The same as the functions on the float32 boxes, rounded.
    want = fit_rows(trees.astype(np.float32)[:, :2]).to_json()
    assert out["rows"] == want
    assert out["potholes"] == [p.to_json() for p in pothole_report(holes.astype(np.float32), VEHICLE)]
    assert [p["track"] for p in out["potholes"]] == ["between", "left"]  # nearest first
    json.dumps(out)  # plain JSON types only


def test_rows_on_a_slope_match_the_flat_ground():
    flat = VehicleOutputs(CLASSES, VEHICLE).update(detections(tree_boxes(), pothole_boxes()))
    sloped = VehicleOutputs(CLASSES, VEHICLE).update(detections(tree_boxes(slope=0.15), pothole_boxes()))
    assert sloped["rows"] == flat["rows"]


def test_no_trees_is_null_rows_and_no_potholes_is_an_empty_list():
    out = VehicleOutputs(CLASSES, VEHICLE).update(Detections.empty())
    assert out == {"rows": None, "potholes": []}
    assert json.dumps(out) == '{"rows": null, "potholes": []}'


def test_the_tracker_keeps_rows_through_a_frame_without_trees():
    outputs = VehicleOutputs(CLASSES, VEHICLE, RowTracker(n_frames=3))
    first = outputs.update(detections(tree_boxes(heading_deg=0.0, offset_m=0.0), np.zeros((0, 7))))
    # Half a metre ahead, nothing seen: the rows are the first frame's trees, carried back 0.5 m.
    # Marked one frame old, its confidence scaled by 1 - 1/3 (the tracker's window of 3 frames).
    second = outputs.update(Detections.empty(), EgoMotion(0.5, 0.0, 0.0))
    assert second["rows"] == {**first["rows"], "age_frames": 1,
                              "confidence": round(outputs.last.rows.confidence, 3)}
    assert outputs.last.rows.confidence == pytest.approx(fit_rows(tree_boxes(heading_deg=0.0, offset_m=0.0)[:, :2]
                                                                  - [0.5, 0.0]).confidence * 2 / 3, rel=1e-9)
    assert outputs.last.rows is not None and outputs.last.potholes == ()
    outputs.reset()
    assert outputs.update(Detections.empty())["rows"] is None


def test_min_score_leaves_weak_detections_out():
    out = VehicleOutputs(CLASSES, VEHICLE, min_score=0.95).update(detections(tree_boxes(), pothole_boxes()))
    assert out["rows"] is None and out["potholes"] == []


def test_classes_must_include_tree_and_pothole():
    with pytest.raises(AgoppError, match="lack \\['Pothole'\\]"):
        VehicleOutputs(("Tree", "Car"), VEHICLE)


def birds_eye(points_vehicle):
    """A 200 x 200 bird's-eye view: 25 px a metre, the vehicle at the bottom centre."""
    p = np.asarray(points_vehicle, dtype=np.float64)
    return np.stack([100.0 - 25.0 * p[:, 1], 190.0 - 25.0 * p[:, 0]], axis=1)


def test_drawing_in_a_birds_eye_view():
    outputs = VehicleOutputs(CLASSES, VEHICLE)
    holes = np.array([[3.0, 0.6, -0.05, 0.8, 0.5, 0.1, 0.0], [5.0, -2.0, -0.05, 0.8, 0.5, 0.1, 0.0]])
    outputs.update(detections(tree_boxes(heading_deg=0.0, offset_m=0.0, spacing_m=3.2), holes))
    image = draw_vehicle_outputs(np.zeros((200, 200, 3), np.uint8), outputs.last, birds_eye)
    # Rows at y = +-1.6 -> columns 60 and 140; the centre line at column 100.
    row = 190 - 25 * 3  # x = 3 m
    assert tuple(image[row, 60]) == (255, 200, 0) and tuple(image[row, 140]) == (255, 200, 0)
    centre = image[row - 25, 100].astype(int)  # a 1 px anti-aliased line: yellow, dimmed
    assert centre[0] == 0 and centre[1] == centre[2] > 150
    # The left-track pothole (4.76 deg) drawn near red at its near edge x = 2.6 -> row 125, y 0.35..0.85.
    edge = image[190 - 65, 100 - 21:100 - 9]
    want = tilt_colour_bgr(4.763641690726178)
    assert any(tuple(px) == want for px in edge)
    # The outside pothole (tilt 0) pure green at its far edge x = 5.4 -> row 55, y -2.25..-1.75.
    assert any(tuple(px) == (0, 255, 0) for px in image[55, 144:156])


def test_tilt_colours():
    assert tilt_colour_bgr(0.0) == (0, 255, 0)
    assert tilt_colour_bgr(2.5) == (0, 128, 128)
    assert tilt_colour_bgr(5.0) == tilt_colour_bgr(12.0) == (0, 0, 255)


def test_drawing_in_the_camera_view_survives_points_behind_the_camera():
    tracker = RowTracker(n_frames=1, x_range_m=(-4.0, 8.0))
    trees = tree_boxes(heading_deg=10.0)
    trees[:2, 0] -= 3.0  # trees behind the vehicle: project to inf, their segments are skipped
    outputs = VehicleOutputs(CLASSES, VEHICLE, tracker)
    outputs.update(detections(trees, pothole_boxes()))
    project = camera_projector(Intrinsics(424.0, 424.0, 423.5, 239.5), Mount(1.2, 18.0))
    image = draw_vehicle_outputs(np.zeros((480, 848, 3), np.uint8), outputs.last, project)
    assert image.any()
    draw_vehicle_outputs(image, VehicleFrameOutputs(None, ()), project)  # nothing to draw is fine
