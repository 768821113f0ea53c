"""``embodied-aux losses``: every installed pretraining objective, its distribution, version and summary.

A plugin that fails to import (or is not an `AuxLoss`) is listed by name and distribution with its
error, and every other objective is still listed. The exit status is 1 when any plugin is broken,
so CI can run ``embodied-aux losses`` as a smoke test of an environment; 0 otherwise. Two
distributions registering one name is an error (exit 2, one line naming both).
"""
from __future__ import annotations

import inspect
import sys
from typing import Sequence, TextIO

from embodied_aux.losses.registry import PluginError, autoload_enabled, discover_losses
from embodied_aux.options import OptionParser, add_flag

__all__ = ["main", "rows"]


def rows() -> list[tuple[str, str, str, str, str | None]]:
    """``(name, distribution, version, summary, error)`` per installed objective, sorted by name."""
    out = []
    for name, entry in discover_losses().items():
        try:
            cls = entry.load()
        except PluginError as exc:
            out.append((name, entry.distribution, entry.version, "", str(exc)))
            continue
        doc = inspect.getdoc(cls) or ""
        out.append((name, entry.distribution, entry.version, doc.splitlines()[0] if doc else "", None))
    return out


def _print_table(table: list[tuple[str, str, str, str, str | None]], stream: TextIO) -> None:
    header = ("NAME", "DISTRIBUTION", "VERSION", "SUMMARY")
    widths = [max([len(header[i])] + [len(r[i]) for r in table]) for i in range(3)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths) + "  {}"
    print(fmt.format(*header), file=stream)
    for name, dist, version, summary, error in table:
        print(fmt.format(name, dist, version, f"BROKEN: {error}" if error else summary), file=stream)


def main(argv: Sequence[str] | None = None) -> int:
    """List installed objectives; return 1 if any plugin is broken."""
    parser = OptionParser(
        prog="embodied-aux losses",
        description="List installed pretraining objectives (entry-point group 'embodied_aux.losses'). "
        "Exit status 1 when a plugin is broken.",
    )
    add_flag(parser, "--names", help="print only the names, one per line")
    args = parser.parse_args(list(argv or []))
    table = rows()
    if args.names:
        for row in table:
            print(row[0])
    elif table:
        _print_table(table, sys.stdout)
    else:
        hint = " (autoloading is off: EMBODIED_AUX_DISABLE_PLUGIN_AUTOLOAD is set)" if not autoload_enabled() else ""
        print(f"no pretraining objectives installed{hint}; install a plugin, e.g. pip install -e plugins/embodied-aux-imitation")
    broken = [r for r in table if r[4]]
    for name, dist, _, _, error in broken:
        print(f"embodied-aux losses: broken plugin {name!r} from {dist!r}: {error}", file=sys.stderr)
    return 1 if broken else 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main(sys.argv[1:]))
