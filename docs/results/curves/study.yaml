name: curves
out: /work/worktrees/study/studies/curves
objectives:
- loss: imitation
  loss_args: {}
  pretrain_tasks:
  - explore
  label: imitation
seeds:
- 0
tasks:
- objectnav
- leave_and_return
baselines:
- move_ahead
- modal|A
- modal|T
- end_to_end
backbone: random_conv
backbone_args: {}
embed: true
data:
  root: null
  preset: small
  max_frames_per_batch: 2048
  num_workers: null
pretrain:
  max_frames: 300000
  lr: 0.0003
probe:
  max_frames: 1000000
  max_frames_per_batch: 512
  lr: 0.003
  end_to_end_lr: 0.001
  budgets:
  - 30000
  - 100000
  - 300000
wandb:
  project: embodied-aux
  group: null
  mode: null
parallel: 1
trainer:
  accelerator: cpu
  val_check_interval: null
  check_val_every_n_epoch: 1
  log_every_n_steps: 10
  enable_progress_bar: false
fit_overrides: {}
rerun_failed: true
launcher: local
slurm:
  partition: null
  gpus_per_node: null
  tasks_per_node: null
  nodes: 1
  cpus_per_task: null
  mem_gb: null
  timeout_min: 1440
  array_parallelism: 256
  job_name: null
  setup: []
  additional_parameters: {}
  folder: null
runner: null
evaluate:
  enabled: true
  episodes: 0
  split: test
  mode: first_action
  max_steps: 200
  seeds: null
  policies:
  - expert
  - random
  - move_ahead
equivalence_margin: 0.005
resolved_data_root: /work/worktrees/study/studies/curves/data
resolved_run_root: /work/worktrees/study/studies/curves/data/features/random_conv-c1eda02ba32070e9
