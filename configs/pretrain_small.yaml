# Pretraining on the `small` embedded dataset (make-data --preset small); `make demo` runs configs/study/demo.yaml.
# Any key can be overridden on the command line, e.g. --loss=hindsight_traj --budget.max_frames=1e6.
seed_everything: 0
loss: imitation
loss_args: {}
model:
  backbone: random_conv
  backbone_args: {channels: 128, seed: 0}
  hidden_size: 512
  lr: 0.0005
data:
  root: demo/data
  tasks: [explore]
  max_frames_per_batch: 2048
  num_workers: null    # auto: in-process on two cores or fewer (faster there), else one worker
budget:
  max_frames: 400000
trainer:
  default_root_dir: demo/run
  max_epochs: -1
  accelerator: cpu
  devices: 1
  val_check_interval: null
  log_every_n_steps: 10
