"""embodied-aux: pretrain embodied-agent representations with pluggable auxiliary objectives."""
from __future__ import annotations

import logging


__version__ = "0.1.0"
__all__ = ["__version__"]


class _DropAdverts(logging.Filter):
    """Lightning 2.6 advertises a cloud logger on every Trainer; keep our output about our runs."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "litlogger" not in record.getMessage()


logging.getLogger("lightning.pytorch.utilities.rank_zero").addFilter(_DropAdverts())
