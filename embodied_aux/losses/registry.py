"""Registry of pretraining objectives over the entry-point group ``embodied_aux.losses``.

Names come from package metadata without importing anything; a plugin is imported only when it is
chosen (or when everything is listed). A plugin that fails to import, or whose object is not an
`AuxLoss` subclass, is reported with its name, distribution and error while the others still load
(after pluggy's ``load_setuptools_entrypoints``). Two distributions registering one name is an
error naming both. ``EMBODIED_AUX_DISABLE_PLUGIN_AUTOLOAD=1`` switches entry-point discovery off;
objectives registered in-process with :func:`register_loss` remain available.
"""
from __future__ import annotations

import inspect
import os
from dataclasses import dataclass
from importlib import metadata
from typing import TYPE_CHECKING, Any

from embodied_aux.errors import UserError

if TYPE_CHECKING:  # the entry-point metadata needs no torch; loading a plugin imports it (`_aux_loss`)
    from embodied_aux.losses.base import AuxLoss


def _aux_loss() -> type:
    from embodied_aux.losses.base import AuxLoss

    return AuxLoss

ENTRY_POINT_GROUP = "embodied_aux.losses"
AUTOLOAD_ENV = "EMBODIED_AUX_DISABLE_PLUGIN_AUTOLOAD"

_REGISTERED: dict[str, type[AuxLoss]] = {}


class PluginError(UserError):
    """A loss plugin is broken, duplicated or unknown."""


@dataclass(frozen=True)
class LossEntry:
    """One installed objective, known from metadata (``value`` is ``module:attr``)."""

    name: str
    value: str
    distribution: str
    version: str
    entry_point: metadata.EntryPoint | None = None
    cls: type[AuxLoss] | None = None  # set for in-process registrations

    @property
    def class_path(self) -> str:
        """Dotted import path of the class, as jsonargparse wants it."""
        return self.value.replace(":", ".")

    def load(self) -> type[AuxLoss]:
        """Import the plugin and check it is an `AuxLoss` subclass; raise `PluginError` if not."""
        if self.cls is not None:
            return self.cls
        assert self.entry_point is not None
        try:
            obj = self.entry_point.load()
        except Exception as exc:  # a broken plugin must not take the process down
            raise PluginError(
                f"loss plugin {self.name!r} ({self.value}) from distribution {self.distribution!r} failed to import: "
                f"{type(exc).__name__}: {exc}"
            ) from exc
        if not (inspect.isclass(obj) and issubclass(obj, _aux_loss())):
            raise PluginError(
                f"loss plugin {self.name!r} ({self.value}) from distribution {self.distribution!r} is not a subclass of "
                f"embodied_aux.losses.AuxLoss (got {obj!r})"
            )
        return obj

    def summary(self) -> str:
        """First line of the class docstring (imports the plugin)."""
        doc = inspect.getdoc(self.load()) or ""
        return doc.splitlines()[0] if doc else ""


def autoload_enabled() -> bool:
    return os.environ.get(AUTOLOAD_ENV, "").strip().lower() not in {"1", "true", "yes", "on"}


def register_loss(name: str, cls: type[AuxLoss]) -> None:
    """Register an objective in-process (for tests, notebooks or autoload-off setups)."""
    if not (inspect.isclass(cls) and issubclass(cls, _aux_loss())):
        raise TypeError(f"register_loss({name!r}): expected an AuxLoss subclass, got {cls!r}")
    _REGISTERED[name] = cls


def discover_losses() -> dict[str, LossEntry]:
    """Every installed objective by name, from metadata only (nothing is imported).

    Raises:
        PluginError: two distributions register the same name.
    """
    found: dict[str, LossEntry] = {}
    if autoload_enabled():
        for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
            dist = ep.dist.name if ep.dist is not None else "<unknown>"
            version = ep.dist.version if ep.dist is not None else ""
            if ep.name in found and found[ep.name].distribution != dist:
                raise PluginError(
                    f"loss name {ep.name!r} is registered twice: by {found[ep.name].distribution!r} "
                    f"({found[ep.name].value}) and by {dist!r} ({ep.value}); uninstall one of them"
                )
            found[ep.name] = LossEntry(ep.name, ep.value, dist, version, entry_point=ep)
    for name, cls in _REGISTERED.items():
        found[name] = LossEntry(name, f"{cls.__module__}:{cls.__qualname__}", "<registered>", "", cls=cls)
    return dict(sorted(found.items()))


def load_all() -> tuple[dict[str, type[AuxLoss]], dict[str, PluginError]]:
    """Import every objective; broken ones are returned as errors, the rest still load."""
    loaded: dict[str, type[AuxLoss]] = {}
    errors: dict[str, PluginError] = {}
    for name, entry in discover_losses().items():
        try:
            loaded[name] = entry.load()
        except PluginError as exc:
            errors[name] = exc
    return loaded, errors


def get_entry(name: str) -> LossEntry:
    entries = discover_losses()
    if name not in entries:
        known = ", ".join(entries) or "none (is a plugin installed?)"
        raise PluginError(f"unknown loss {name!r}; installed losses: {known}")
    return entries[name]


def get_loss_class(name: str) -> type[AuxLoss]:
    """The class registered as ``name``, importing only that plugin."""
    return get_entry(name).load()


def create_loss(name: str, **kwargs: Any) -> AuxLoss:
    """Instantiate objective ``name`` with ``kwargs`` checked (and typed) against its signature: the
    one builder of objectives (``fit``, the study, the test kit).

    Arguments arriving as strings from the command line (``--loss_args.horizon=8``) are converted
    to the declared types by jsonargparse; an unknown or mistyped argument, or a value the
    objective rejects, is a one-line error that names the objective and its arguments.
    """
    from jsonargparse import ArgumentParser

    entry = get_entry(name)
    cls = entry.load()
    parser = ArgumentParser(exit_on_error=False)
    parser.add_class_arguments(cls, "args")
    params = [p for p in inspect.signature(cls).parameters if p not in {"self", "args", "kwargs"}]
    try:
        cfg = parser.parse_object({"args": dict(kwargs)})
    except Exception as exc:  # jsonargparse raises ArgumentError with a readable message
        from embodied_aux.errors import option_error_line

        msg = option_error_line(str(exc).replace('"args.', '"loss_args.').replace("'args'", "--loss_args"), "embodied-aux fit")
        raise PluginError(f"loss {name!r} ({entry.distribution}): {msg}; its arguments are: {', '.join(params) or 'none'}") from None
    args = cfg.get("args")  # absent when the objective takes no arguments
    try:
        return cls(**(args.as_dict() if args is not None else {}))
    except ValueError as exc:  # the objective's own validation of a value
        raise PluginError(f"loss {name!r} ({entry.distribution}): {exc}") from None
