import os
import uuid

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
import torch  # noqa: E402

# One intra-op thread: the 2-core CI machine also runs the LSL and Qt threads of the tests,
# and torch's thread pool on a busy 2-core machine is up to 10x slower than one thread.
torch.set_num_threads(1)

#: ../shared/data beside the checkout (PhysioNet eegmmidb, g.tec Unicorn Recorder CSVs)
SHARED_DATA = Path(os.environ.get("MI_TELEOP_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


@pytest.fixture
def serials():
    """Unique headset serials per test so concurrent LSL streams never mix."""
    tag = uuid.uuid4().hex[:8]
    return (f"UN-T{tag}.01", f"UN-T{tag}.02")
