# `make demo`: the main job as a study of one row, run by `embodied-aux demo` (= `embodied-aux study
# --config configs/study/demo.yaml`, then the demo's acc3 and closed-loop tables). imitation pretrained on the
# `small` dataset's exploration trajectories (300K frames), frozen and probed on both tasks (100K
# frames each), beside the statistical baselines and the end-to-end upper bound; one seed. About 20
# minutes on 2 CPU cores. Every key can be overridden on the command line, e.g.
#   embodied-aux demo --data.preset=tiny --pretrain.max_frames=3000 --probe.max_frames=2000 --out=/tmp/demo
# The settings are fit's own defaults wherever the demo has no reason to differ, so the demo trains
# what `embodied-aux fit --loss=imitation --data.root=demo/data` would.
name: demo
out: demo
objectives:
  - {loss: imitation}
seeds: [0]
tasks: [objectnav, leave_and_return]
baselines: [move_ahead, modal|A, modal|T, end_to_end]
backbone: random_conv   # fit's default frame backbone, with its default arguments
backbone_args: {}
embed: true             # train and probe from its float16 features, embedded once next to the data
data:
  root: null            # default OUT/data, generated from the preset when missing
  preset: small
  max_frames_per_batch: 2048
  # Loader workers as fit chooses them: in the training process on two cores or fewer (faster
  # there), one worker otherwise; an epoch is the same data either way, so it changes speed, not numbers.
  num_workers: null
pretrain: {max_frames: 300000, lr: 0.0003}
probe: {max_frames: 100000, max_frames_per_batch: 512, lr: 0.001}
# Closed loop (docs/evaluate.md): the probes and the end-to-end model rolled out as policies on the
# first 200 test episodes per task, beside the expert, random and move_ahead policies on the same
# episodes; about 2 minutes a probe on 2 cores at most. --evaluate.episodes=0 skips it.
evaluate: {episodes: 200, mode: first_action, max_steps: 200}
wandb: {project: embodied-aux, group: null, mode: null}
parallel: 1             # one run at a time, with every core
trainer:
  accelerator: auto
  val_check_interval: null      # validate once per pass over the data
  check_val_every_n_epoch: 1
  log_every_n_steps: 10
  enable_progress_bar: false    # each run's output goes to its log.txt
