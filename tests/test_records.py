"""`benchmarks/records.py`: what a benchmark run leaves behind, checked on a tiny fake benchmark."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def records(load_benchmark):
    return load_benchmark("records")


def fake_benchmark(records, argv: list[str]) -> int:
    """A benchmark as every script under benchmarks/ is one: options, ``--record``, printed figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=3)
    records.add_record_option(ap)
    args = ap.parse_args(argv)
    with records.recording("bench_fake", argv, args.record) as rec:
        rate = 2.5 * args.n
        print(f"rate {rate:.1f} frames/s")
        rec.figures["rate"] = rate
    return 0


def test_a_run_with_record_path_writes_the_record_there(records, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run.json"
    assert fake_benchmark(records, ["--n", "2", "--record", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed == ["rate 5.0 frames/s", f"record: {out}"]  # the figures still go to the console
    rec = records.read_record(out)
    assert rec["benchmark"] == "bench_fake" and rec["figures"] == {"rate": 5.0}
    assert rec["command"] == "python benchmarks/bench_fake.py --n 2 --record " + str(out)
    assert rec["output"] == ["rate 5.0 frames/s"]
    assert set(rec["machine"]) >= {"cpu", "cores", "torch", "threads", "python"}
    assert isinstance(rec["machine"]["cores"], int) and rec["machine"]["threads"] != ""
    assert rec["date"].endswith("Z") and rec["date"][:4].isdigit()
    assert rec["commit"] == "unknown" or len(rec["commit"].split("+")[0]) == 40


def test_without_a_path_the_record_goes_under_results_named_by_time_and_commit(records, tmp_path: Path,
                                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(records, "RESULTS", tmp_path)
    assert fake_benchmark(records, ["--record"]) == 0
    (path,) = (tmp_path / "bench_fake").glob("*.json")
    rec = json.loads(path.read_text())
    stamp, sha = path.stem.split("-", 1)
    assert stamp == "".join(c for c in rec["date"] if c.isalnum())
    assert sha == (rec["commit"][:7] if rec["commit"] != "unknown" else "unknown") + ("-dirty" if rec["commit"].endswith("+dirty") else "")
    assert [r["figures"] for r in records.load_records("bench_fake")] == [{"rate": 7.5}]


def test_without_record_nothing_is_written(records, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(records, "RESULTS", tmp_path / "results")
    assert fake_benchmark(records, []) == 0
    assert not any(tmp_path.rglob("*.json"))


def test_a_failed_run_leaves_no_record(records, tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    with pytest.raises(RuntimeError):
        with records.recording("bench_fake", [], str(out)):
            raise RuntimeError("the benchmark broke")
    assert not out.exists()


def test_a_record_missing_a_field_is_refused_on_read_and_write(records, tmp_path: Path) -> None:
    rec = records.make_record("bench_fake", [], {"x": 1}, machine_info={"cpu": "c"})
    assert rec["machine"]["cores"] == "unknown"  # what was not recorded says so
    del rec["commit"]
    with pytest.raises(ValueError, match="commit"):
        records.write_record(rec, tmp_path / "r.json")
    (tmp_path / "bad.json").write_text(json.dumps({"schema": records.SCHEMA, "schema_version": 2, "benchmark": "b"}))
    with pytest.raises(ValueError, match="missing"):
        records.read_record(tmp_path / "bad.json")


def test_records_are_listed_oldest_first(records, tmp_path: Path) -> None:
    for date, name in (("2030-01-02T00:00:00Z", "b"), ("2030-01-01T00:00:00Z", "a"), ("2030-01-03", "c")):
        records.write_record(records.make_record("x", [], {"n": name}, machine_info={}, commit_sha="unknown", date=date),
                             tmp_path / "x" / f"{name}.json")
    assert [r["figures"]["n"] for r in records.load_records("x", tmp_path)] == ["a", "b", "c"]


def test_its_examples_run(records) -> None:
    import doctest

    assert doctest.testmod(records).failed == 0
