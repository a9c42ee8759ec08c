"""agopp-run refuses a numeric option or mount value outside its range with one `error:` line
naming the option and exit 2, before any model loads or output opens (the cases of issue 23's
table, and the edges on either side)."""

import argparse

import pytest

from agopp.runtime.cli import build_parser, check_options, main
from agopp.runtime.geometry.frames import Mount
from agopp.runtime.model_files import SAMPLE_DIR
from agopp.runtime.sinks.run_sinks import check_snapshot_frames
from agopp.runtime.sources.mount_file import parse_mount_argument
from agopp.runtime.sources.replay import open_replay

BAD = [
    (["--max-frames", "-1"], "--max-frames must be >= 1, got -1"),
    (["--max-frames", "0"], "--max-frames must be >= 1, got 0"),
    (["--score-threshold", "nan"], "--score-threshold must be within [0, 1], got nan"),
    (["--score-threshold", "2"], "--score-threshold must be within [0, 1], got 2.0"),
    (["--score-threshold", "-1"], "--score-threshold must be within [0, 1], got -1.0"),
    (["--score-threshold", "inf"], "--score-threshold must be within [0, 1], got inf"),
    (["--threads", "0"], "--threads must be >= 1, got 0"),
    (["--threads", "-3"], "--threads must be >= 1, got -3"),
    (["--pixel-stride", "0"], "--pixel-stride must be >= 1, got 0"),
    (["--mount-frames", "0"], "--mount-frames must be >= 1, got 0"),
    (["--video-fps", "0"], "--video-fps must be > 0, got 0.0"),
    (["--video-fps", "-5"], "--video-fps must be > 0, got -5.0"),
    (["--video-fps", "nan"], "--video-fps must be > 0, got nan"),
    (["--fps", "0"], "--fps must be > 0, got 0.0"),
    (["--resolution", "60000x60000"], "--resolution '60000x60000': at most 4096 pixels a side"),
    (["--resolution", "640x0"], "--resolution '640x0': expected WIDTHxHEIGHT"),
    (["--mount", "height=1.2,pitch=95"], "--mount 'height=1.2,pitch=95': mount pitch must be within +-90 degrees, got 95"),
    (["--mount", "height=1.2,roll=-91"], "--mount 'height=1.2,roll=-91': mount roll must be within +-90 degrees, got -91"),
    (["--mount", "height=1.2,yaw=180"], "--mount 'height=1.2,yaw=180': mount yaw must be within +-90 degrees, got 180"),
    (["--mount", "height=1e9,pitch=18"], "--mount 'height=1e9,pitch=18': mount height must be > 0 and <= 10 m, got 1e+09"),
    (["--mount", "height=0,pitch=18"], "--mount 'height=0,pitch=18': mount height must be > 0 and <= 10 m, got 0"),
    (["--mount", "height=nan"], "--mount 'height=nan': mount height must be a finite number, got nan"),
    (["--mount", "height=1.2,pitch=18,pitch=5"], "--mount 'height=1.2,pitch=18,pitch=5': pitch given twice"),
    (["--mount", "height=1.2,height=1.5"], "--mount 'height=1.2,height=1.5': height given twice"),
    (["--vehicle", "track=0"], "--vehicle 'track=0': track_m must be a finite number > 0"),
    (["--snapshot", "shots", "--snapshot-frames", "-1"], "--snapshot-frames '-1': expected frame indices >= 0"),
    # the sample has 8 frames: a snapshot past them would be written never, without a word
    (["--snapshot", "shots", "--snapshot-frames", "8"],
     "--snapshot-frames '8': frame 8 is past the run's last frame (8 frames, from 0)"),
    (["--snapshot", "shots", "--snapshot-frames", "0,100", "--max-frames", "3"],
     "--snapshot-frames '0,100': frame 100 is past the run's last frame (3 frames, from 0)"),
    (["--snapshot", "shots", "--loop", "--max-frames", "20", "--snapshot-frames", "20"],
     "--snapshot-frames '20': frame 20 is past the run's last frame (20 frames, from 0)"),
]


@pytest.mark.parametrize("extra, message", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_a_value_out_of_range_is_refused_before_anything_opens(tmp_path, capsys, monkeypatch, extra, message):
    monkeypatch.chdir(tmp_path)
    # a model folder that does not exist: a check that came after the model load would name it instead
    rc = main(["--replay", "sample", "--model", str(tmp_path / "no-model"), "--quiet",
               "--jsonl", str(tmp_path / "out" / "x.jsonl"), "--video", str(tmp_path / "out" / "x.mp4"), *extra])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("error: "), err
    assert err[0].startswith(f"error: {message}"), err[0]
    assert list(tmp_path.iterdir()) == []  # no output folder, file or snapshot folder made


def args_of(*extra: str) -> argparse.Namespace:
    return build_parser().parse_args(["--replay", "sample", *extra])


def test_the_edges_of_each_range_are_accepted():
    check_options(args_of("--score-threshold", "0", "--threads", "1", "--pixel-stride", "1", "--max-frames", "1",
                          "--mount-frames", "1", "--fps", "0.001", "--video-fps", "0.5"))
    check_options(args_of("--score-threshold", "1", "--resolution", "4096x4096"))
    assert parse_mount_argument("height=10,pitch=90,roll=-90,yaw=90") == Mount(10.0, 90.0, -90.0, 90.0)
    assert parse_mount_argument("height=0.001,pitch=-90") == Mount(0.001, -90.0, 0.0, 0.0)


def test_snapshot_frames_within_the_run_are_accepted():
    sample = open_replay(SAMPLE_DIR)
    check_snapshot_frames(args_of("--snapshot", "s", "--snapshot-frames", "0,7"), sample)
    check_snapshot_frames(args_of("--snapshot", "s", "--snapshot-frames", "all"), sample)
    check_snapshot_frames(args_of("--snapshot", "s", "--loop", "--snapshot-frames", "100"), sample)  # no end
    check_snapshot_frames(args_of("--snapshot", "s", "--loop", "--max-frames", "20", "--snapshot-frames", "19"), sample)


def test_a_mount_file_out_of_range_is_refused_too(tmp_path, capsys):
    (tmp_path / "m.yaml").write_text("height: 1.2\npitch: 1.57e2\n")
    assert main(["--replay", "sample", "--mount", str(tmp_path / "m.yaml"), "--model", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "mount pitch must be within +-90 degrees, got 157" in err[0], err
