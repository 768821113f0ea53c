"""The user docs teach and the records measure: sizes, no diaries, and tables that equal their records."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
USER_DOCS = sorted([REPO / "README.md", *(REPO / "docs").glob("*.md"), *(REPO / "docs" / "losses").glob("*.md")])
ISSUE = re.compile(r"(?<![\w/&])#\d+\b|\bissues?[ -]#?\d+", re.I)
ISO_DATE = re.compile(r"(?<!\d)(19|20)\d\d-[01]\d-[0-3]\d(?!\d)")


@pytest.fixture(scope="module")
def render(load_benchmark):
    return load_benchmark("render_docs")


def test_the_readme_fits_a_first_read() -> None:
    assert len((REPO / "README.md").read_text().splitlines()) <= 100


def test_the_performance_page_stays_a_page() -> None:
    assert len((REPO / "docs" / "performance.md").read_text().splitlines()) <= 250


@pytest.mark.parametrize("path", USER_DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_user_docs_name_no_issue_and_no_date(path: Path) -> None:
    """Dates and issue numbers belong to records and git history, not to pages a user reads."""
    bad = [f"{path.name}:{i}: {m.group(0)!r}" for i, line in enumerate(path.read_text().splitlines(), 1)
           for m in [*ISSUE.finditer(line), *ISO_DATE.finditer(line)]]
    assert not bad, "\n".join(bad)


def test_the_patterns_catch_what_they_are_for() -> None:
    assert ISSUE.search("fixed in issue 14") and ISSUE.search("(#16)") and ISSUE.search("issue-16")
    assert ISO_DATE.search("measured 2026-12-21, idle cores")
    assert not ISSUE.search("[probe](probe.md#the-probe) and `modal|T` k=4") and not ISO_DATE.search("commit f7ba55d, 1,574 s")


def test_every_generated_table_equals_what_its_records_give(render) -> None:
    """`make docs` (benchmarks/render_docs.py) is the only writer of these tables."""
    assert render.stale() == [], "run: python benchmarks/render_docs.py"


def test_every_generated_block_in_the_docs_is_known_and_closed(render) -> None:
    names = []
    for name in render.FILES:
        text = (REPO / name).read_text()
        opened = re.findall(r"<!-- generated: ([a-z0-9-]+) -->", text)
        closed = re.findall(r"<!-- end: ([a-z0-9-]+) -->", text)
        assert opened == closed, name
        names += opened
    assert set(names) <= set(render.BLOCKS)
    assert {"targets", "readme-results", "study-costs"} <= set(names)


def test_a_new_record_moves_its_table(render, load_benchmark, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The tables are a function of the records: a newer record (as `--record` writes one) replaces the old figures."""
    records = load_benchmark("records")
    monkeypatch.setattr(render, "ROOT", tmp_path)
    row = {"inputs": "features", "plain_frames_per_s": 1000, "project_frames_per_s": 1600, "ratio": 1.6, "round_median": 1.55,
           "round_low": 1.4, "round_high": 1.7, "gflop": 48.7, "peak_gflops": 150.0, "share_of_peak": 0.6, "target_needs": 0.55}
    rec = records.make_record("bench_train", ["--inputs", "features"], {"rows": [row | {"channels": 128}, row | {"channels": 2048, "ratio": 1.3}]},
                              machine_info={"cpu": "Test CPU", "cores": 8, "torch": "9.9", "threads": 8, "python": "3"},
                              commit_sha="a" * 40, date="2099-01-01T00:00:00Z")
    records.write_record(rec, tmp_path / "bench_train" / "new.json")
    text = "\n".join(render.block_train_ratio())
    assert "| 1 | 1.60x | 1.55x (1.40x-1.70x) | 1.30x |" in text
    assert "commit aaaaaaa; Test CPU, 8 cores, torch 9.9, 8 threads" in text


def test_every_record_states_commit_date_machine_command_and_figures(load_benchmark) -> None:
    records = load_benchmark("records")
    found = records.load_records()  # read_record refuses a record without any of them
    assert len(found) >= 20
    for rec in found:
        assert rec["figures"], rec["path"]
        assert rec["commit"] == "unknown" or re.fullmatch(r"[0-9a-f]{7,40}(\+dirty)?", rec["commit"]), rec["path"]
        assert ISO_DATE.match(rec["date"]), rec["path"]


def test_nothing_points_at_the_old_records_folder() -> None:
    hits = [str(p.relative_to(REPO)) for p in [*REPO.glob("*.md"), *(REPO / "docs").rglob("*.md"), *(REPO / "configs").rglob("*.yaml"),
                                               *(REPO / "benchmarks").glob("*.py")] if "docs/records" in p.read_text()]
    assert not hits


def test_study_tables_render_from_a_studys_findings(render, tmp_path: Path) -> None:
    """The results table and the reading come from ``findings.json`` as the report wrote it: mean
    over seeds with the two-level interval, each finding's verdict and its deciding comparison."""
    import json

    from embodied_aux.study.report import build_report
    from tests.test_study_unit import _write_synthetic_study

    out = tmp_path / "s"
    _write_synthetic_study(out)
    build_report(out)
    rec = json.loads((out / "findings.json").read_text())
    table = "\n".join(render.study_results_table(out))
    imit = next(r for r in rec["rows"] if r["label"] == "imitation" and r["task"] == "objectnav")
    line = next(x for x in table.splitlines() if x.startswith("| imitation |"))
    assert f"| {imit['acc3']['value']:.3f} [{imit['acc3']['low']:.3f}, {imit['acc3']['high']:.3f}] |" in line
    assert "| modal\\|T | " in table and "(upper bound)" in table and "Mean of up to 2 seeds" in table
    reading = render.study_reading(out)
    e2e = next(x for x in reading if x.startswith("| The end-to-end model"))
    assert "| **agrees** | end_to_end − " in e2e and "Holm p" in e2e
    assert len([x for x in reading if x.startswith("| ") and "finding (reference study)" not in x]) == len(rec["findings"])


def test_the_anchor_choice_renders_from_a_studys_record(render, tmp_path: Path) -> None:
    """One line per rollout objective from ``anchor_pairs.json``: its per-task differences with their
    intervals, the verdict and what the evidence favours."""
    import json

    (tmp_path / "anchor_pairs.json").write_text(json.dumps({"schema": "anchor_pairs", "schema_version": 1, "equivalence_margin": 0.005,
        "family_size": 2, "pairs": [{"sampled": "pbl-k8-a0.25", "full": "pbl-k8", "fraction": 0.25, "verdict": "agrees",
        "favours": "sampling: not worse", "fit_cpu_ratio": 1.04, "cost": {},
        "tasks": [{"task": "objectnav", "value": 0.002, "low": -0.001, "high": 0.004, "threshold": -0.005, "p_holm": 0.0, "verdict": "agrees"},
                  {"task": "leave_and_return", "value": None, "low": None, "high": None, "threshold": -0.005, "p_holm": None,
                   "verdict": "unresolved"}]}]}))
    lines = render.study_anchor_choice(tmp_path)
    assert lines[2] == "| pbl-k8 | 0.25 | +0.002 [-0.001, +0.004] | — | **agrees** | sampling: not worse | 1.04 |"
    assert "above −0.005" in lines[-1] and "these 2 comparisons" in lines[-1]

