"""Repaint time of the participant screen: the camera image filling the screen, with the
crosshair and cue arrow on top.

Budget (issue 3): 60 frames/s or more. The simulated camera (640 x 360, 30 frames/s, its own
thread) feeds a full-HD participant screen; each frame the newest camera image is set when it is
new, the cue changes every 30 frames, and the screen is repainted synchronously. Side by side in
one run: rescaling the camera image smoothly on every paint (the obvious way) instead of once per
camera frame.

    QT_QPA_PLATFORM=offscreen python benchmarks/participant_fps.py [--frames 600] [--size 1920x1080] [--json FILE]
"""

from __future__ import annotations

import argparse
import time

import _common
import numpy as np
from PySide6 import QtCore, QtWidgets

from drivers.robot.sim import SimulatedRobot
from drivers.video.simcam import SimulatedCamera
from widgets.participant import ParticipantScreen


class SmoothEveryPaint(ParticipantScreen):
    def paintEvent(self, ev):
        self._scaled = None  # force a smooth rescale on every paint
        if self.frame is not None:
            self._scaled = self.frame.scaled(
                self.rect().size(),
                QtCore.Qt.AspectRatioMode.KeepAspectRatioByExpanding,
                QtCore.Qt.TransformationMode.SmoothTransformation,
            )
            self._scaled_key = (self.width(), self.height())
        super().paintEvent(ev)


def run(cls, frames, size):
    robot = SimulatedRobot()
    cam = SimulatedCamera.for_robot(robot)
    cam.start()
    robot.command("yaw_left", "cue")
    screen = cls()
    screen.resize(*size)
    screen.show()
    app = QtWidgets.QApplication.instance()
    app.processEvents()
    times, last = [], -1
    cues = ["N", "R", "N", "L", "N", "K"]
    for i in range(frames + 20):
        robot.command("yaw_left", "cue")
        t = time.perf_counter()
        f = cam.latest()
        if f is not None and f.index != last:
            last = f.index
            screen.set_frame(f.image)
        if i % 30 == 0:
            screen.set_cue(cues[(i // 30) % len(cues)])
        screen.repaint()
        dt = time.perf_counter() - t
        if i >= 20:
            times.append(dt * 1000)
        app.processEvents()
        time.sleep(max(0.0, 1 / 60 - dt))
    screen.close()
    cam.stop()
    robot.close()
    return np.array(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--size", default="1920x1080")
    _common.add_json_option(ap)
    args = ap.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    QtWidgets.QApplication.instance() or QtWidgets.QApplication([])
    ours = run(ParticipantScreen, args.frames, size)
    smooth = run(SmoothEveryPaint, args.frames, size)
    for name, x in (("scaled once per camera frame (ours)", ours), ("smooth rescale every paint", smooth)):
        print(
            f"{name:36s} paint p50 {np.percentile(x, 50):5.2f} ms  p99 {np.percentile(x, 99):5.2f} ms  "
            f"-> {1000 / np.percentile(x, 99):5.0f} frames/s at p99"
        )
    print(
        f"p99 ratio smooth / ours: {np.percentile(smooth, 99) / np.percentile(ours, 99):.1f} (budget: >= 60 frames/s)"
    )
    _common.write_json(
        args.json,
        {
            "size": list(size),
            "ours_paint": _common.distribution_ms(ours) | {"fps_at_p99": float(1000 / np.percentile(ours, 99))},
            "smooth_paint": _common.distribution_ms(smooth) | {"fps_at_p99": float(1000 / np.percentile(smooth, 99))},
            "p99_ratio_smooth_over_ours": float(np.percentile(smooth, 99) / np.percentile(ours, 99)),
            "load_average": _common.load_average(),
        },
    )


if __name__ == "__main__":
    main()
