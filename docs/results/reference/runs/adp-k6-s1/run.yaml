seed_everything: 1
loss: adp
loss_args:
  horizon: 6
model:
  backbone: random_conv
  backbone_args: {}
  lr: 0.001
data:
  root: /work/worktrees/study/studies/reference/data/features/random_conv-8537687fdc072f43
  tasks:
  - explore
  max_frames_per_batch: 2048
  num_workers: null
budget:
  max_frames: 300000
probe:
  tasks:
  - objectnav
  - leave_and_return
  seeds:
  - 1
  max_frames: 300000
  max_frames_per_batch: 512
  lr: 0.003
  val_split: null
trainer:
  default_root_dir: /work/worktrees/study/studies/reference/runs/adp-k6-s1
  max_epochs: -1
  accelerator: cpu
  val_check_interval: null
  check_val_every_n_epoch: 1
  log_every_n_steps: 10
  enable_progress_bar: false
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: embodied-aux
      group: reference
      name: adp-k6-s1
      save_dir: /work/worktrees/study/studies/reference/runs/adp-k6-s1
      job_type: pretrain
