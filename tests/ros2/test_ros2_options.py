"""The ROS 2 and Foxglove options refuse bad input with one `error:` line and exit 2 before anything
opens; without the extras each option names the one to install, and the rest of agopp-run works
(a subprocess in which `import cyclonedds` / `foxglove` / `rosbags` fails as it does without them)."""

import os
import subprocess
import sys

import pytest

from agopp.runtime.cli import main
from conftest import AGOPP_RUN, jsonl

BAD = [
    (["--replay", "sample", "--foxglove", "70000"],
     "--foxglove '70000': expected [HOST:]PORT with PORT in 0..65535, like 8765 or 0.0.0.0:8765"),
    (["--replay", "sample", "--foxglove", "localhost:http"],
     "--foxglove 'localhost:http': expected [HOST:]PORT with PORT in 0..65535, like 8765 or 0.0.0.0:8765"),
    (["--replay", "sample", "--foxglove", ":8765"],
     "--foxglove ':8765': expected [HOST:]PORT with PORT in 0..65535, like 8765 or 0.0.0.0:8765"),
    (["--camera", "ros2", "--mount", "height=1.3"],
     "--camera ros2 needs --depth-topic, the depth Image topic (like /camera/depth/image_raw)"),
    (["--camera", "ros2", "--depth-topic", "camera/depth", "--mount", "height=1.3"],
     "--depth-topic 'camera/depth': expected a ROS 2 topic name like /camera/depth/image_raw"),
    (["--camera", "ros2", "--depth-topic", "/camera/2nd/depth", "--mount", "height=1.3"],
     "--depth-topic '/camera/2nd/depth': expected a ROS 2 topic name like /camera/depth/image_raw"),
    (["--camera", "ros2", "--depth-topic", "/a/b", "--info-topic", "/a b", "--mount", "height=1.3"],
     "--info-topic '/a b': expected a ROS 2 topic name like /camera/depth/image_raw"),
    (["--camera", "ros2", "--depth-topic", "/a/b", "--color-topic", "/a/c", "--mount", "height=1.3"],
     "--color-topic does not apply to --camera ros2 (depth only)"),
    (["--camera", "ros2", "--depth-topic", "/a/b", "--ros2-idle", "-1", "--mount", "height=1.3"],
     "--ros2-idle must be >= 0, got -1.0"),
    (["--replay", "sample", "--ros2", "--ros2-domain", "233"], "--ros2-domain must be within [0, 232], got 233"),
    (["--replay", "sample", "--ros2", "--ros2-domain", "-1"], "--ros2-domain must be within [0, 232], got -1"),
    (["--replay", "sample", "--ros2", "--ros2-wait", "nan"], "--ros2-wait must be >= 0, got nan"),
    (["--replay", "sample", "--ros2", "--ros2-namespace", "agopp"],
     "--ros2-namespace 'agopp': expected a ROS 2 topic name like /camera/depth/image_raw"),
    (["--replay", "sample", "--ros2", "--ros2-frame-id", " "], "--ros2-frame-id must not be empty"),
    (["--replay", "sample", "--ros2-namespace", "/x"], "--ros2-namespace applies to --ros2 or --ros2-bag only"),
    (["--replay", "sample", "--ros2-wait", "3"], "--ros2-wait applies to --ros2 only"),
    (["--replay", "sample", "--info-topic", "/a/b"], "--info-topic applies to --camera ros2 only"),
    (["--replay", "sample", "--ros2-bag-points"], "--ros2-bag-points applies to --ros2-bag only"),
    (["--replay", "sample", "--ros2-domain", "3"], "--ros2-domain applies to --ros2 or --camera ros2 only"),
]


@pytest.mark.parametrize("args, message", BAD, ids=[" ".join(a[2:]) for a, _ in BAD])
def test_bad_options_one_error_line(args, message, tmp_path, capsys):
    out = tmp_path / "run.jsonl"
    assert main([*args, "--jsonl", str(out)]) == 2
    captured = capsys.readouterr()
    assert (captured.out, captured.err) == ("", f"error: {message}\n")
    assert list(tmp_path.iterdir()) == []


def test_a_bad_ros_domain_id_in_the_environment(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "seven")
    assert main(["--replay", "sample", "--ros2", "--jsonl", str(tmp_path / "run.jsonl")]) == 2
    assert capsys.readouterr().err == "error: ROS_DOMAIN_ID='seven': expected a number within 0..232\n"


@pytest.fixture(scope="module")
def hidden(tmp_path_factory):
    """PYTHONPATH folders in which each of the optional packages fails to import."""
    root = tmp_path_factory.mktemp("hidden")
    out = {}
    for name in ("cyclonedds", "foxglove", "rosbags", "rclpy"):
        (root / name / name).mkdir(parents=True)
        (root / name / name / "__init__.py").write_text(
            f'raise ModuleNotFoundError("No module named {name!r}", name={name!r})\n')
        out[name] = root / name / name
    return lambda *names: os.pathsep.join(str(out[n].parent) for n in names)


def run_without(pythonpath, args, cwd):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [pythonpath, os.environ.get("PYTHONPATH")])))
    return subprocess.run([*AGOPP_RUN, *map(str, args)], capture_output=True, text=True, cwd=cwd, env=env, timeout=240)


MISSING = [
    (("cyclonedds",), ["--replay", "sample", "--ros2"],
     "ROS 2 over DDS needs cyclonedds, which is not installed: pip install 'agopp[ros2]'"),
    (("cyclonedds",), ["--camera", "ros2", "--depth-topic", "/cam/depth/image_raw", "--mount", "height=1.3"],
     "ROS 2 over DDS needs cyclonedds, which is not installed: pip install 'agopp[ros2]'"),
    (("rosbags",), ["--replay", "sample", "--ros2-bag", "BAG"],
     "--ros2-bag needs the rosbags package, which is not installed: pip install 'agopp[ros2]'"),
    (("rosbags",), ["--replay", "sample", "--ros2"],
     "ROS 2 messages need the rosbags package, which is not installed: pip install 'agopp[ros2]'"),
    (("foxglove",), ["--replay", "sample", "--foxglove", "8765"],
     "--foxglove and --foxglove-mcap need foxglove-sdk, which is not installed: pip install 'agopp[foxglove]'"),
    (("foxglove",), ["--replay", "sample", "--foxglove-mcap", "run.mcap"],
     "--foxglove and --foxglove-mcap need foxglove-sdk, which is not installed: pip install 'agopp[foxglove]'"),
]


@pytest.mark.parametrize("names, args, message", MISSING, ids=[f"{n[0]}:{a[-2]}" for n, a, _ in MISSING])
def test_a_missing_extra_is_named(names, args, message, hidden, tmp_path):
    r = run_without(hidden(*names), [*args, "--jsonl", "run.jsonl"], tmp_path)
    assert (r.returncode, r.stdout, r.stderr) == (2, "", f"error: {message}\n")
    assert list(tmp_path.iterdir()) == []  # no JSON lines, no bag, no MCAP


def test_the_runtime_runs_without_any_of_them(hidden, tmp_path):
    none = hidden("cyclonedds", "foxglove", "rosbags", "rclpy")
    r = run_without(none, ["--replay", "sample", "--max-frames", "2", "--jsonl", "run.jsonl", "--quiet"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert len(jsonl(tmp_path / "run.jsonl")) == 2
    code = ("import sys, agopp.runtime.cli, agopp.runtime.ros2_options; "
            "print(sorted(m for m in ('cyclonedds', 'foxglove', 'rosbags', 'rclpy', 'mcap') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert (r.returncode, r.stdout) == (0, "[]\n"), r.stderr


def test_a_taken_port_is_one_error_line_and_no_files(tmp_path):
    import socket

    pytest.importorskip("foxglove")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run([*AGOPP_RUN, "--replay", "sample", "--foxglove", f"127.0.0.1:{port}", "--foxglove-mcap",
                            "run.mcap", "--ros2-bag", "bag", "--jsonl", "run.jsonl", "--quiet"],
                           capture_output=True, text=True, cwd=tmp_path, timeout=240)
    assert r.returncode == 2
    (line,) = r.stderr.splitlines()
    assert line.startswith(f"error: --foxglove 127.0.0.1:{port}: cannot serve (")
    assert list(tmp_path.iterdir()) == []
