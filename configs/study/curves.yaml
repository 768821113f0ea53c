# The learning curves that size configs/study/reference.yaml: imitation (pretrained 300K frames,
# frozen) and the end-to-end bound, probed at 30K, 100K, 300K and 1M frames per task, one seed,
# the same data, backbone and probe settings as the reference study. Does a 3x step past 300K gain
# less than 0.01 acc3 (docs/reproduce.md, "Sizing the reference study")? About an hour on 2 cores.
#
# Probe learning rates chosen on the val split (benchmarks/results/studies/probe-sweep.json): 3e-3 for the frozen
# probes, 1e-3 for end_to_end.
#
#   embodied-aux study --config configs/study/curves.yaml
name: curves
out: studies/curves
objectives:
  - {loss: imitation}
seeds: [0]
tasks: [objectnav, leave_and_return]
baselines: [move_ahead, modal|A, modal|T, end_to_end]
backbone: random_conv
backbone_args: {}
embed: true
data:
  root: null
  preset: small
  max_frames_per_batch: 2048
  num_workers: null
pretrain: {max_frames: 300000, lr: 0.0003}
probe: {max_frames: 1000000, max_frames_per_batch: 512, lr: 0.003, end_to_end_lr: 0.001, budgets: [30000, 100000, 300000]}
evaluate: {episodes: 0}
wandb: {project: embodied-aux, group: null, mode: null}
parallel: 1
trainer:
  accelerator: cpu
  val_check_interval: null
  check_val_every_n_epoch: 1
  log_every_n_steps: 10
  enable_progress_bar: false
