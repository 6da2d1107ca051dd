"""The test suite mirrors the packages (tests/drivers, tests/decoder, tests/protocols, tests/widgets,
tests/app/<room>); every fake device and helper stream lives in tests/fakes."""

import os
from pathlib import Path

#: the checkout's root
REPO = Path(__file__).resolve().parents[1]
#: ../shared/data beside the checkout (PhysioNet eegmmidb, g.tec Unicorn Recorder CSVs)
SHARED_DATA = Path(os.environ.get("MI_TELEOP_SHARED_DATA", REPO.parent / "shared" / "data"))
