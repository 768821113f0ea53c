seed_everything: 0
loss: cpca
loss_args:
  horizon: 4
model:
  backbone: random_conv
  backbone_args: {}
  lr: 0.0003
data:
  root: /tmp/v1work/study/data
  tasks:
  - objectnav
  max_frames_per_batch: 2048
  num_workers: null
budget:
  max_frames: 200000
probe:
  tasks:
  - objectnav
  - leave_and_return
  seeds:
  - 0
  max_frames: 100000
  max_frames_per_batch: 512
  lr: 0.001
  val_split: null
trainer:
  default_root_dir: /tmp/v1work/study/runs/cpca-k4@objectnav-s0
  max_epochs: -1
  accelerator: cpu
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: embodied-aux
      group: legacy
      name: cpca-k4@objectnav-s0
      save_dir: /tmp/v1work/study/runs/cpca-k4@objectnav-s0
      job_type: pretrain
