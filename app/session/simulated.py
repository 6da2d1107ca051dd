"""The simulated participant as a separate process, as a real headset pair would be."""

from __future__ import annotations

import os
import subprocess
import sys


class SimulatedParticipantProcess:
    """A running ``mi-teleop sim-eeg`` process; :meth:`stop` (or calling it) ends it."""

    def __init__(self, process: subprocess.Popen):
        self.process = process

    @property
    def pid(self) -> int:
        return self.process.pid

    def stop(self) -> None:
        sim = self.process
        if sim.poll() is None:
            sim.terminate()
            try:
                sim.wait(5)
            except subprocess.TimeoutExpired:
                sim.kill()
                sim.wait(5)

    __call__ = stop


def start_simulated_participant(
    headsets, seed=0, skill=0.8, dropouts=0.0, day=0, bad_electrode=None, marker_source_id=None
) -> SimulatedParticipantProcess:
    """The simulated participant as a separate process (exactly like a real headset pair); returns
    it (calling it stops it). It also ends by itself if this process dies."""
    cmd = [
        sys.executable,
        "-m",
        "app.cli",
        "sim-eeg",
        "--headsets",
        ",".join(headsets),
        "--seed",
        str(seed),
        "--skill",
        str(skill),
        "--dropouts",
        str(dropouts),
        "--day",
        str(day),
    ]
    if bad_electrode:
        cmd += ["--bad-electrode", bad_electrode]
    if marker_source_id:
        cmd += ["--marker-source-id", marker_source_id]
    env = dict(os.environ, MI_TELEOP_PARENT_PID=str(os.getpid()))
    return SimulatedParticipantProcess(subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL))
