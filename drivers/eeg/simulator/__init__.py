"""The simulated participant: two Unicorn-like EEG streams of a person doing motor imagery.

Three parts, one job each:

* :mod:`.model`: the signal model (numpy/scipy only, no LSL). :class:`SimulatedParticipant`
  generates the two headsets' rows; the module docstring holds the physiology.
* :mod:`.publisher`: :class:`SimulatedHeadsets` publishes those rows as two LSL outlets exactly
  like the Unicorn LSL app and follows the app's cue markers.
* :mod:`.cli`: ``mi-teleop sim-eeg``, which runs the headsets as their own process, like a real
  headset pair.
"""

from .model import BAD_KINDS, SimSettings, SimulatedParticipant
from .publisher import SimulatedHeadsets

__all__ = ["SimSettings", "SimulatedParticipant", "SimulatedHeadsets", "BAD_KINDS"]
