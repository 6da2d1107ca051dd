import os
import uuid

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
import torch  # noqa: E402

# One intra-op thread: the 2-core CI machine also runs the LSL and Qt threads of the tests,
# and torch's thread pool on a busy 2-core machine is up to 10x slower than one thread.
torch.set_num_threads(1)

from drivers.eeg import quiet_liblsl  # noqa: E402

quiet_liblsl()  # before the first LSL stream of the test process (liblsl logs every connection)

from tests import REPO, SHARED_DATA  # noqa: E402,F401


def pytest_collection_modifyitems(items):
    """Every test that reads the simulated study day of :func:`autopilot_study` is ``slow``."""
    for item in items:
        if "autopilot_study" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.slow)


@pytest.fixture
def serials():
    """Unique headset serials per test so concurrent LSL streams never mix."""
    tag = uuid.uuid4().hex[:8]
    return (f"UN-T{tag}.01", f"UN-T{tag}.02")


class _Study:
    """What :func:`autopilot_study` made: ``data`` (the data folder), ``day0``/``day1`` (the two
    ``mi-teleop study`` runs' CompletedProcess)."""

    def __init__(self, data, day0, day1):
        self.data, self.day0, self.day1 = data, day0, day1


@pytest.fixture(scope="session")
def autopilot_study(tmp_path_factory):
    """A study made by the real application: the simulated participant P01 through day 0 of
    demo.yaml (pre-training, 2 robot runs) and day 1 of demo-dayN.yaml (fine-tuning, 2 robot runs),
    `mi-teleop study --sim --autopilot`, offscreen (about 9 minutes; made once per test session).
    Tests must not change it: copy ``data`` first to write."""
    import subprocess
    import sys

    repo = REPO
    data = tmp_path_factory.mktemp("autopilot") / "data"
    # development only: MI_TELEOP_REUSE_STUDY=.../autopilot0/data copies an earlier autopilot study
    # (and the day0/day1.stdout files beside it) instead of running the two days again
    reuse = os.environ.get("MI_TELEOP_REUSE_STUDY")
    if reuse:
        import shutil

        shutil.copytree(reuse, data)
        days = [
            subprocess.CompletedProcess([], 0, stdout=(Path(reuse).parent / f"day{d}.stdout").read_text(), stderr="")
            for d in (0, 1)
        ]
        return _Study(data, *days)
    tag = uuid.uuid4().hex[:8]
    headsets = f"UN-A{tag}.01,UN-A{tag}.02"
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    runs = []
    for protocol, day, seed in (("demo", 0, 42), ("demo-dayN", 1, 43)):
        res = subprocess.run(
            [
                sys.executable,
                "-m",
                "app.cli",
                "study",
                "--protocol",
                protocol,
                "--participant",
                "P01",
                "--day",
                str(day),
                "--sim",
                "--autopilot",
                "--seed",
                str(seed),
                "--data-dir",
                str(data),
                "--headsets",
                headsets,
            ],
            cwd=repo,
            env=env,
            capture_output=True,
            text=True,
            timeout=900,
        )
        assert res.returncode == 0, f"day {day}: " + res.stdout + res.stderr
        assert "study: done" in res.stdout, res.stdout
        (data.parent / f"day{day}.stdout").write_text(res.stdout)  # beside the data (MI_TELEOP_REUSE_STUDY)
        runs.append(res)
    return _Study(data, *runs)
