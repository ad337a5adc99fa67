"""Guided grasps in process, for tuning physics and the caregiver (tests/support/physics.py).

    python -m scripts.grasp_harness [--objects mug,...] [--yaws 0,60,...] [--no-caregiver] [-v]

The target is the object's ground-truth centre (perception is not in the loop);
tests/integration/test_guided_grasp.py runs the real stack. Prints one JSON line a grasp.
"""

from __future__ import annotations

import argparse
import json

from tests.support.physics import Harness, episode


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m scripts.grasp_harness")
    ap.add_argument("--objects", default="mug")
    ap.add_argument("--yaws", default="0,60,120,180,240,300")
    ap.add_argument("--no-caregiver", action="store_true")
    ap.add_argument("-v", action="store_true")
    a = ap.parse_args(argv)
    h = Harness()
    h.load_or_calibrate()
    for obj in a.objects.split(","):
        for yaw in [float(y) for y in a.yaws.split(",")]:
            r = episode(h, obj, yaw, not a.no_caregiver, verbose=a.v)
            print(json.dumps({k: v for k, v in r.items() if not k.startswith("_")}), flush=True)


if __name__ == "__main__":
    main()
