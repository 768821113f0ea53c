# lightning.pytorch==2.6.6
seed_everything: 1
trainer:
  accelerator: cpu
  strategy: auto
  devices: auto
  num_nodes: 1
  precision: null
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      name: pbl-k8-s1
      save_dir: /work/worktrees/study/studies/reference/runs/pbl-k8-s1
      version: null
      offline: false
      dir: null
      id: null
      anonymous: null
      project: embodied-aux
      log_model: false
      experiment: null
      prefix: ''
      checkpoint_name: null
      add_file_policy: mutable
      entity: null
      notes: null
      tags: null
      config: null
      config_exclude_keys: null
      config_include_keys: null
      allow_val_change: null
      group: reference
      job_type: pretrain
      mode: null
      force: null
      reinit: null
      resume: null
      resume_from: null
      fork_from: null
      save_code: null
      tensorboard: null
      sync_tensorboard: null
      monitor_gym: null
      settings: null
  callbacks: null
  fast_dev_run: false
  max_epochs: -1
  min_epochs: null
  max_steps: -1
  min_steps: null
  max_time: null
  limit_train_batches: null
  limit_val_batches: null
  limit_test_batches: null
  limit_predict_batches: null
  overfit_batches: 0.0
  val_check_interval: null
  check_val_every_n_epoch: 1
  num_sanity_val_steps: null
  log_every_n_steps: 10
  enable_checkpointing: null
  enable_progress_bar: false
  enable_model_summary: null
  accumulate_grad_batches: 1
  gradient_clip_val: null
  gradient_clip_algorithm: null
  deterministic: null
  benchmark: null
  inference_mode: true
  use_distributed_sampler: true
  profiler: null
  detect_anomaly: false
  barebones: false
  plugins: null
  sync_batchnorm: false
  reload_dataloaders_every_n_epochs: 0
  default_root_dir: /work/worktrees/study/studies/reference/runs/pbl-k8-s1
  enable_autolog_hparams: true
  model_registry: null
model:
  backbone: precomputed
  backbone_args:
    channels: 128
    source:
      name: random_conv
      args:
        channels: 128
        seed: 0
  in_channels: 128
  hidden_size: 512
  prev_action_embed: 6
  lr: 0.001
  weight_decay: 0.0
  seed: 0
  loss: null
data:
  root: /work/worktrees/study/studies/reference/data/features/random_conv-8537687fdc072f43
  tasks:
  - explore
  train_split: train
  val_split: val
  test_split: test
  max_frames_per_batch: 2048
  num_workers: null
  shuffle_buffer: 64
  batches_per_epoch: null
  seed: 0
loss: pbl
loss_args:
  horizon: 8
budget:
  max_frames: 300000
checkpoint:
  dirpath: /work/worktrees/study/studies/reference/runs/pbl-k8-s1/checkpoints
  filename: best-{epoch}-{step}
  monitor: val/loss
  verbose: false
  save_last: true
  save_top_k: 1
  save_on_exception: false
  save_weights_only: false
  mode: min
  auto_insert_metric_name: false
  every_n_train_steps: null
  train_time_interval: null
  every_n_epochs: null
  save_on_train_epoch_end: null
  enable_version_counter: true
probe:
  tasks:
  - objectnav
  - leave_and_return
  seeds:
  - 1
  max_frames: 300000
  lr: 0.003
  max_frames_per_batch: 512
  data_root: null
  eval_split: test
  val_split: null
  k: 3
  num_workers: 0
  enabled: true
  barrier: true
ckpt_path: null
weights_only: null
