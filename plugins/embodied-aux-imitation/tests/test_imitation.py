from __future__ import annotations

import torch

from embodied_aux.losses.testing import AuxLossContract, build_loss, make_agent, make_batch, run_loss
from embodied_aux_imitation import ImitationLoss


class TestImitationContract(AuxLossContract):
    loss_cls = ImitationLoss


def test_bad_label_smoothing_quotes_value() -> None:
    import pytest

    with pytest.raises(ValueError, match="1.5"):
        ImitationLoss(label_smoothing=1.5)


def test_accuracy_counts_only_real_steps() -> None:
    agent = make_agent()
    loss = build_loss(ImitationLoss(), agent)
    batch = make_batch((6, 1, 3))
    with torch.no_grad():
        result, out = run_loss(loss, agent, batch)
        pred = loss.readout(out.beliefs).argmax(-1)
    expected = (pred == batch.actions)[batch.mask].float().mean()
    torch.testing.assert_close(result["action_acc"], expected)
