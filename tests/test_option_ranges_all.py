"""agopp-eval, agopp-synth, agopp-train and agopp-export refuse a numeric option that makes no
sense (negative, zero, nan where nonsense) with one `error:` line naming it and exit 2, before any
work and, for train and export, before torch loads (agopp-run's own table: tests/runtime/
test_option_ranges.py). Each through the installed command's entry function."""

import pytest

from agopp.export.cli import main as export_main
from agopp.runtime.model_files import SAMPLE_DIR
from agopp.trainer.cli import train_main
from agopp.trainer.eval.cli import main as eval_main
from agopp.trainer.synth.cli import main as synth_main

SAMPLE = str(SAMPLE_DIR)

CASES = [
    (eval_main, ["--data", SAMPLE, "--pred", "P", "--bootstrap", "-1"], "--bootstrap must be >= 0, got -1"),
    (eval_main, ["--data", SAMPLE, "--pred", "P", "--bootstrap", "1"],
     "--bootstrap needs at least 2 draws, got 1"),
    (eval_main, ["--data", SAMPLE, "--pred", "P", "--bootstrap", "10", "--bootstrap-seed", "-3"],
     "--bootstrap-seed must be >= 0, got -3"),
    (synth_main, ["--frames", "0", "--seed", "1"], "--frames must be >= 1, got 0"),
    (synth_main, ["--frames", "-2", "--seed", "1"], "--frames must be >= 1, got -2"),
    (synth_main, ["--frames", "2", "--seed", "-1"], "--seed must be >= 0, got -1"),
    (synth_main, ["--frames", "2", "--seed", "1", "--workers", "0"], "--workers must be >= 1, got 0"),
    (train_main, ["--epochs", "0"], "--epochs must be >= 1, got 0"),
    (train_main, ["--batch-size", "-4"], "--batch-size must be >= 1, got -4"),
    (train_main, ["--lr", "nan"], "--lr must be > 0, got nan"),
    (train_main, ["--lr", "0"], "--lr must be > 0, got 0.0"),
    (train_main, ["--lr", "inf"], "--lr must be > 0, got inf"),
    (train_main, ["--workers", "-1"], "--workers must be >= 0, got -1"),
    (train_main, ["--eval-every", "0"], "--eval-every must be >= 1, got 0"),
    (train_main, ["--max-frames", "0"], "--max-frames must be >= 1, got 0"),
    (train_main, ["--seed", "-5"], "--seed must be >= 0, got -5"),
    (export_main, ["model.pth", "--out", "M", "--calib-frames", "0"], "--calib-frames must be >= 1, got 0"),
]


@pytest.mark.parametrize("main, args, message", CASES, ids=[f"{m.__module__}:{' '.join(a[-2:])}" for m, a, _ in CASES])
def test_bad_numbers_one_error_line(main, args, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    if main is synth_main:
        args = ["--out", str(tmp_path / "new"), *args]
    if main is train_main:
        args = ["--data", SAMPLE, "--out", str(tmp_path / "run"), *args]
    assert main(args) == 2
    out, err = capsys.readouterr()
    assert (out, err) == ("", f"error: {message}\n")
    assert list(tmp_path.iterdir()) == []  # nothing written, no folder made


def test_good_edges_pass_the_range_check(tmp_path, capsys):
    # --workers 0 (load in the main process) and --bootstrap 0 (none) are meaningful: not refused for range
    from agopp.runtime.console import check_ranges
    from agopp.trainer.eval.cli import EVAL_RANGES, build_parser
    from agopp.trainer.options import TRAIN_RANGES, train_parser

    check_ranges(train_parser().parse_args(["--data", "D", "--out", "O", "--workers", "0", "--lr", "1e-9"]),
                 TRAIN_RANGES)
    check_ranges(build_parser().parse_args(["--data", "D", "--pred", "P", "--bootstrap", "0"]), EVAL_RANGES)


def test_train_help_states_the_train_configs_defaults():
    """options.py has no torch, so it cannot read TrainConfig: the defaults its help states are
    checked against TrainConfig here."""
    pytest.importorskip("torch")
    from agopp.trainer.options import train_parser
    from agopp.trainer.train_config import TrainConfig

    helps = {a.dest: a.help for a in train_parser()._actions}
    cfg = TrainConfig()
    for field in ("epochs", "batch_size", "lr", "schedule", "seed"):
        stated = helps[field].rsplit("(default ", 1)[1].rstrip(")")
        want = getattr(cfg, field)
        assert (float(stated) == want) if field != "schedule" else (stated == want), field
