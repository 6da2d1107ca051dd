"""Neural decoders (pure torch; no Qt)."""

from .atcnet import ATCNet

__all__ = ["ATCNet"]
