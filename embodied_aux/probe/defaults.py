"""The probe's default budget and optimiser settings, importable without torch or Lightning
(command-line parsers read them)."""
from __future__ import annotations

DEFAULT_MAX_FRAMES = 150_000  # real frames per probe: minutes on CPU (the reference study: ~50M)
DEFAULT_LR = 1e-3  # AdamW on the probe's new modules
DEFAULT_MAX_FRAMES_PER_BATCH = 512  # with small budgets, smaller batches give the probe more steps
