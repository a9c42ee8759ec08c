"""What the ROS 2 and Foxglove tests share: agopp-run as a subprocess, real rclpy nodes in theirs,
a DDS domain id of their own per test (so parallel runs never hear each other), the vision_msgs
build rclpy needs (vision_msgs_build.py), and the sample as a depth folder without colour."""

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
AGOPP_RUN = [sys.executable, "-c", "from agopp.runtime.cli import entry; entry()"]
NODES = HERE / "rclpy_nodes.py"
# the sample frames' camera mount, fixed for the runs that compare a ROS 2 source with a replay
MOUNT = "height=1.32,pitch=34.8,roll=0"
N_FRAMES = 6
_domains = itertools.count()


def new_domain_id() -> int:
    """A ROS domain id (0..232) no other test of this or a parallel run takes at the same time."""
    return 20 + (os.getpid() * 13 + next(_domains)) % 200


def run_agopp(args, timeout=240, env=None, **kw):
    return subprocess.run([*AGOPP_RUN, *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          env=env or dict(os.environ), **kw)


def jsonl(path):
    return [json.loads(line) for line in Path(path).read_text().splitlines()]


@pytest.fixture(scope="session")
def vision_msgs_prefix(request):
    """The rclpy side's vision_msgs, built once per cache (about a minute the first time)."""
    pytest.importorskip("rclpy", reason="the ros-rclpy wheels (the dev extra) are not installed")
    from vision_msgs_build import build_vision_msgs

    return build_vision_msgs(Path(request.config.cache.mkdir("agopp_vision_msgs")))


@pytest.fixture
def rclpy_env(vision_msgs_prefix):
    from vision_msgs_build import rclpy_env as make_env

    def env(domain_id):
        return make_env(vision_msgs_prefix, domain_id)

    return env


@pytest.fixture(scope="session")
def sample_depth_folder(tmp_path_factory):
    """The sample's test frames as a depth folder (depth PNGs and one intrinsics.json, no colour),
    and the list of frames for the rclpy camera node: png, K, stamp."""
    from agopp.runtime.formats.kitti import DepthFolderInfo, read_calib, write_intrinsics_json
    from agopp.runtime.model_files import SAMPLE_DIR

    out = tmp_path_factory.mktemp("sample_depth")
    frames = []
    K = None
    for i, png in enumerate(sorted((SAMPLE_DIR / "training" / "depth").glob("*.png"))[:N_FRAMES]):
        target = out / f"{i:08d}.png"
        target.write_bytes(png.read_bytes())
        k = read_calib(SAMPLE_DIR / "training" / "calib" / f"{png.stem}.txt").intrinsics
        K = K or k
        assert K == k  # one camera: one intrinsics.json
        frames.append({"png": str(target), "K": [k.fx, k.fy, k.cx, k.cy],
                       "stamp_ns": 1_797_000_000_000_000_000 + i * 33_333_333 + 7})
    write_intrinsics_json(out / "intrinsics.json", DepthFolderInfo(K, 0.001))
    (out.parent / "frames.json").write_text(json.dumps(frames))
    return out, out.parent / "frames.json", frames
