"""The Foxglove layout shipped with scaffold (deploy/foxglove/scaffold-layout.json).

Built with foxglove-sdk's layout classes from the channel names the Bridge writes, so the
two cannot drift apart: ``python -m services.recorder.layout --write PATH`` regenerates it,
``--check PATH`` says whether it is current (the suite runs the check). Panels: the 3D
scene (robot links, perceived boxes, classified voxels, the camera's frustum where the
robot believes it is), the range image with the camera's intrinsics, the wrist wrench and
finger touch over time, the logs and the tree's status changes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import foxglove.layouts as fl

from services.recorder.bridge import BASE_FRAME

DEFAULT_PATH = Path(__file__).resolve().parents[2] / "deploy" / "foxglove" / "scaffold-layout.json"
STATE = "/bus/sim/robot/state"


def build() -> fl.Layout:
    three_d = fl.ThreeDeePanel(title="robot, objects, handle voxels", config=fl.ThreeDeeConfig(
        follow_tf=BASE_FRAME,
        topics={
            "/robot/model": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            "/perception/objects": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            "/affordance/voxels": fl.BaseRendererPointCloudTopicSettings(
                visible=True, color_mode="rgba-fields", point_size=6.0),
            "/camera/calibration": fl.BaseRendererCameraTopicSettings(visible=True),
        }))
    image = fl.ImagePanel(title="range image (m)", config=fl.ImageConfig(
        image_mode=fl.ImageModeConfig(image_topic="/camera/range",
                                      calibration_topic="/camera/calibration",
                                      color_mode="colormap", color_map="turbo",
                                      min_value=0.3, max_value=2.0)))
    wrench = fl.PlotPanel(title="wrist wrench (N, N·m)", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{STATE}.wrench[{i}]", label=lab)
               for i, lab in enumerate(("Fx", "Fy", "Fz", "Tx", "Ty", "Tz"))],
        show_legend=True))
    touch = fl.PlotPanel(title="finger touch", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{STATE}.touch[{i}]") for i in range(16)],
        show_legend=False))
    logs = fl.LogPanel(title="logs and tree status", config=fl.LogConfig(topic_to_render="/log"))
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=3, content=three_d),
            fl.SplitItem(proportion=2, content=image)])),
        fl.SplitItem(proportion=2, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(content=wrench), fl.SplitItem(content=touch),
            fl.SplitItem(content=logs)])),
    ]))


def render() -> str:
    return json.dumps(json.loads(build().to_json()), indent=2) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.recorder.layout")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--write", type=Path, metavar="PATH")
    g.add_argument("--check", type=Path, metavar="PATH")
    args = p.parse_args(argv)
    text = render()
    if args.write:
        args.write.parent.mkdir(parents=True, exist_ok=True)
        args.write.write_text(text)
    elif args.check:
        if not args.check.is_file() or args.check.read_text() != text:
            print(f"{args.check} is not current: python -m services.recorder.layout --write "
                  f"{args.check}", file=sys.stderr)
            return 1
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
