# Smoke study: three objectives, one seed, the `tiny` dataset and tiny budgets. Minutes on 2 CPU cores;
# the test suite runs it end to end. Numbers from it mean nothing: it checks the pipeline, not objectives.
#   embodied-aux study --config configs/study/smoke.yaml --out runs/smoke
name: smoke
out: studies/smoke
objectives:
  - {loss: imitation}
  - {loss: simple_inv_dyn}
  - {loss: cpca, loss_args: {horizon: 4}}
seeds: [0]
tasks: [objectnav, leave_and_return]
baselines: [move_ahead, modal|A, modal|T, end_to_end]
backbone: random_conv
backbone_args: {channels: 32, seed: 0}
data:
  root: null            # default OUT/data, generated from the preset when missing
  preset: tiny
  max_frames_per_batch: 512
  num_workers: 0
pretrain: {max_frames: 3000, lr: 0.001}
probe: {max_frames: 2000}
wandb: {project: embodied-aux, group: null, mode: null}
parallel: 1
trainer: {accelerator: cpu, devices: 1, enable_progress_bar: false, log_every_n_steps: 5}
