"""embodied-aux: pretrain embodied-agent representations with pluggable auxiliary objectives."""
from __future__ import annotations

__version__ = "0.1.0"
__all__ = ["__version__"]
