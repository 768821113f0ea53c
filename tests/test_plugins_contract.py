"""The contract kit over every installed objective (timm-style: parametrised over the registry)."""
from __future__ import annotations

import pytest

from embodied_aux.losses.registry import discover_losses, load_all
from embodied_aux.losses.testing import check_loss, contract_checks

BUILT_IN = {
    "imitation": "embodied-aux-imitation",
    "inv_dyn": "embodied-aux-dynamics",
    "simple_inv_dyn": "embodied-aux-dynamics",
    "fwd_dyn": "embodied-aux-dynamics",
    "simple_fwd_dyn": "embodied-aux-dynamics",
    "temp_dist": "embodied-aux-tempdist",
    "simple_temp_dist": "embodied-aux-tempdist",
    "cpca": "embodied-aux-cpca",
    "cpca_softmax": "embodied-aux-cpca",
    "hindsight_obs": "embodied-aux-hindsight",
    "hindsight_traj": "embodied-aux-hindsight",
    "gid": "embodied-aux-ye",
    "adp": "embodied-aux-ye",
    "pbl": "embodied-aux-ye",
}
ACTION_ACC = {"imitation", "inv_dyn", "simple_inv_dyn", "hindsight_obs", "hindsight_traj", "gid"}
LOADED, ERRORS = load_all()


def test_all_fourteen_built_in_objectives_are_installed_from_their_distributions() -> None:
    entries = discover_losses()
    assert not ERRORS, ERRORS
    for name, dist in BUILT_IN.items():
        assert name in entries, f"{name} is not installed (run `make install`)"
        assert entries[name].distribution == dist
        assert "._" not in entries[name].class_path and "._" not in "." + entries[name].value.split(":")[0]


def test_one_name_everywhere() -> None:
    """Entry-point name -> class name: snake_case name + ``Loss`` in CamelCase (CPCA stays upper)."""
    expected = {"imitation": "ImitationLoss", "inv_dyn": "InvDynLoss", "simple_inv_dyn": "SimpleInvDynLoss",
                "fwd_dyn": "FwdDynLoss", "simple_fwd_dyn": "SimpleFwdDynLoss", "temp_dist": "TempDistLoss",
                "simple_temp_dist": "SimpleTempDistLoss", "cpca": "CPCALoss", "cpca_softmax": "CPCASoftmaxLoss",
                "hindsight_obs": "HindsightObsLoss", "hindsight_traj": "HindsightTrajLoss",
                "gid": "GIDLoss", "adp": "ADPLoss", "pbl": "PBLLoss"}
    for name, cls_name in expected.items():
        assert LOADED[name].__name__ == cls_name


def test_action_metric_is_declared_where_action_accuracy_is_logged() -> None:
    for name in ACTION_ACC:
        assert LOADED[name].action_metric == "action_acc", name
    assert LOADED["hindsight_obs"].goal_dim == LOADED["hindsight_traj"].goal_dim == 8


@pytest.mark.parametrize("check", contract_checks())
@pytest.mark.parametrize("name", sorted(LOADED))
def test_contract(name: str, check: str) -> None:
    check_loss(LOADED[name], check)
