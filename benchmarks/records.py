"""Benchmark records: what one run of a benchmark measured, next to the code and machine that measured it.

Every benchmark under ``benchmarks/`` takes ``--record [PATH]``: with it the run leaves one JSON
record, at PATH or (without one) under ``benchmarks/results/BENCHMARK/``, named by the time and
the commit. The docs quote figures only from records (``benchmarks/render_docs.py`` renders their
tables), so a figure keeps its commit, date, machine and command; the history of a figure is the
list of its records, not prose.

A record (``schema: embodied_aux_record``, ``schema_version: 2``):

- ``benchmark``: the script's name (``bench_train``) or, for a study, ``study``;
- ``commit``: the checked-out commit (``+dirty`` when tracked files were modified), ``unknown``
  when it was not written down;
- ``date``: UTC, ISO 8601 (a day, for measurements recorded after the fact);
- ``machine``: ``cpu`` (the model name), ``cores`` (usable by this process), ``torch``,
  ``threads`` (torch's intra-op threads), ``python``; any of them ``unknown`` when not recorded;
- ``command``: as typed (a list when a record combines several runs);
- ``figures``: what the run measured, in the benchmark's own keys (its docstring says which);
- optional ``note`` (what a reader of the figures must know: what else ran), ``output`` (the
  lines the run printed) and ``source`` (for a record transcribed from an older document: the
  file and the commit that quoted the figures).

>>> import tempfile
>>> with tempfile.TemporaryDirectory() as tmp:
...     rec = make_record("bench_demo", ["--frames", "8"], {"rate": 1.5}, machine_info={"cpu": "x", "cores": 2})
...     path = write_record(rec, Path(tmp) / "r.json")
...     back = read_record(path)
>>> back["figures"], back["machine"]["threads"], back["schema_version"]
({'rate': 1.5}, 'unknown', 2)
"""
from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import io
import json
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any, Iterator, Sequence

__all__ = ["RESULTS", "SCHEMA", "SCHEMA_VERSION", "UNKNOWN", "Recording", "add_record_option", "commit", "default_path",
           "load_records", "machine", "make_record", "read_record", "recording", "write_record"]

SCHEMA = "embodied_aux_record"
SCHEMA_VERSION = 2
UNKNOWN = "unknown"
#: where records live unless a run is told otherwise
RESULTS = Path(__file__).resolve().parent / "results"
REQUIRED = ("schema", "schema_version", "benchmark", "commit", "date", "machine", "command", "figures")
MACHINE_KEYS = ("cpu", "cores", "torch", "threads", "python")


def machine(threads: int | None = None) -> dict[str, Any]:
    """This machine as a record states it: CPU model, usable cores, torch version and threads, Python."""
    model = ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    try:
        cores: int | str = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or UNKNOWN
    torch_version, torch_threads = UNKNOWN, UNKNOWN
    if "torch" in sys.modules or threads is None:
        with contextlib.suppress(Exception):
            import torch

            torch_version, torch_threads = str(torch.__version__), torch.get_num_threads()
    return {"cpu": model or platform.processor() or UNKNOWN, "cores": cores, "torch": torch_version,
            "threads": threads if threads is not None else torch_threads, "python": platform.python_version()}


def commit(where: Path | None = None) -> str:
    """The commit checked out at ``where`` (default: this file's checkout), ``+dirty`` if tracked files changed."""
    cwd = where or Path(__file__).resolve().parent
    try:
        sha = subprocess.check_output(["git", "rev-parse", "HEAD"], cwd=cwd, text=True, stderr=subprocess.DEVNULL).strip()
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--"], cwd=cwd, stderr=subprocess.DEVNULL).returncode != 0
    except (OSError, subprocess.CalledProcessError):
        return UNKNOWN
    return sha + ("+dirty" if dirty else "")


def _now() -> _dt.datetime:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0)


def make_record(benchmark: str, command: str | Sequence[str], figures: dict[str, Any], *, note: str = "",
                output: Sequence[str] | None = None, machine_info: dict[str, Any] | None = None, commit_sha: str | None = None,
                date: str | None = None, **extra: Any) -> dict[str, Any]:
    """A record of one run. ``command``: the script's arguments (joined after ``benchmarks/BENCHMARK.py``) or a string."""
    if not isinstance(command, str):
        command = " ".join(["python", f"benchmarks/{benchmark}.py", *map(shlex.quote, command)])
    info = {key: UNKNOWN for key in MACHINE_KEYS} | (machine() if machine_info is None else dict(machine_info))
    record: dict[str, Any] = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "benchmark": benchmark,
                              "commit": commit_sha or commit(), "date": date or _now().isoformat().replace("+00:00", "Z"),
                              "machine": info, "command": command, "figures": figures}
    if note:
        record["note"] = note
    record.update(extra)
    if output is not None:
        record["output"] = list(output)
    return record


def default_path(record: dict[str, Any], root: Path | None = None) -> Path:
    """``root/BENCHMARK/YYYYMMDDTHHMMSS-COMMIT.json`` (root: `RESULTS`): sorted by name is sorted by time."""
    root = RESULTS if root is None else root
    stamp = "".join(c for c in str(record["date"]).split("+")[0] if c.isalnum())
    sha, dirty = str(record["commit"]).partition("+dirty")[:2]
    return root / str(record["benchmark"]) / f"{stamp}-{sha[:7] if sha != UNKNOWN else sha}{'-dirty' if dirty else ''}.json"


def write_record(record: dict[str, Any], path: Path | str | None = None) -> Path:
    """Write ``record`` (to :func:`default_path` when ``path`` is None); returns where it went."""
    missing = [key for key in REQUIRED if key not in record]
    if missing:
        raise ValueError(f"a record needs {', '.join(missing)}; got keys {sorted(record)}")
    out = Path(path) if path is not None else default_path(record)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(record, indent=1, ensure_ascii=False) + "\n")
    tmp.replace(out)
    return out


def read_record(path: Path | str) -> dict[str, Any]:
    """One record, checked: the schema, every required key and every machine key present."""
    data = json.loads(Path(path).read_text())
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise ValueError(f"{path}: not an {SCHEMA} (schema {data.get('schema') if isinstance(data, dict) else None!r})")
    if data.get("schema_version") != SCHEMA_VERSION:
        raise ValueError(f"{path}: schema_version {data.get('schema_version')!r}, this reader knows {SCHEMA_VERSION}")
    missing = [key for key in REQUIRED if key not in data] + [f"machine.{k}" for k in MACHINE_KEYS if k not in data.get("machine", {})]
    if missing:
        raise ValueError(f"{path}: missing {', '.join(missing)}")
    data["path"] = str(path)
    return data


def load_records(folder: str | None = None, root: Path | None = None) -> list[dict[str, Any]]:
    """Every record under ``root`` (`RESULTS`; in its subfolder ``folder`` when given), oldest first (by date, then name)."""
    root = RESULTS if root is None else root
    paths = sorted((root / folder).rglob("*.json") if folder else root.rglob("*.json"))
    records = [read_record(p) for p in paths]
    return sorted(records, key=lambda r: (str(r["date"]), Path(r["path"]).name))


def add_record_option(parser: argparse.ArgumentParser) -> None:
    """``--record [PATH]``: write this run's record to PATH, or under ``benchmarks/results/`` without one."""
    parser.add_argument("--record", nargs="?", const="", default=None, metavar="PATH",
                        help="write a JSON record of this run (commit, date, machine, command, figures) to PATH, "
                             "or under benchmarks/results/BENCHMARK/ without PATH")


class _Tee:
    """``stream`` that also keeps what was written; everything else (``fileno``, ``isatty``, ``encoding``:
    what a library wrapping stdout asks for, W&B's console capture among them) is the stream's own."""

    def __init__(self, stream: Any) -> None:
        self.stream, self.text = stream, io.StringIO()

    def write(self, s: str) -> int:
        self.text.write(s)
        return self.stream.write(s)

    def flush(self) -> None:
        self.stream.flush()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.stream, name)


class Recording:
    """What a run fills in: ``figures`` (its measurements) and ``note``; the printed lines are kept too."""

    def __init__(self, benchmark: str, argv: Sequence[str], target: str | None) -> None:
        self.benchmark, self.argv, self.target = benchmark, list(argv), target
        self.figures: dict[str, Any] = {}
        self.note = ""
        self.path: Path | None = None

    @property
    def enabled(self) -> bool:
        return self.target is not None


@contextlib.contextmanager
def recording(benchmark: str, argv: Sequence[str] | None, target: str | None) -> Iterator[Recording]:
    """Run a benchmark's body; with ``target`` set (``--record``'s value), write its record when the body ends.

    The record holds ``rec.figures`` as the body left them and every line the body printed. No
    record is written when the body raises.

    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     with recording("bench_demo", ["--n", "2"], str(Path(tmp) / "r.json")) as rec:
    ...         print("rate 3.0")
    ...         rec.figures["rate"] = 3.0
    ...     back = read_record(rec.path)  # doctest: +ELLIPSIS
    rate 3.0
    record: .../r.json
    >>> back["output"], back["figures"], back["command"]
    (['rate 3.0'], {'rate': 3.0}, 'python benchmarks/bench_demo.py --n 2')
    """
    args = list(sys.argv[1:] if argv is None else argv)
    rec = Recording(benchmark, args, target)
    if not rec.enabled:
        yield rec
        return
    tee = _Tee(sys.stdout)
    with contextlib.redirect_stdout(tee):  # type: ignore[type-var]  # (a duck-typed text stream)
        yield rec
    record = make_record(benchmark, args, rec.figures, note=rec.note, output=tee.text.getvalue().splitlines())
    rec.path = write_record(record, target or None)
    print(f"record: {rec.path}")
