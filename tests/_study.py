"""What the study tests share: the checkout's smoke config, the fake runner, reading results.csv."""
from __future__ import annotations

import csv
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "configs" / "study" / "smoke.yaml"
#: `embodied_aux.study.testing`: writes plausible results without training
FAKE = [sys.executable, "-m", "embodied_aux.study.testing"]


def read_rows(path: Path) -> list[dict[str, str]]:
    """The rows of a study's ``results.csv``."""
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))
