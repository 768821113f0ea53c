"""Every committed study config parses, validates against the installed objectives and plans its
jobs; the reference study's holds every row of the reference study."""
from __future__ import annotations

from pathlib import Path

import pytest

from embodied_aux.study.cli import _known_losses, parse_study_args
from embodied_aux.study.config import validate_config
from embodied_aux.study.plan import plan_jobs

REPO = Path(__file__).resolve().parents[1]
CONFIGS = sorted((REPO / "configs" / "study").glob("*.yaml"))


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_each_study_config_parses_validates_and_plans(path: Path, tmp_path: Path) -> None:
    cfg, _ = parse_study_args(["--config", str(path), f"--out={tmp_path / 'out'}"])
    validate_config(cfg, _known_losses())
    assert not Path(path.read_text().split("\nout: ", 1)[1].split()[0]).is_absolute()  # relative, as users run them
    jobs = plan_jobs(cfg, tmp_path / "out", tmp_path / "data")
    assert len({j.name for j in jobs}) == len(jobs) and any(j.kind == "fit" for j in jobs)


def test_the_reference_config_has_every_row_of_the_reference_study() -> None:
    cfg, _ = parse_study_args(["--config", str(REPO / "configs/study/reference.yaml")])
    labels = {o.display_label() for o in cfg.objectives}
    reference = {"imitation", "inv_dyn", "simple_inv_dyn", "fwd_dyn", "simple_fwd_dyn", "temp_dist", "simple_temp_dist",
                 "cpca-k4@objectnav", "cpca-k8@objectnav", "cpca_softmax-k4@objectnav", "cpca_softmax-k8@objectnav",
                 "hindsight_obs", "hindsight_traj"}
    assert reference <= labels and {"gid-k4", "adp-k6", "pbl-k8", "imitation@random_walk"} <= labels
    assert len(cfg.seeds) >= 3 and set(cfg.baselines) == {"move_ahead", "modal|A", "modal|T", "end_to_end"}
    assert cfg.evaluate is not None and cfg.evaluate.episodes > 0
