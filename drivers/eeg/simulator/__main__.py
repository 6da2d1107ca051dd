"""``python -m drivers.eeg.simulator``: the same as ``mi-teleop sim-eeg``."""

import sys

from .cli import main

sys.exit(main())
