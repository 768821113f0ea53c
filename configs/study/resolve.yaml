# A study sized to resolve what it compares on 2 CPU cores (issue #16 item 6): the reference study's
# single-step action objectives, the dynamics and temporal-distance objectives with their simple
# variants (the rows its five findings turn on), an imitation-on-random-walks control, 2 seeds, the
# `small` preset's 1,000 test episodes per probe task, paired bootstrap CIs. CPC|A and the hindsight
# objectives (1.7-4x a step's cost, docs/performance.md) are left to `configs/study/small.yaml`: with
# them the study does not fit in one 3-hour session on 2 shared cores.
# docs/results/resolve/ holds its committed output; docs/reproduce.md reads it.
#
#   embodied-aux study --config configs/study/resolve.yaml
name: resolve
out: studies/resolve
objectives:
  - {loss: imitation}
  - {loss: inv_dyn}
  - {loss: simple_inv_dyn}
  - {loss: fwd_dyn}
  - {loss: simple_fwd_dyn}
  - {loss: temp_dist}
  - {loss: simple_temp_dist}
  - {loss: imitation, pretrain_tasks: [random_walk]}
seeds: [0, 1]
tasks: [objectnav, leave_and_return]
baselines: [move_ahead, modal|A, modal|T, end_to_end]
backbone: random_conv
backbone_args: {channels: 128, seed: 0}
data:
  root: null            # default OUT/data, generated from the preset when missing
  preset: small
  max_frames_per_batch: 1024   # ~150 optimiser steps of pretraining within the frame budget
  num_workers: 0               # two runs at once on two cores: no spare core for loader workers
pretrain: {max_frames: 150000, lr: 0.0005}
probe: {max_frames: 60000, max_frames_per_batch: 256, lr: 0.001, budgets: [6000, 20000]}   # budgets: learning curves (added after the runs)
# Closed loop (docs/evaluate.md): every probe and end-to-end model rolled out as a policy on the
# first 200 test episodes per task, beside the expert, random and move_ahead policies (added after
# the runs had trained: the section only adds jobs).
evaluate: {episodes: 200, mode: first_action, max_steps: 200}
wandb: {project: embodied-aux, group: null, mode: null}
parallel: 2
trainer: {accelerator: cpu, devices: 1, enable_progress_bar: false, log_every_n_steps: 10}
