"""Which W&B mode a run uses when the user did not say: one rule for ``fit``, the study's report
run and ``evaluate`` (a low module, so that none of them imports another to get it)."""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ["resolve_wandb_mode", "wandb_account_configured"]


def wandb_account_configured() -> bool:
    """True when W&B has credentials: an API key in the environment or a netrc entry."""
    if os.environ.get("WANDB_API_KEY"):
        return True
    netrc = Path(os.environ.get("NETRC", Path.home() / ".netrc"))
    try:
        return "api.wandb.ai" in netrc.read_text()
    except OSError:
        return False


def resolve_wandb_mode(mode: str | None) -> str:
    """``mode`` when given, else ``WANDB_MODE``, else online only when an account is configured
    (so a run without an account logs offline, to sync later, instead of failing).

    >>> resolve_wandb_mode("disabled")
    'disabled'
    """
    if mode:
        return mode
    env = os.environ.get("WANDB_MODE")
    if env:
        return {"dryrun": "offline", "run": "online"}.get(env, env)
    return "online" if wandb_account_configured() else "offline"
