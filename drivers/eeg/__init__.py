"""EEG devices: the Unicorn pair over LSL, the simulated participant, replay, recordings.

Importing the package changes nothing in the process: the entry points that use LSL (the
``mi-teleop`` command, ``python -m drivers.eeg.simulator``, the test suite, the benchmarks) call
:func:`quiet_liblsl` first.
"""

import os

__all__ = ["quiet_liblsl"]


def quiet_liblsl() -> None:
    """Silence liblsl's log (it logs every connection to stderr; the app reports stream states
    itself) unless ``MI_TELEOP_LSL_LOG`` is set. Takes effect only before liblsl's first use in
    the process (the first outlet, inlet or resolve), so entry points call it first."""
    if os.environ.get("MI_TELEOP_LSL_LOG"):
        return
    import pylsl

    try:
        pylsl.set_config_content("[log]\nlevel = -3\n")
    except Exception:  # pragma: no cover - older liblsl without the call
        pass
