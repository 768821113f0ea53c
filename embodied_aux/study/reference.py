"""The reference study's published numbers (Li & Weihs 2023, Tables 1 and 2), labelled as theirs.

They come from ProcTHOR houses with a CLIP RN50 backbone and 100M frames, so they show the shape of
a result, not a target to match.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["REFERENCE", "REFERENCE_LABEL", "REFERENCE_OBJECTIVES", "TABLE1_OBJECTIVES", "load_reference"]

REFERENCE_LABEL = "reference study (ProcTHOR, CLIP RN50; not directly comparable)"
TABLE1_OBJECTIVES = ("imitation", "simple_inv_dyn", "hindsight_obs", "hindsight_traj")
#: The reference study's objectives and the trajectories it pretrained each on: the rows its findings
#: speak of. Rows a study adds beside them (Ye et al.'s objectives, the random-walk control, an
#: anchor-sampled variant) are in its tables, not in the check of those findings.
REFERENCE_OBJECTIVES: dict[str, str] = {
    "imitation": "explore", "inv_dyn": "explore", "simple_inv_dyn": "explore", "fwd_dyn": "explore",
    "simple_fwd_dyn": "explore", "temp_dist": "explore", "simple_temp_dist": "explore", "cpca": "objectnav",
    "cpca_softmax": "objectnav", "hindsight_obs": "explore", "hindsight_traj": "explore",
}

#: The reference study's published numbers (Li & Weihs 2023, Tables 1 and 2), copied from
#: ``shared/reference/paper_results.json`` so the package carries them.
REFERENCE: dict[str, Any] = {
    "source": "Li & Weihs, 'Understanding Representations Pretrained with Auxiliary Losses for Embodied Agent "
              "Planning', NeurIPS 2023 workshop. ProcTHOR houses, CLIP RN50 backbone, 100M pretraining frames, "
              "~50M probe frames, best of 3 seeds.",
    "table1_pretraining_action_accuracy": {
        "imitation": 0.756, "simple_inv_dyn": 0.867, "hindsight_obs": 0.824, "hindsight_traj": 0.894,
    },
    "table2_variants_acc3": [
        {"pretrain": "explore", "task": "leave_and_return", "original": "temp_dist", "original_acc3": 0.458,
         "variant": "simple_temp_dist", "variant_acc3": 0.553},
        {"pretrain": "explore", "task": "objectnav", "original": "temp_dist", "original_acc3": 0.518,
         "variant": "simple_temp_dist", "variant_acc3": 0.516},
        {"pretrain": "explore", "task": "objectnav", "original": "inv_dyn", "original_acc3": 0.558,
         "variant": "simple_inv_dyn", "variant_acc3": 0.601},
        {"pretrain": "explore", "task": "objectnav", "original": "fwd_dyn", "original_acc3": 0.488,
         "variant": "simple_fwd_dyn", "variant_acc3": 0.532},
        {"pretrain": "objectnav", "task": "objectnav", "original": "cpca(k=4)", "original_acc3": 0.515,
         "variant": "cpca_softmax(k=4)", "variant_acc3": 0.551},
        {"pretrain": "objectnav", "task": "objectnav", "original": "cpca(k=8)", "original_acc3": 0.516,
         "variant": "cpca_softmax(k=8)", "variant_acc3": 0.538},
    ],
}


def load_reference(path: Path | None = None) -> dict[str, Any]:
    """The reference numbers; from ``paper_results.json`` when given (same shape), else built in."""
    if path is None:
        return REFERENCE
    data = json.loads(Path(path).read_text())
    return {"source": data.get("source", ""),
            "table1_pretraining_action_accuracy": {k: v for k, v in data["table1_pretraining_action_accuracy"].items()
                                                   if isinstance(v, (int, float))},
            "table2_variants_acc3": list(data["table2_variants_acc3"]["rows"])}
