"""The post-processing switches agopp-run and agopp-eval --model share (--score-threshold,
--raw-heights, --no-box-fusion, --no-fusion-agreement, --no-pothole-gate, --mirror-pass): their
argparse flags and the PostprocessConfig they make."""

from __future__ import annotations

import dataclasses

from .config import PostprocessConfig


def post_from_flags(post: PostprocessConfig, *, score_threshold: float | None = None, raw_heights: bool = False,
                    no_box_fusion: bool = False, mirror_pass: bool | None = None,
                    no_pothole_gate: bool = False, no_fusion_agreement: bool = False) -> PostprocessConfig:
    """A model's post-processing with the command-line switches that agopp-run and agopp-eval share,
    built once by the CLI and passed down whole: --score-threshold (None: the model's),
    --raw-heights, --no-box-fusion, --mirror-pass / --no-mirror-pass (None: the model's),
    --no-pothole-gate, --no-fusion-agreement."""
    changes: dict = {}
    if score_threshold is not None:
        changes["score_threshold"] = float(score_threshold)
    if raw_heights:
        changes["pothole_heights_from_points"] = False
    if no_box_fusion:
        changes["box_fusion"] = False
    if no_fusion_agreement:
        changes["fusion_agreement_exponent"] = 0.0
    if mirror_pass is not None:
        changes["mirror_pass"] = bool(mirror_pass)
    if no_pothole_gate:
        changes["pothole_min_depression_m"] = 0.0
    return dataclasses.replace(post, **changes).validate()


# The post-processing switches agopp-run and agopp-eval --model share: (flag, what it keeps).
POST_SWITCHES = (
    ("--raw-heights", "keep the network's pothole z and depth (skip measuring them in the cloud)"),
    ("--no-box-fusion", "keep the boxes NMS kept (skip fusing each with the candidates it suppressed)"),
    ("--no-fusion-agreement", "keep each fused box's score as it is (skip scaling it by how well the candidates "
     "fused into the box agree with it)"),
    ("--no-pothole-gate", "keep Pothole boxes with no depression under them in the cloud (skip the depression gate)"),
)


def add_post_switches(parser, prefix: str = "") -> None:
    """Add POST_SWITCHES and --mirror-pass / --no-mirror-pass to an argparse parser, each help text
    after `prefix` (agopp-eval: "--model: "); `post_from_args` reads them back."""
    import argparse

    for flag, what in POST_SWITCHES:
        parser.add_argument(flag, action="store_true", help=prefix + what)
    parser.add_argument("--mirror-pass", action=argparse.BooleanOptionalAction, default=None,
                        help=prefix + "also run the network on the cloud mirrored left-right and join both passes' "
                        "boxes (about 1.7x the frame time; default: the model's post.mirror_pass, on in the shipped "
                        "model)")


def post_switches_given(args) -> list[str]:
    """The flags of add_post_switches that a parsed command line set."""
    given = [flag for flag, _ in POST_SWITCHES if getattr(args, flag[2:].replace("-", "_"))]
    return given + (["--mirror-pass"] if args.mirror_pass is not None else [])


def post_from_args(post: PostprocessConfig, args, score_threshold: float | None = None) -> PostprocessConfig:
    """post_from_flags with the switches of add_post_switches as parsed."""
    return post_from_flags(post, score_threshold=score_threshold, raw_heights=args.raw_heights,
                           no_box_fusion=args.no_box_fusion, mirror_pass=args.mirror_pass,
                           no_pothole_gate=args.no_pothole_gate, no_fusion_agreement=args.no_fusion_agreement)
