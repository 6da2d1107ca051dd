"""Package data: the montage, default settings."""

from __future__ import annotations

from functools import cache
from importlib.resources import files

import yaml


@cache
def montage() -> tuple[dict, ...]:
    """The 16 electrodes with 2-D head-map positions, in the merged channel order."""
    data = yaml.safe_load(files(__name__).joinpath("montage.yaml").read_text())
    return tuple(data["channels"])
