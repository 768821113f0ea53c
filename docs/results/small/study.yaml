name: small
out: /tmp/study2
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
- loss: cpca
  loss_args:
    horizon: 4
  pretrain_tasks:
  - objectnav
  label: cpca-k4@objectnav
- loss: cpca_softmax
  loss_args:
    horizon: 4
  pretrain_tasks:
  - objectnav
  label: cpca_softmax-k4@objectnav
- loss: cpca
  loss_args:
    horizon: 8
  pretrain_tasks:
  - objectnav
  label: cpca-k8@objectnav
- loss: cpca_softmax
  loss_args:
    horizon: 8
  pretrain_tasks:
  - objectnav
  label: cpca_softmax-k8@objectnav
- loss: hindsight_obs
  loss_args: {}
  pretrain_tasks:
  - explore
  label: hindsight_obs
- loss: hindsight_traj
  loss_args: {}
  pretrain_tasks:
  - explore
  label: hindsight_traj
- loss: imitation
  loss_args: {}
  pretrain_tasks:
  - random_walk
  label: imitation@random_walk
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
backbone_args:
  channels: 128
  seed: 0
data:
  root: null
  preset: small
  max_frames_per_batch: 512
  num_workers: 0
pretrain:
  max_frames: 40000
  lr: 0.0005
probe:
  max_frames: 25000
  max_frames_per_batch: 128
  lr: 0.002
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
runner: null
resolved_data_root: /tmp/study2/data
