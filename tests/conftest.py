import os
import uuid

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import pytest  # noqa: E402


@pytest.fixture
def serials():
    """Unique headset serials per test so concurrent LSL streams never mix."""
    tag = uuid.uuid4().hex[:8]
    return (f"UN-T{tag}.01", f"UN-T{tag}.02")
