name: resolve
out: /work/studies/resolve
objectives:
- loss: imitation
  loss_args: {}
  pretrain_tasks:
  - explore
  label: imitation
- loss: inv_dyn
  loss_args: {}
  pretrain_tasks:
  - explore
  label: inv_dyn
- loss: simple_inv_dyn
  loss_args: {}
  pretrain_tasks:
  - explore
  label: simple_inv_dyn
- loss: fwd_dyn
  loss_args: {}
  pretrain_tasks:
  - explore
  label: fwd_dyn
- loss: simple_fwd_dyn
  loss_args: {}
  pretrain_tasks:
  - explore
  label: simple_fwd_dyn
- loss: temp_dist
  loss_args: {}
  pretrain_tasks:
  - explore
  label: temp_dist
- loss: simple_temp_dist
  loss_args: {}
  pretrain_tasks:
  - explore
  label: simple_temp_dist
- loss: imitation
  loss_args: {}
  pretrain_tasks:
  - random_walk
  label: imitation@random_walk
seeds:
- 0
- 1
tasks:
- objectnav
- leave_and_return
baselines:
- move_ahead
- modal|A
- modal|T
- end_to_end
backbone: random_conv
backbone_args:
  channels: 128
  seed: 0
embed: true
data:
  root: null
  preset: small
  max_frames_per_batch: 1024
  num_workers: 0
pretrain:
  max_frames: 150000
  lr: 0.0005
probe:
  max_frames: 60000
  max_frames_per_batch: 256
  lr: 0.001
  budgets:
  - 6000
  - 20000
wandb:
  project: embodied-aux
  group: null
  mode: null
parallel: 2
trainer:
  accelerator: cpu
  devices: 1
  enable_progress_bar: false
  log_every_n_steps: 10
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
  episodes: 200
  split: test
  mode: first_action
  max_steps: 200
  seeds: null
  policies:
  - expert
  - random
  - move_ahead
resolved_data_root: /work/studies/resolve/data
resolved_run_root: /work/studies/resolve/data/features/random_conv-9484f929502c86d7
