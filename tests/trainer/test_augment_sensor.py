"""The sensor augmentation's exact geometry against DATASET.md's matrices, written out here."""

import math

import numpy as np
import pytest

from agopp.runtime.geometry.frames import Mount, points_in_boxes_mask
from agopp.trainer.augment import AugmentConfig, augment_frame
from agopp.trainer.augment_sensor import (
    TREE_BOX_CAP_M,
    SensorAugmentConfig,
    add_depth_noise,
    apply_mount_error,
    augment_sensor,
    hole_mask,
    optical_depth,
    points_in_boxes_near,
    scale_objects,
)

A = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
OFF = SensorAugmentConfig(object_scale_probability=0.0, depth_noise_probability=0.0, dropout_probability=0.0,
                          hole_probability=0.0, mount_probability=0.0)


def rx(a):
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def ry(a):
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def rz(a):
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def tilt(pitch_deg, roll_deg=0.0, yaw_deg=0.0):
    return rz(math.radians(roll_deg)) @ rx(math.radians(pitch_deg)) @ ry(math.radians(yaw_deg))


def vehicle_from_optical(x_opt, h, R):
    """DATASET.md: X_vehicle = A^-1 . R_tilt^T . X_optical + C."""
    return x_opt @ R @ np.linalg.inv(A).T + np.array([0.0, 0.0, h])


def optical_points(seed, n=500):
    r = np.random.default_rng(seed)
    z = r.uniform(0.4, 6.0, n)
    return np.column_stack([z * r.uniform(-0.9, 0.9, n), z * r.uniform(-0.6, 0.6, n), z])


def as_cloud(xyz):
    return np.column_stack([xyz, np.linspace(0, 1, len(xyz))]).astype(np.float32)


@pytest.mark.parametrize("seed", range(3))
def test_mount_error_is_the_back_projection_with_the_wrong_mount_level_camera(seed):
    # A camera without tilt: the wrong mount (h + dh, pitch dp, roll dr) is exactly Q.
    h, dp, dr, dh = 0.9, 1.7, -1.2, 0.04
    x_opt = optical_points(seed)
    true = vehicle_from_optical(x_opt, h, tilt(0.0))
    wrong = vehicle_from_optical(x_opt, h + dh, tilt(dp, dr))
    got = apply_mount_error(as_cloud(true), Mount(h), math.radians(dp), math.radians(dr), dh)
    np.testing.assert_allclose(got[:, :3], wrong, atol=2e-6)
    np.testing.assert_array_equal(got[:, 3], as_cloud(true)[:, 3])


@pytest.mark.parametrize("seed", range(3))
def test_mount_error_is_a_pitch_error_for_a_pitched_camera(seed):
    h, pitch, dp, dh = 1.3, 18.0, -2.0, -0.05
    x_opt = optical_points(seed)
    true = vehicle_from_optical(x_opt, h, tilt(pitch))
    wrong = vehicle_from_optical(x_opt, h + dh, tilt(pitch + dp))
    got = apply_mount_error(as_cloud(true), Mount(h, pitch), math.radians(dp), 0.0, dh)
    np.testing.assert_allclose(got[:, :3], wrong, atol=2e-6)


def test_depth_noise_moves_points_along_their_rays():
    mount = Mount(1.2, 18.0, 1.5, -2.0)
    R = tilt(18.0, 1.5, -2.0)
    x_opt = optical_points(5)
    cloud = as_cloud(vehicle_from_optical(x_opt, 1.2, R))
    noise = np.random.default_rng(0).normal(0, 0.05, len(cloud))
    got = add_depth_noise(cloud, mount, noise)
    want = vehicle_from_optical(x_opt * ((x_opt[:, 2] + noise) / x_opt[:, 2])[:, None], 1.2, R)
    np.testing.assert_allclose(got[:, :3], want, atol=3e-6)
    np.testing.assert_allclose(optical_depth(got, mount), x_opt[:, 2] + noise, atol=3e-6)


def test_scaled_object_points_stay_inside_the_scaled_box():
    r = np.random.default_rng(3)
    boxes = np.array([[2.0, 0.5, 1.0, 1.2, 0.9, 2.0, 0.6], [3.5, -1.5, -0.1, 0.6, 0.4, 0.2, -1.1]], np.float32)
    inner = []
    for b in boxes:  # points filling each box, in its own axes
        local = r.uniform(-0.5, 0.5, (300, 3)) * b[3:6]
        c, s = math.cos(b[6]), math.sin(b[6])
        inner.append(local @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + b[:3])
    outside = np.column_stack([r.uniform(5, 6, 100), r.uniform(-3, 3, 100), r.uniform(0, 1, 100)])
    cloud = as_cloud(np.concatenate(inner + [outside]))
    sxy, sz = np.array([1.5, 0.7]), np.array([1.2, 0.8])
    p, b = scale_objects(cloud, boxes, np.array([True, True]), sxy, sz)
    np.testing.assert_allclose(b[:, 3], boxes[:, 3] * sxy, rtol=1e-6)
    np.testing.assert_allclose(b[:, 5], boxes[:, 5] * sz, rtol=1e-6)
    # the tree keeps its bottom on the ground, the pothole its rim (top at z = 0)
    assert b[0, 2] - b[0, 5] / 2 == pytest.approx(boxes[0, 2] - boxes[0, 5] / 2, abs=1e-6)
    assert b[1, 2] + b[1, 5] / 2 == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_array_equal(b[:, [0, 1, 6]], boxes[:, [0, 1, 6]])
    inside = points_in_boxes_mask(p, b)
    assert inside[0, :300].all() and inside[1, 300:600].all()
    np.testing.assert_array_equal(p[600:], cloud[600:])
    # one point by hand: the first box's bottom centre + its local x axis * 0.5 m -> * 1.5
    c, s = math.cos(0.6), math.sin(0.6)
    one = as_cloud(np.array([[2.0 + 0.5 * c, 0.5 + 0.5 * s, 0.0]]))
    p1, _ = scale_objects(one, boxes[:1], np.array([True]), sxy[:1], sz[:1])
    np.testing.assert_allclose(p1[0, :3], [2.0 + 0.75 * c, 0.5 + 0.75 * s, 0.0], atol=1e-6)


def test_a_tree_at_the_cap_keeps_its_height_and_none_grows_past_it():
    boxes = np.array([[2.0, -1.0, 1.5, 1.0, 1.0, TREE_BOX_CAP_M, 0.0], [2.0, 1.5, 1.3, 1.0, 1.0, 2.6, 0.0]],
                     np.float32)
    cfg = SensorAugmentConfig(object_scale_probability=1.0, object_scale_z=((1.29, 1.3), (1.29, 1.3)),
                              object_scale_xy=((1.0, 1.0), (1.0, 1.0)), depth_noise_probability=0.0,
                              dropout_probability=0.0, hole_probability=0.0, mount_probability=0.0)
    _, b = augment_sensor(np.zeros((0, 4), np.float32), boxes, np.array([1, 1]), np.zeros((0, 7)), Mount(1.0),
                          cfg, np.random.default_rng(0))
    np.testing.assert_allclose(b[:, 5], [TREE_BOX_CAP_M, TREE_BOX_CAP_M], rtol=1e-6)


def test_an_object_is_not_scaled_into_its_neighbour():
    boxes = np.array([[2.0, 0.0, 1.0, 1.0, 1.0, 2.0, 0.0], [2.0, 1.05, 1.0, 1.0, 1.0, 2.0, 0.0]], np.float32)
    cfg = SensorAugmentConfig(object_scale_probability=1.0, object_scale_xy=((1.3, 1.3), (1.3, 1.3)),
                              depth_noise_probability=0.0, dropout_probability=0.0, hole_probability=0.0,
                              mount_probability=0.0)
    _, b = augment_sensor(np.zeros((0, 4), np.float32), boxes, np.array([1, 1]), np.zeros((0, 7)), Mount(1.0),
                          cfg, np.random.default_rng(0))
    np.testing.assert_array_equal(b, boxes)


@pytest.mark.parametrize("seed", range(4))
def test_dropout_removes_floor_f_n_points(seed):
    cloud = as_cloud(vehicle_from_optical(optical_points(seed, 1000), 1.0, tilt(10.0)))
    cfg = SensorAugmentConfig(**{**OFF.__dict__, "dropout_probability": 1.0, "dropout_max_fraction": 0.4})
    got, _ = augment_sensor(cloud, np.zeros((0, 7)), np.zeros(0), np.zeros((0, 7)), Mount(1.0, 10.0), cfg,
                            np.random.default_rng(seed))
    r = np.random.default_rng(seed)
    r.random()
    f = r.uniform(0.0, 0.4)
    assert len(got) == 1000 - math.floor(f * 1000)
    # the kept points are points of the cloud, in order
    idx = np.flatnonzero((cloud[:, None, :] == got[None, :, :]).all(axis=2).any(axis=1))
    np.testing.assert_array_equal(cloud[idx], got)


def test_holes_remove_exactly_the_rays_within_the_disc():
    x_opt = optical_points(9, 2000)
    mount = Mount(1.1, 12.0, -2.0, 0.0)
    cloud = as_cloud(vehicle_from_optical(x_opt, 1.1, tilt(12.0, -2.0)))
    centres, radii = np.array([[0.1, -0.05], [-0.4, 0.2]]), np.array([0.08, 0.05])
    uv = x_opt[:, :2] / x_opt[:, 2:3]
    want = (np.hypot(*(uv - centres[0]).T) <= 0.08) | (np.hypot(*(uv - centres[1]).T) <= 0.05)
    got = hole_mask(cloud, mount, centres, radii)
    assert want.sum() > 20
    np.testing.assert_array_equal(got, want)


def test_all_steps_on_are_seeded_and_keep_the_boxes_of_unscaled_objects():
    x_opt = optical_points(2, 3000)
    mount = Mount(1.0, 15.0)
    cloud = as_cloud(vehicle_from_optical(x_opt, 1.0, tilt(15.0)))
    boxes = np.array([[3.0, 0.0, 1.2, 1.2, 1.0, 2.4, 0.3]], np.float32)
    cfg = SensorAugmentConfig(object_scale_probability=0.0, depth_noise_probability=1.0, dropout_probability=1.0,
                              hole_probability=1.0, mount_probability=1.0)
    a = augment_sensor(cloud, boxes, np.array([1]), np.zeros((0, 7)), mount, cfg, np.random.default_rng(4))
    b = augment_sensor(cloud, boxes, np.array([1]), np.zeros((0, 7)), mount, cfg, np.random.default_rng(4))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], boxes)  # the mount error moves the cloud, never the truth
    assert len(a[0]) < len(cloud)


def test_augment_frame_without_sensor_draws_as_before_and_with_it_needs_the_mount():
    cloud = as_cloud(vehicle_from_optical(optical_points(1), 1.0, tilt(10.0)))
    boxes = np.array([[3.0, 0.0, 1.2, 1.2, 1.0, 2.4, 0.3]], np.float32)
    none = np.zeros((0, 7), np.float32)
    base = AugmentConfig(sample_counts=(0, 0))
    a = augment_frame(cloud, boxes, np.array([1]), none, base, np.random.default_rng(3))
    b = augment_frame(cloud, boxes, np.array([1]), none, AugmentConfig(sample_counts=(0, 0), sensor=OFF),
                      np.random.default_rng(3), mount=Mount(1.0, 10.0))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="mount"):
        augment_frame(cloud, boxes, np.array([1]), none, AugmentConfig(sensor=OFF), np.random.default_rng(3))


def test_old_train_configs_load_with_the_sensor_augmentation_off():
    pytest.importorskip("torch")
    from agopp.trainer.train_config import TrainConfig

    new = TrainConfig()
    assert new.augment.sensor == SensorAugmentConfig()
    assert TrainConfig.from_dict(new.to_dict()) == new
    old = new.to_dict()
    del old["augment"]["sensor"]
    assert TrainConfig.from_dict(old).augment.sensor is None
    typo = new.to_dict()
    typo["augment"]["sensor"]["dropout_prob"] = 0.1
    with pytest.raises(Exception, match="unknown key"):
        TrainConfig.from_dict(typo)


@pytest.mark.parametrize("seed", range(3))
def test_points_in_boxes_near_is_points_in_boxes_mask(seed):
    r = np.random.default_rng(seed)
    boxes = np.column_stack([r.uniform(0, 6, 8), r.uniform(-4, 4, 8), r.uniform(-0.2, 1.5, 8), r.uniform(0.2, 3, 8),
                             r.uniform(0.2, 3, 8), r.uniform(0.1, 3, 8), r.uniform(-math.pi, math.pi, 8)])
    # points spread over the scene, and points on each box's corners and faces (the eps of the test)
    spread = np.column_stack([r.uniform(-1, 7, 20000), r.uniform(-5, 5, 20000), r.uniform(-0.5, 3, 20000)])
    corners = []
    for x, y, z, dx, dy, dz, t in boxes:
        u = r.choice([-0.5, 0.5], (200, 3)) * [dx, dy, dz] * r.choice([1.0, 1.0 - 1e-7, 1.0 + 1e-7, 0.9], (200, 1))
        c, s = math.cos(t), math.sin(t)
        corners.append(np.column_stack([x + c * u[:, 0] - s * u[:, 1], y + s * u[:, 0] + c * u[:, 1], z + u[:, 2]]))
    cloud = as_cloud(np.concatenate([spread] + corners))
    want = points_in_boxes_mask(cloud, boxes)
    assert want.sum() > 1000 and (~want[:, 20000:]).sum() > 0
    np.testing.assert_array_equal(points_in_boxes_near(cloud, boxes), want)
    np.testing.assert_array_equal(points_in_boxes_near(cloud[:0], boxes), want[:, :0])
    np.testing.assert_array_equal(points_in_boxes_near(cloud, boxes[:0]), want[:0])
