name: reference
out: /work/worktrees/study/studies/reference
objectives:
- loss: imitation
  loss_args: {}
  pretrain_tasks:
  - explore
  label: imitation
  pretrain_frames: null
- loss: inv_dyn
  loss_args: {}
  pretrain_tasks:
  - explore
  label: inv_dyn
  pretrain_frames: null
- loss: simple_inv_dyn
  loss_args: {}
  pretrain_tasks:
  - explore
  label: simple_inv_dyn
  pretrain_frames: null
- loss: fwd_dyn
  loss_args: {}
  pretrain_tasks:
  - explore
  label: fwd_dyn
  pretrain_frames: null
- loss: simple_fwd_dyn
  loss_args: {}
  pretrain_tasks:
  - explore
  label: simple_fwd_dyn
  pretrain_frames: null
- loss: temp_dist
  loss_args: {}
  pretrain_tasks:
  - explore
  label: temp_dist
  pretrain_frames: null
- loss: simple_temp_dist
  loss_args: {}
  pretrain_tasks:
  - explore
  label: simple_temp_dist
  pretrain_frames: null
- loss: cpca
  loss_args:
    horizon: 4
  pretrain_tasks:
  - objectnav
  label: cpca-k4@objectnav
  pretrain_frames: null
- loss: cpca_softmax
  loss_args:
    horizon: 4
  pretrain_tasks:
  - objectnav
  label: cpca_softmax-k4@objectnav
  pretrain_frames: null
- loss: cpca
  loss_args:
    horizon: 8
  pretrain_tasks:
  - objectnav
  label: cpca-k8@objectnav
  pretrain_frames: null
- loss: cpca_softmax
  loss_args:
    horizon: 8
  pretrain_tasks:
  - objectnav
  label: cpca_softmax-k8@objectnav
  pretrain_frames: null
- loss: hindsight_obs
  loss_args: {}
  pretrain_tasks:
  - explore
  label: hindsight_obs
  pretrain_frames: null
- loss: hindsight_traj
  loss_args: {}
  pretrain_tasks:
  - explore
  label: hindsight_traj
  pretrain_frames: null
- loss: gid
  loss_args:
    horizon: 4
  pretrain_tasks:
  - explore
  label: gid-k4
  pretrain_frames: null
- loss: adp
  loss_args:
    horizon: 6
  pretrain_tasks:
  - explore
  label: adp-k6
  pretrain_frames: null
- loss: pbl
  loss_args:
    horizon: 8
  pretrain_tasks:
  - explore
  label: pbl-k8
  pretrain_frames: null
- loss: imitation
  loss_args: {}
  pretrain_tasks:
  - random_walk
  label: imitation@random_walk
  pretrain_frames: null
- loss: hindsight_traj
  loss_args:
    anchor_fraction: 0.25
  pretrain_tasks:
  - explore
  label: hindsight_traj-a0.25
  pretrain_frames: 399000
- loss: cpca
  loss_args:
    horizon: 8
    anchor_fraction: 0.25
  pretrain_tasks:
  - objectnav
  label: cpca-k8-a0.25@objectnav
  pretrain_frames: 525000
- loss: pbl
  loss_args:
    horizon: 8
    anchor_fraction: 0.25
  pretrain_tasks:
  - explore
  label: pbl-k8-a0.25
  pretrain_frames: 501000
seeds:
- 0
- 1
- 2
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
  lr: 0.001
probe:
  max_frames: 300000
  max_frames_per_batch: 512
  lr: 0.003
  end_to_end_lr: 0.001
  budgets:
  - 30000
  - 100000
  budget_seeds:
  - 0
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
  episodes: 200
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
resolved_data_root: /work/worktrees/study/studies/reference/data
resolved_run_root: /work/worktrees/study/studies/reference/data/features/random_conv-8537687fdc072f43
