"""Which W&B mode a run uses: one rule for ``fit``, the study's report run and ``evaluate`` (a low
module, so that none of them imports another to get it). Unsaid, it is online only with an
account; asked for online where it cannot work (no account, no network), it is offline with one
warning line (`choose_wandb_mode`); ``wandb.init`` waits at most `init_timeout_s`."""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

__all__ = ["INIT_TIMEOUT_S", "WandbTarget", "choose_wandb_mode", "init_run", "init_timeout_s", "online_unavailable",
           "quiet_wandb", "resolve_wandb_mode", "run_line", "wandb_account_configured"]


@dataclass(frozen=True)
class WandbTarget:
    """Where a command's run logs: the W&B mode (None: `resolve_wandb_mode`'s rule), project, group
    and run name (None: the command's own)."""

    mode: str | None = None
    project: str = "embodied-aux"
    group: str | None = None
    name: str | None = None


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


#: Seconds a W&B run may take to start (``wandb.init``'s ``init_timeout``; wandb's own default is 90,
#: and with an unreachable server ``fit`` used to wait ~108 s before a traceback). ``WANDB_INIT_TIMEOUT``
#: overrides it.
INIT_TIMEOUT_S = 30.0
#: Seconds the reachability check of the W&B server may take (a TCP connect, no request sent).
REACH_TIMEOUT_S = 5.0


def init_timeout_s() -> float:
    """``WANDB_INIT_TIMEOUT`` when set (and a number), else `INIT_TIMEOUT_S`."""
    try:
        return float(os.environ["WANDB_INIT_TIMEOUT"])
    except (KeyError, ValueError):
        return INIT_TIMEOUT_S


def _server() -> tuple[str, str, int]:
    """The W&B server's URL, and the host and port a connection to it goes to first (a proxy's,
    when one is configured)."""
    from urllib.parse import urlsplit

    url = os.environ.get("WANDB_BASE_URL") or "https://api.wandb.ai"
    parts = urlsplit(url if "://" in url else f"https://{url}")
    proxy = os.environ.get(f"{parts.scheme.upper()}_PROXY") or os.environ.get(f"{parts.scheme}_proxy") \
        or os.environ.get("ALL_PROXY") or os.environ.get("all_proxy")
    target = urlsplit(proxy if "://" in (proxy or "") else f"http://{proxy}") if proxy else parts
    port = target.port or (443 if target.scheme == "https" else 80)
    return url, target.hostname or "", port


def online_unavailable(timeout_s: float = REACH_TIMEOUT_S) -> str | None:
    """Why an online W&B run cannot start here, or None when it may: no account configured, or a
    server (``WANDB_BASE_URL``, default api.wandb.ai) that does not accept a connection within
    ``timeout_s``. Checked before any work, so a run never waits for wandb's retries or fails after
    its results are written."""
    import socket

    if not wandb_account_configured():
        return "no W&B account is configured (no WANDB_API_KEY, no 'wandb login')"
    url, host, port = _server()
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as exc:
        return f"the W&B server {url} is unreachable ({exc.strerror or exc})"
    return None


def choose_wandb_mode(mode: str | None, where: str | os.PathLike[str], warn: Callable[[str], None] | None = None) -> str:
    """The W&B mode a command runs with: `resolve_wandb_mode`, except that an online run that cannot
    start (`online_unavailable`) falls back to ``offline`` with one warning line.

    Why fall back rather than fail: the run's results (checkpoints, ``evaluate.json``) do not depend
    on W&B, an offline run uploads later with ``wandb sync``, and a study of many jobs should not
    lose them to a network outage. A server that accepts the connection but still fails to start
    the run within `init_timeout_s` is the one case left: one line, exit 1 (`embodied_aux.cli`).

    >>> choose_wandb_mode("disabled", ".")
    'disabled'
    """
    resolved = resolve_wandb_mode(mode)
    if resolved != "online":
        return resolved
    why = online_unavailable()
    if why is None:
        return resolved
    line = (f"W&B: online logging asked for, but {why}; logging offline under {where}/wandb instead "
            f"(upload later with 'wandb login' then 'wandb sync {where}/wandb/offline-run-*')")
    if warn is not None:
        warn(line)
    elif int(os.environ.get("RANK", os.environ.get("LOCAL_RANK", "0")) or 0) == 0:
        print(line, file=sys.stderr, flush=True)
    return "offline"


def quiet_wandb() -> None:
    """Keep wandb's console to warnings (``WANDB_QUIET``, unless the user set it): its banner and the
    ~25-line run history and summary it prints when a run finishes drowned what the command says;
    each command names its W&B run in one line instead (`run_line`)."""
    os.environ.setdefault("WANDB_QUIET", "true")


def run_line(run_dir: str | os.PathLike[str] | None, mode: str, url: str | None = None) -> str | None:
    """The one line a command ends with about its W&B run: the run's folder (``wandb.run.dir`` or its
    parent) and, offline, how to upload it; online, its URL.

    >>> run_line("runs/x/wandb/offline-run-1/files", "offline")
    'W&B run (offline): runs/x/wandb/offline-run-1 (upload with: wandb sync runs/x/wandb/offline-run-1)'
    """
    if run_dir is None and url is None:
        return None
    folder = Path(run_dir) if run_dir is not None else None
    if folder is not None and folder.name == "files":
        folder = folder.parent
    if mode == "offline":
        return f"W&B run (offline): {folder} (upload with: wandb sync {folder})"
    return f"W&B run ({mode}): {url or folder}"


def init_run(kwargs: dict[str, Any], mode: str, where: str | os.PathLike[str]) -> Any:
    """``wandb.init(**kwargs, mode=mode)`` within `init_timeout_s`; an online run that still fails
    to start (a refused key, a server that does not answer) is started offline, with one warning
    line, so that what the command already wrote is logged all the same."""
    quiet_wandb()
    import wandb

    settings = wandb.Settings(init_timeout=init_timeout_s())
    try:
        return wandb.init(**kwargs, mode=mode, settings=settings)
    except Exception as exc:
        if mode != "online" or not type(exc).__module__.startswith("wandb"):
            raise
        text = " ".join(str(exc).split())[:200]
        print(f"W&B: the online run did not start ({type(exc).__name__}: {text}); logging offline under {where}/wandb "
              f"instead (upload later with 'wandb sync {where}/wandb/offline-run-*')", file=sys.stderr, flush=True)
        return wandb.init(**kwargs, mode="offline", settings=settings)
