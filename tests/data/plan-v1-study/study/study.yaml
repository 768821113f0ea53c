name: legacy
out: /tmp/v1work/study
objectives:
- loss: imitation
  loss_args: {}
  pretrain_tasks:
  - explore
  label: imitation
  pretrain_frames: null
- loss: cpca
  loss_args:
    horizon: 4
  pretrain_tasks:
  - objectnav
  label: cpca-k4@objectnav
  pretrain_frames: null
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
backbone_args: {}
embed: false
data:
  root: null
  preset: tiny
  max_frames_per_batch: 2048
  num_workers: null
pretrain:
  max_frames: 200000
  lr: 0.0003
probe:
  max_frames: 100000
  max_frames_per_batch: 512
  lr: 0.001
  end_to_end_lr: null
  budgets:
  - 1000
  budget_seeds:
  - 0
wandb:
  project: embodied-aux
  group: null
  mode: disabled
parallel: 1
trainer: {}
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
runner:
- /work/worktrees/study-owners/.venv/bin/python
- -m
- embodied_aux.study.testing
evaluate:
  enabled: true
  episodes: 4
  split: test
  mode: first_action
  max_steps: 200
  seeds:
  - 0
  policies:
  - expert
  - random
  - move_ahead
equivalence_margin: 0.005
decode:
  enabled: true
  seeds:
  - 1
  tasks: null
  train_episodes: 200
  val_episodes: 50
  test_episodes: 100
  decoders:
  - linear
  - mlp
  untrained: true
resolved_data_root: /tmp/v1work/study/data
resolved_run_root: /tmp/v1work/study/data
