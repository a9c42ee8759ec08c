"""The small pieces under the ROS 2 and Foxglove outputs, against independent computations: the DDS
structs against rosbags' CDR, the camera transform against the geometry module, the ROS 2
source's CameraInfo matching, topic names and [HOST:]PORT."""

import math

import numpy as np
import pytest

from agopp.runtime.errors import AgoppError

pytest.importorskip("rosbags")


def rotation_from_quaternion(x, y, z, w):
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_dds_structs_serialize_to_rosbags_bytes():
    """The IDL structs built from the type store give, byte for byte, the CDR that agopp hands to
    cyclonedds' C layer: so what goes on the wire is what a reader of that type decodes."""
    pytest.importorskip("cyclonedds")
    from agopp.runtime.arrays import Detections
    from agopp.runtime.ros2.dds import IdlTypes, dds_type_name, import_cyclonedds
    from agopp.runtime.ros2.messages import CAMERA_INFO, DETECTIONS, IMAGE, MARKERS, POINT_CLOUD, MessageStore
    from agopp.runtime.vehicle.outputs import VehicleFrameOutputs

    store = MessageStore()
    types = IdlTypes(store, import_cyclonedds())
    rng = np.random.default_rng(0)
    boxes = rng.uniform(-3, 3, (5, 7)).astype(np.float32)
    det = Detections(boxes, np.array([0, 1, 1, 0, 1], np.int32), rng.uniform(0, 1, 5).astype(np.float32))
    stamp = 1_797_000_000_123_456_789
    msgs = {DETECTIONS: store.detection_array(det, stamp, "base_link", ("Pothole", "Tree")),
            MARKERS: store.marker_array(det, VehicleFrameOutputs(None, ()), stamp, "base_link", ("Pothole", "Tree")),
            POINT_CLOUD: store.point_cloud(rng.uniform(0, 5, (100, 4)).astype(np.float32), stamp, "base_link"),
            IMAGE: store.depth_image(rng.integers(0, 9000, (4, 6)).astype(np.uint16), stamp, "cam"),
            CAMERA_INFO: store.camera_info(424.0, 424.0, 423.5, 239.5, 848, 480, stamp, "cam")}
    for msgtype, msg in msgs.items():
        cdr = store.serialize(msg)
        struct = types.struct(msgtype)
        assert struct.__idl_typename__ == dds_type_name(msgtype)
        assert struct.deserialize(cdr).serialize(use_version_2=False) == cdr, msgtype


def test_names():
    from agopp.runtime.ros2.dds import check_topic_name, dds_topic_name, dds_type_name

    assert dds_topic_name("/agopp/detections") == "rt/agopp/detections"
    assert dds_type_name("vision_msgs/msg/Detection3DArray") == "vision_msgs::msg::dds_::Detection3DArray_"
    assert check_topic_name("/camera/depth/image_raw", "--x") == "/camera/depth/image_raw"
    for bad in ("camera", "/", "/a//b", "/a/", "/1a", "/a-b", "/a__b", "/é"):
        with pytest.raises(AgoppError, match="expected a ROS 2 topic name"):
            check_topic_name(bad, "--x")


def test_host_port():
    pytest.importorskip("foxglove")
    from agopp.runtime.sinks.foxglove import parse_host_port

    assert parse_host_port("8765") == ("127.0.0.1", 8765)
    assert parse_host_port("0.0.0.0:0") == ("0.0.0.0", 0)
    assert parse_host_port("[::1]:9000") == ("::1", 9000)
    for bad in ("65536", "-1", "host:", ":80", "80.5", ""):
        with pytest.raises(AgoppError, match=r"expected \[HOST:\]PORT"):
            parse_host_port(bad)


@pytest.mark.parametrize("height, pitch, roll, yaw", [(1.2, 18, 0, 0), (1.32, 34.8, 0.86, 0), (0.8, -5, 3, 12)])
def test_camera_transform_is_the_geometry_modules(height, pitch, roll, yaw):
    pytest.importorskip("foxglove")
    from agopp.runtime.geometry.frames import Mount, vehicle_from_optical
    from agopp.runtime.sinks.foxglove import camera_in_vehicle, quaternion_xyzw

    mount = Mount(height, math.radians(pitch), math.radians(roll), math.radians(yaw))
    t, R = camera_in_vehicle(mount)
    q = quaternion_xyzw(R)
    assert np.linalg.norm(q) == pytest.approx(1.0) and q[3] >= 0
    p_optical = np.random.default_rng(1).uniform(-4, 4, (20, 3))
    np.testing.assert_allclose(p_optical @ rotation_from_quaternion(*q).T + t, vehicle_from_optical(p_optical, mount),
                               atol=1e-9)


def test_a_half_turn_quaternion():
    pytest.importorskip("foxglove")
    from agopp.runtime.sinks.foxglove import quaternion_xyzw

    # trace -1: the branch on the largest diagonal entry
    for R, want in ((np.diag([1.0, -1.0, -1.0]), (1, 0, 0, 0)), (np.diag([-1.0, 1.0, -1.0]), (0, 1, 0, 0)),
                    (np.diag([-1.0, -1.0, 1.0]), (0, 0, 1, 0))):
        assert quaternion_xyzw(R) == pytest.approx(want)


def test_camera_info_matching():
    """Ros2Source.info_for: an image takes the info with its own stamp; else, once a later info
    has come, the latest at or before it; else it waits, up to MAX_PENDING images."""
    from agopp.runtime.sources.ros2 import MAX_PENDING, PendingImage, Ros2Source

    infos = [(100, "a"), (200, "b"), (300, "c")]
    match = Ros2Source.info_for
    assert match(PendingImage(0, 200, None), infos, 1) == "b"            # its own
    assert match(PendingImage(0, 250, None), infos, 1) == "b"            # a later one came: the latest before
    assert match(PendingImage(0, 50, None), infos, 1) == "a"             # none before: the oldest there is
    assert match(PendingImage(0, 350, None), infos, 1) is None           # its own may still come
    assert match(PendingImage(0, 350, None), infos, MAX_PENDING + 1) == "c"  # waited long enough
    assert match(PendingImage(0, 350, None), [], MAX_PENDING + 1) is None


def test_info_topic_for():
    from agopp.runtime.sources.ros2 import info_topic_for

    assert info_topic_for("/camera/depth/image_rect_raw") == "/camera/depth/camera_info"



def test_the_types_are_the_same_in_humble_jazzy_and_kilted():
    """MessageStore uses rosbags' Jazzy store; its definitions of every type agopp sends or reads
    are Humble's and Kilted's too (the same RIHS01 hash), so one store serves all three."""
    from rosbags.typesys import Stores, get_typestore

    from agopp.runtime.ros2.messages import CAMERA_INFO, IMAGE, MARKERS, POINT_CLOUD, VEHICLE, MessageStore

    store = MessageStore()
    for msgtype in (MARKERS, POINT_CLOUD, VEHICLE, IMAGE, CAMERA_INFO, "geometry_msgs/msg/PoseWithCovariance"):
        hashes = {get_typestore(s).hash_rihs01(msgtype) for s in (Stores.ROS2_HUMBLE, Stores.ROS2_KILTED)}
        assert hashes == {store.type_hash(msgtype)}, msgtype
