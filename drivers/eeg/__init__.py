"""EEG devices: the Unicorn pair over LSL, the simulated participant, replay, recordings."""
import os

import pylsl

if not os.environ.get("MI_TELEOP_LSL_LOG"):
    # liblsl logs every connection to stderr; the app reports stream states itself.
    try:
        pylsl.set_config_content("[log]\nlevel = -3\n")
    except Exception:  # pragma: no cover - older liblsl without the call
        pass
