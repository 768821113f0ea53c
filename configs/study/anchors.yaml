# Anchor sampling at equal CPU time: is a rollout objective trained from a quarter of each episode's
# anchors (anchor_fraction: 0.25, an unbiased estimate of the same loss; docs/pretraining.md,
# "Rolling out from fewer anchors") downstream not worse than the full objective, when the sampled
# one spends the same CPU-seconds on pretraining and so sees more frames?
#
# The paired difference it is built to measure, per objective (hindsight_traj, cpca k=8 on ObjectNav
# trajectories, pbl k=8) and probe task (ObjectNav, LeaveAndReturn):
#     acc3(X-a0.25, seed s) - acc3(X, seed s)
# on the same test episodes, paired by seed (same initialisation and data order) and by test house;
# the sampled variant is "not worse" when the interval's lower bound is above -equivalence_margin.
# Both rows of a pair are probed alike (the same probe budget, learning rate and seeds), so the
# difference is the representation's.
#
# CPU-time matching: the full rows pretrain on 300K frames (reference.yaml's budget); each sampled
# row on 300K x (full step / sampled step), the ratio of the median training-step CPU times
# measured in one run of
#     benchmarks/bench_losses.py --frames 1024 --repeats 3 --only NAME --horizons 8 --skip-alone
#         --anchor-fractions 0.25 --threads 1 --clock cpu
# (2-core machine, nothing else running; benchmarks/results/bench_losses/anchor-fractions-quiet-*.json):
#     hindsight_traj  1.33x -> 399,000 frames  (its goals must stay exact: only the window encoder's
#                                               backward is sampled, so the saving is the smallest)
#     cpca k=8        1.75x -> 525,000 frames
#     pbl k=8         1.67x -> 501,000 frames
# The evaluation passes and the probes cost the same for both rows of a pair, so the matched budget
# is the pretraining step's; re-measure and re-derive these if the objectives' code changes.
#
#   embodied-aux study --config configs/study/anchors.yaml
name: anchors
out: studies/anchors
objectives:
  - {loss: hindsight_traj}
  - {loss: hindsight_traj, loss_args: {anchor_fraction: 0.25}, pretrain_frames: 399000}
  - {loss: cpca, loss_args: {horizon: 8}, pretrain_tasks: [objectnav]}
  - {loss: cpca, loss_args: {horizon: 8, anchor_fraction: 0.25}, pretrain_tasks: [objectnav], pretrain_frames: 525000}
  - {loss: pbl, loss_args: {horizon: 8}}
  - {loss: pbl, loss_args: {horizon: 8, anchor_fraction: 0.25}, pretrain_frames: 501000}
seeds: [0, 1, 2]
tasks: [objectnav, leave_and_return]
baselines: [move_ahead, modal|A, modal|T]   # to say whether a row left the floor
backbone: random_conv   # as reference.yaml
backbone_args: {}
embed: true
data:
  root: null            # default OUT/data, generated from the preset when missing
  preset: small
  max_frames_per_batch: 2048
  num_workers: null
pretrain: {max_frames: 300000, lr: 0.001}   # as reference.yaml
probe: {max_frames: 300000, max_frames_per_batch: 512, lr: 0.003, end_to_end_lr: 0.001}
equivalence_margin: 0.005
wandb: {project: embodied-aux, group: null, mode: null}
parallel: 1
trainer:
  accelerator: cpu
  val_check_interval: null
  check_val_every_n_epoch: 1
  log_every_n_steps: 10
  enable_progress_bar: false
