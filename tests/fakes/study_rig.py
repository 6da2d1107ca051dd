"""The pieces of a test study session that several test files build on: a short protocol, a
registered ATCNet, the fake Go1's robot spec, the simulated participant, the study window as the
builder's view, and the wait for the streams."""

from __future__ import annotations

import torch

from app.session.builder import RobotSpec, SimSpec
from app.windows.study_window import StudyWindow
from decoder.model_files import save_model
from decoder.models.atcnet import ATCNet
from drivers.eeg import unicorn
from protocols.markers import CLASSES
from tests import REPO
from tests.fakes.go1 import FakeGo1


def protocol_text():
    """demo.yaml with 2 s cues (12 s runs, 12 decisions, 6 scored) and 1 s rests."""
    text = (REPO / "protocols" / "demo.yaml").read_text()
    return (
        text.replace("cue_seconds: 7", "cue_seconds: 2")
        .replace("get_ready_seconds: 3", "get_ready_seconds: 1")
        .replace("_s: 5", "_s: 1")
        .replace("name: demo", "name: online")
    )


def register_model(live, code: str, bias_to: str | None = None) -> int:
    """A real ATCNet file registered for ``code``: seeded random weights, or one whose final
    layers always answer ``bias_to``."""
    torch.manual_seed(3)
    model = ATCNet(n_chans=16, n_outputs=4, n_times=1750)
    if bias_to is not None:
        with torch.no_grad():
            for lin in model.max_norm_linears:
                lin.weight.zero_()
                lin.bias.copy_(torch.tensor([50.0 if c == bias_to else 0.0 for c in CLASSES]))
    path = live.data_dir / "models" / f"test-{bias_to or 'random'}.pt"
    sha = save_model(path, model, channel_names=unicorn.CHANNEL_NAMES)
    return live.db.add_model(
        kind="pretrained",
        path=str(path.relative_to(live.data_dir)),
        sha256=sha,
        arch="ATCNet",
        participants=[code],
        days=[0],
        runs=[],
        hyperparameters={},
        metrics={},
        channel_names=unicorn.CHANNEL_NAMES,
        n_windows=0,
    )


def fake_go1_spec(fake: FakeGo1) -> RobotSpec:
    """The Go1 driver on 127.0.0.1, talking to ``fake``."""
    return RobotSpec(
        "go1", address=("127.0.0.1", fake.port), options=dict(local_host="127.0.0.1", local_port=0, standup_time=0.2)
    )


#: the simulated participant in its own process (like a real headset pair), no dropouts
SIM = SimSpec(seed=4, skill=1.0, dropouts=0.0)


def study_window(qtbot):
    """The ``view`` for :func:`build_session`: the study window on the session's robot."""

    def window(parts):
        win = StudyWindow(parts.live, robot=parts.robot)
        qtbot.addWidget(win)
        return win

    return window


def wait_connected(qtbot, live) -> None:
    qtbot.waitUntil(
        lambda: all(s.state == "connected" for s in live.acq.status()) and live.acq.end > 2000, timeout=30000
    )
    qtbot.waitUntil(lambda: live.acq.marker_reader.connected, timeout=10000)
