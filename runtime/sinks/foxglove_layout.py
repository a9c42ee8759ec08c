"""The Foxglove layout for agopp-run's channels (runtime/sinks/foxglove.py), built with foxglove-sdk's
own layout types so that it stays a layout the app reads:

    python -m agopp.runtime.sinks.foxglove_layout docs/foxglove_layout.json

Left, a 3D panel in the vehicle frame (base_link) with the cloud, the boxes, the rows and potholes
and the camera; right, the depth image with the boxes' projected edges above the vehicle report
(rows and potholes as JSON). tests/ros2/test_foxglove.py checks that the committed file is this
function's output and that it names only channels the sink advertises.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .foxglove import import_foxglove

FRAME = "base_link"


def layout_json() -> str:
    import_foxglove()
    import foxglove.layouts as fl

    def shown(**kw):
        return fl.BaseRendererBaseSettings(visible=True, **kw)

    three_d = fl.ThreeDeePanel(title="vehicle", config=fl.ThreeDeeConfig(
        follow_tf=FRAME,
        topics={"/agopp/points": shown(), "/agopp/boxes": shown(), "/agopp/vehicle_scene": shown(),
                "/agopp/calibration": shown()}))
    image = fl.ImagePanel(title="depth", config=fl.ImageConfig(image_mode=fl.ImageModeConfig(
        image_topic="/agopp/depth", calibration_topic="/agopp/calibration", color_map="turbo",
        annotations={"/agopp/image_boxes": fl.ImageAnnotationSettings(visible=True)})))
    report = fl.RawMessagesPanel(title="vehicle report", config=fl.RawMessagesConfig(topic_path="/agopp/vehicle"))
    right = fl.SplitContainer(direction="column", items=[fl.SplitItem(content=image, proportion=2),
                                                         fl.SplitItem(content=report, proportion=1)])
    content = fl.SplitContainer(direction="row", items=[fl.SplitItem(content=three_d, proportion=3),
                                                        fl.SplitItem(content=right, proportion=2)])
    return fl.Layout(content=content).to_json()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m agopp.runtime.sinks.foxglove_layout OUT.json", file=sys.stderr)
        return 2
    Path(argv[0]).write_text(layout_json() + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
