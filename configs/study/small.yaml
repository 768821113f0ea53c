# Small study: every objective row of the reference study (eleven objectives; CPC|A and CPC|A-softmax
# at horizons 4 and 8, pretrained on objectnav trajectories as in the reference study's Table 2), Ye et al.
# 2021's gid, adp and pbl at their paper's horizons (4, 6, 8; not in the reference study), plus a
# random_walk control (imitation on random trajectories, which the reference study leaves open), the
# statistical baselines and the end-to-end upper bound, on the `small` embedded dataset.
# Sized for 2 CPU cores: 26 min for one seed (measured before gid/adp/pbl were added, which add three
# runs to the fourteen; docs/reproduce.md has the numbers; x3 for three seeds). One seed:
#   embodied-aux study --config configs/study/small.yaml --seeds=[0]
# all three seeds (the reference study's best-of-3):
#   embodied-aux study --config configs/study/small.yaml
name: small
out: studies/small
objectives:
  - {loss: imitation}
  - {loss: inv_dyn}
  - {loss: simple_inv_dyn}
  - {loss: fwd_dyn}
  - {loss: simple_fwd_dyn}
  - {loss: temp_dist}
  - {loss: simple_temp_dist}
  - {loss: cpca, loss_args: {horizon: 4}, pretrain_tasks: [objectnav]}
  - {loss: cpca_softmax, loss_args: {horizon: 4}, pretrain_tasks: [objectnav]}
  - {loss: cpca, loss_args: {horizon: 8}, pretrain_tasks: [objectnav]}
  - {loss: cpca_softmax, loss_args: {horizon: 8}, pretrain_tasks: [objectnav]}
  - {loss: hindsight_obs}
  - {loss: hindsight_traj}
  - {loss: gid, loss_args: {horizon: 4}}
  - {loss: adp, loss_args: {horizon: 6}}
  - {loss: pbl, loss_args: {horizon: 8}}
  - {loss: imitation, pretrain_tasks: [random_walk]}
seeds: [0, 1, 2]
tasks: [objectnav, leave_and_return]
baselines: [move_ahead, modal|A, modal|T, end_to_end]
backbone: random_conv
backbone_args: {channels: 128, seed: 0}
data:
  root: null            # default OUT/data, generated from the preset when missing
  preset: small
  max_frames_per_batch: 512    # ~80 optimiser steps of pretraining within the frame budget
  num_workers: 0               # two runs at once on two cores: no spare core for loader workers
pretrain: {max_frames: 40000, lr: 0.0005}
# per task; small batches so the probe gets ~200 optimiser steps (with 512-frame batches and this
# budget every probe stayed at the move_ahead solution)
probe: {max_frames: 25000, max_frames_per_batch: 128, lr: 0.002}
wandb: {project: embodied-aux, group: null, mode: null}
parallel: 2
trainer: {accelerator: cpu, devices: 1, enable_progress_bar: false, log_every_n_steps: 10}
