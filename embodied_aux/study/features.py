"""The study's features and the one interface they attach to its stages through (in the spirit of
hydra's ``Callback``): a stage calls every feature's hook in `FEATURES` order, and imports no
feature itself.

The stages: **plan** (`embodied_aux.study.plan.plan_jobs`: each feature adds its jobs to the plan),
**collect** (`embodied_aux.study.collect.collect`: each feature reads its jobs' results into the
`StudyResults`), and **render** (`embodied_aux.study.report.build_report`: each feature writes its
files and returns its report section for a place in the report). A feature's statistics are its
own module's functions, which its section calls.

Features: learning curves (`embodied_aux.study.curves`, ``probe.budgets``), the closed loop
(`embodied_aux.study.evaluations`, an ``evaluate:`` section), decoding (`embodied_aux.study.decode`,
a ``decode:`` section) and anchor pairs (`embodied_aux.study.anchor_pairs`, rows with an
``anchor_fraction`` below 1). A feature the study's config does not turn on leaves every stage as
it was without it.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from embodied_aux.atomic import atomic_write_text

from embodied_aux.study.anchor_pairs import ANCHOR_PAIRS_FILE, anchor_pairs_report
from embodied_aux.study.curves import collect_curves, curves_section, learning_curves, plot_learning_curves, with_budget_jobs, write_curves_csv
from embodied_aux.study.decode import DECODING_FILE, add_decode_jobs, collect_decoding, decode_report, plan_decode_jobs
from embodied_aux.study.evaluations import add_evaluate_jobs, closed_loop_section, collect_evaluations, plan_evaluate_jobs

if TYPE_CHECKING:
    from embodied_aux.study.config import StudyConfig
    from embodied_aux.study.job import Job
    from embodied_aux.study.resultset import StudyResults

__all__ = ["FEATURES", "AnchorPairs", "ClosedLoopFeature", "Decoding", "LearningCurves", "Place", "StudyFeature", "sections"]

#: Where in the report a feature's section goes: after the main results table, after the table of
#: comparisons, or at the end (before the cost).
Place = Literal["results", "comparisons", "end"]


class StudyFeature:
    """A feature's hooks; each one left as it is here leaves its stage unchanged."""

    name = "feature"

    def plan(self, cfg: StudyConfig, out: Path, jobs: list[Job], data_root: Path, frames_root: Path) -> list[Job]:
        """``jobs`` with this feature's jobs added (``data_root``: what the runs train on;
        ``frames_root``: the frame dataset)."""
        return jobs

    def collect(self, res: StudyResults, out: Path) -> None:
        """Read this feature's jobs' results (``res.plan``) into ``res``."""

    def section(self, res: StudyResults, out: Path, place: Place) -> list[str]:
        """This feature's report lines for ``place`` (its files written into ``out``)."""
        return []


class LearningCurves(StudyFeature):
    name = "learning curves"

    def plan(self, cfg: StudyConfig, out: Path, jobs: list[Job], data_root: Path, frames_root: Path) -> list[Job]:
        return with_budget_jobs(cfg, jobs, out)

    def collect(self, res: StudyResults, out: Path) -> None:
        collect_curves(res, out)

    def section(self, res: StudyResults, out: Path, place: Place) -> list[str]:
        if place != "results":
            return []
        curves = learning_curves(res)  # None without probe.budgets
        if curves is not None:
            write_curves_csv(curves, out / "curves.csv")
            plot_learning_curves(res, curves, out)
        return curves_section(res, curves)


class ClosedLoopFeature(StudyFeature):
    name = "closed loop"

    def plan(self, cfg: StudyConfig, out: Path, jobs: list[Job], data_root: Path, frames_root: Path) -> list[Job]:
        return add_evaluate_jobs(jobs, plan_evaluate_jobs(cfg, out, frames_root, jobs))

    def collect(self, res: StudyResults, out: Path) -> None:
        collect_evaluations(res, out)  # closed-loop success/SPL into the rows

    def section(self, res: StudyResults, out: Path, place: Place) -> list[str]:
        return closed_loop_section(res) if place == "end" else []


class Decoding(StudyFeature):
    name = "decoding"

    def plan(self, cfg: StudyConfig, out: Path, jobs: list[Job], data_root: Path, frames_root: Path) -> list[Job]:
        return add_decode_jobs(jobs, plan_decode_jobs(cfg, out, data_root, jobs))

    def collect(self, res: StudyResults, out: Path) -> None:
        res.decoding = collect_decoding(res, out)

    def section(self, res: StudyResults, out: Path, place: Place) -> list[str]:
        if place != "end":
            return []
        lines, record = decode_report(res, out)
        if record is not None:
            atomic_write_text(out / DECODING_FILE, json.dumps(record, indent=1) + "\n")
        return lines


class AnchorPairs(StudyFeature):
    name = "anchor pairs"

    def section(self, res: StudyResults, out: Path, place: Place) -> list[str]:
        if place != "comparisons":
            return []
        lines, record = anchor_pairs_report(res)  # rows with anchor_fraction < 1 against their full rows
        if record is not None:
            atomic_write_text(out / ANCHOR_PAIRS_FILE, json.dumps(record, indent=1) + "\n")
        return lines


#: Every feature, in the order each stage calls them (the order of the plan's jobs and of the report's sections).
FEATURES: tuple[StudyFeature, ...] = (LearningCurves(), ClosedLoopFeature(), Decoding(), AnchorPairs())


def sections(res: StudyResults, out: Path, place: Place) -> list[str]:
    """Every feature's report lines for ``place``, in `FEATURES` order."""
    return [line for feature in FEATURES for line in feature.section(res, out, place)]
