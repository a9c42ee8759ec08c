"""agopp-average: the mean of checkpoints' weights, exact, and refusals that name the file."""

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from agopp.runtime.config import with_overrides  # noqa: E402
from agopp.trainer.checkpoint import save_checkpoint  # noqa: E402
from agopp.trainer.checkpoint import load_model  # noqa: E402
from agopp.trainer.init_weights import read_init_weights  # noqa: E402
from agopp.trainer.weight_average import average_state_dicts, main  # noqa: E402
from tiny_models import spread_model  # noqa: E402


def _write(path, cfg, seed, epoch=3):
    model = spread_model(cfg, seed)
    save_checkpoint(path, {"model": model.state_dict(), "config": cfg.to_dict(), "epoch": epoch})
    return {k: v.clone() for k, v in model.state_dict().items()}


def test_state_dict_mean_is_the_element_wise_mean_in_float64():
    rng = np.random.default_rng(0)
    arrays = [rng.normal(0, 1e3, (4, 5)).astype(np.float32) + np.float32(1e-3) * i for i in range(3)]
    sds = [{"w": torch.from_numpy(a), "steps": torch.tensor(10 * (i + 1))} for i, a in enumerate(arrays)]
    out = average_state_dicts(sds)
    want = (np.stack([a.astype(np.float64) for a in arrays]).sum(0) / 3).astype(np.float32)
    np.testing.assert_array_equal(out["w"].numpy(), want)
    assert out["w"].dtype == torch.float32
    assert int(out["steps"]) == 10  # an integer counter is the first's, not averaged


def test_state_dicts_must_match_in_keys_shapes_and_types():
    a = {"w": torch.zeros(2, 3)}
    with pytest.raises(Exception, match="at least two"):
        average_state_dicts([a])
    with pytest.raises(Exception, match="other tensors"):
        average_state_dicts([a, {"v": torch.zeros(2, 3)}], ["a.pth", "b.pth"])
    with pytest.raises(Exception, match=r"b\.pth: w is torch.float32 \(3, 2\)"):
        average_state_dicts([a, {"w": torch.zeros(3, 2)}], ["a.pth", "b.pth"])
    with pytest.raises(Exception, match="float64"):
        average_state_dicts([a, {"w": torch.zeros(2, 3, dtype=torch.float64)}])


def test_cli_writes_a_checkpoint_of_the_mean_that_loads_everywhere(tiny_config, tmp_path, capsys):
    sd_a = _write(tmp_path / "a.pth", tiny_config, 0, epoch=4)
    # post-processing may differ between the inputs; the first's is kept
    cfg_b = with_overrides(tiny_config, ["post.nms_iou=0.4"])
    sd_b = _write(tmp_path / "b.pth", cfg_b, 1)
    out = tmp_path / "soup.pth"
    assert main([str(tmp_path / "a.pth"), str(tmp_path / "b.pth"), "--out", str(out)]) == 0
    assert "mean of 2" in capsys.readouterr().err
    model, cfg = load_model(out)
    assert cfg == tiny_config
    got = model.state_dict()
    for k, v in sd_a.items():
        if v.is_floating_point():
            want = ((v.double() + sd_b[k].double()) / 2).float()
            assert torch.equal(got[k], want), k
        else:
            assert torch.equal(got[k], v), k
    ckpt = torch.load(out, weights_only=True)
    assert ckpt["averaged_from"] == [{"path": str(tmp_path / "a.pth"), "epoch": 4, "weight": 0.5},
                                     {"path": str(tmp_path / "b.pth"), "epoch": 3, "weight": 0.5}]
    # a warm start may begin from it
    init_cfg, init = read_init_weights(out, lambda c: c)
    assert init_cfg == tiny_config and init.epochs == 0
    assert all(torch.equal(init.state_dict[k], got[k]) for k in got)


def test_the_mean_of_one_model_twice_is_that_model(tiny_config, tmp_path):
    sd = _write(tmp_path / "a.pth", tiny_config, 2)
    (tmp_path / "b.pth").write_bytes((tmp_path / "a.pth").read_bytes())
    assert main([str(tmp_path / "a.pth"), str(tmp_path / "b.pth"), "--out", str(tmp_path / "o.pth")]) == 0
    model, _ = load_model(tmp_path / "o.pth")
    assert all(torch.equal(model.state_dict()[k], v) for k, v in sd.items())


def test_set_changes_the_outputs_post_processing_only(tiny_config, tmp_path, capsys):
    _write(tmp_path / "a.pth", tiny_config, 0)
    _write(tmp_path / "b.pth", tiny_config, 1)
    out = tmp_path / "o.pth"
    assert main([str(tmp_path / "a.pth"), str(tmp_path / "b.pth"), "--out", str(out),
                 "--set", "post.mirror_pass=true", "--set", "post.nms_iou=0.3"]) == 0
    _, cfg = load_model(out)
    assert cfg == with_overrides(tiny_config, ["post.mirror_pass=true", "post.nms_iou=0.3"]) and cfg.post.mirror_pass
    # the weights fix every other section
    assert main([str(tmp_path / "a.pth"), str(tmp_path / "b.pth"), "--out", str(tmp_path / "o2.pth"),
                 "--set", "grid.pillar_size_m=0.1"]) == 1
    err = capsys.readouterr().err
    assert "only post.* fields can change in an averaged checkpoint" in err and not (tmp_path / "o2.pth").exists()


@pytest.mark.parametrize("case", ["other network", "one input", "missing", "not a checkpoint", "no folder"])
def test_cli_refusals_name_the_file_and_write_nothing(tiny_config, tmp_path, capsys, case):
    a = tmp_path / "a.pth"
    _write(a, tiny_config, 0)
    b = tmp_path / "b.pth"
    out = tmp_path / "soup.pth"
    if case == "other network":
        wide = dataclasses.replace(tiny_config, network=dataclasses.replace(tiny_config.network, pfn_channels=32))
        _write(b, wide.validate(), 1)
        args, expect = [a, b], (f"{b}: only checkpoints of one model can be averaged "
                                f"({a} has network.pfn_channels=16, {b} has 32)")
    elif case == "one input":
        args, expect = [a], "at least two checkpoints, got 1"
    elif case == "missing":
        args, expect = [a, b], f"{b}: checkpoint does not exist"
    elif case == "not a checkpoint":
        b.write_bytes(b"not a torch file")
        args, expect = [a, b], f"{b}: not a loadable checkpoint"
    else:
        out = tmp_path / "nowhere" / "soup.pth"
        _write(b, tiny_config, 1)
        args, expect = [a, b], f"{out.parent}: folder does not exist"
    assert main([*map(str, args), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and expect in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
    assert {p.name for p in tmp_path.iterdir()} <= {"a.pth", "b.pth"}  # no temporary file left either


def test_weights_give_the_weighted_mean_in_float64(tiny_config, tmp_path, capsys):
    sd_a = _write(tmp_path / "a.pth", tiny_config, 0)
    sd_b = _write(tmp_path / "b.pth", tiny_config, 1)
    out = tmp_path / "wise.pth"
    assert main([str(tmp_path / "a.pth"), str(tmp_path / "b.pth"), "--weights", "3,1", "--out", str(out)]) == 0
    assert "weighted mean of 2" in capsys.readouterr().err
    got = load_model(out)[0].state_dict()
    for k, v in sd_a.items():
        if v.is_floating_point():
            want = ((3.0 * v.double() + sd_b[k].double()) / 4.0).float()
            assert torch.equal(got[k], want), k
    assert [e["weight"] for e in torch.load(out, weights_only=True)["averaged_from"]] == [0.75, 0.25]


@pytest.mark.parametrize("weights, expect", [("1,2,3", "3 weights for 2 checkpoints"),
                                             ("1,-1", "each must be >= 0"), ("0,0", "their sum > 0")])
def test_bad_weights_are_refused_and_write_nothing(tiny_config, tmp_path, capsys, weights, expect):
    _write(tmp_path / "a.pth", tiny_config, 0)
    _write(tmp_path / "b.pth", tiny_config, 1)
    out = tmp_path / "o.pth"
    assert main([str(tmp_path / "a.pth"), str(tmp_path / "b.pth"), "--weights", weights, "--out", str(out)]) == 1
    assert expect in capsys.readouterr().err and not out.exists()


def test_a_source_with_other_anchors_is_widened_before_averaging(tmp_path):
    from test_widen_head import SOURCE_ANCHORS, TARGET_ANCHORS, small_config
    from agopp.trainer.widen_head import widen_head

    src_cfg, dst_cfg = small_config(SOURCE_ANCHORS).validate(), small_config(TARGET_ANCHORS).validate()
    sd_dst = _write(tmp_path / "fine.pth", dst_cfg, 0)
    sd_src = _write(tmp_path / "source.pth", src_cfg, 1)
    out = tmp_path / "o.pth"
    assert main([str(tmp_path / "fine.pth"), str(tmp_path / "source.pth"), "--weights", "1,1", "--out", str(out)]) == 0
    model, cfg = load_model(out)
    assert cfg == dst_cfg
    widened = {**sd_src, **widen_head(sd_src, src_cfg, dst_cfg)}
    got = model.state_dict()
    for k, v in sd_dst.items():
        if v.is_floating_point():
            assert torch.equal(got[k], ((v.double() + widened[k].double()) / 2).float()), k
