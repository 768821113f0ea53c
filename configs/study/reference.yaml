# The reference study whole, on 2 CPU cores: all 13 of its rows (imitation, the dynamics and
# temporal-distance objectives with their simple variants, CPC|A and CPC|A-softmax at k = 4 and 8
# pretrained on ObjectNav trajectories, both hindsight objectives), Ye et al.'s gid, adp and pbl,
# the imitation-on-random-walks control, every baseline and the end-to-end upper bound, 3 seeds
# (the reference reports the best of 3), and the closed loop of seed 0.
#
# Budgets (docs/reproduce.md, "Sizing the reference study"): 300K pretraining and 300K probe frames
# per task, the largest that fits in about 10 hours of 2 cores for every row and seed (an estimated
# ~60,000 CPU-s); the demo's curves have not flattened by 300K, so the learning curves of
# imitation and end_to_end are measured further, to 1M frames, in configs/study/curves.yaml.
# Here every row gets a learning curve of seed 0 (30K, 100K and the main 300K probe frames: about
# 8,000 CPU-s more; three seeds would triple that).
#
# Probe learning rates chosen on the val split (benchmarks/results/studies/probe-sweep.json): 3e-3 for the frozen
# probes, 1e-3 for end_to_end. Pretraining's learning rate and budget chosen on val by imitation's
# probes (benchmarks/results/studies/pretrain-sweep.json): 1e-3 (3e-4 and 3e-3 are within 0.01, 1e-4 below);
# 300K -> 1M pretraining frames gains under 0.01 val acc3 on both tasks, 100K -> 300K 0.016-0.052.
#
# The three rows with anchor_fraction 0.25 are the rollout objectives trained from a quarter of
# their anchors at the full rows' CPU time: the study is where the evidence for one or the other
# comes from, and the findings use the full rows (the reference study's objectives).
#
#   embodied-aux study --config configs/study/reference.yaml
name: reference
out: studies/reference
objectives:
  - {loss: imitation}
  - {loss: inv_dyn}
  - {loss: simple_inv_dyn}
  - {loss: fwd_dyn}
  - {loss: simple_fwd_dyn}
  - {loss: temp_dist}
  - {loss: simple_temp_dist}
  - {loss: cpca, loss_args: {horizon: 4}, pretrain_tasks: [objectnav]}
  - {loss: cpca_softmax, loss_args: {horizon: 4}, pretrain_tasks: [objectnav]}
  - {loss: cpca, loss_args: {horizon: 8}, pretrain_tasks: [objectnav]}
  - {loss: cpca_softmax, loss_args: {horizon: 8}, pretrain_tasks: [objectnav]}
  - {loss: hindsight_obs}
  - {loss: hindsight_traj}
  - {loss: gid, loss_args: {horizon: 4}}
  - {loss: adp, loss_args: {horizon: 6}}
  - {loss: pbl, loss_args: {horizon: 8}}
  - {loss: imitation, pretrain_tasks: [random_walk]}
  # Anchor sampling at equal CPU time (configs/study/anchors.yaml says how the frame budgets match
  # the full rows' CPU-seconds): each paired with its full row above, by seed and test house.
  - {loss: hindsight_traj, loss_args: {anchor_fraction: 0.25}, pretrain_frames: 399000}
  - {loss: cpca, loss_args: {horizon: 8, anchor_fraction: 0.25}, pretrain_tasks: [objectnav], pretrain_frames: 525000}
  - {loss: pbl, loss_args: {horizon: 8, anchor_fraction: 0.25}, pretrain_frames: 501000}
seeds: [0, 1, 2]
tasks: [objectnav, leave_and_return]
baselines: [move_ahead, modal|A, modal|T, end_to_end]
backbone: random_conv   # fit's default frame backbone, as the demo (its curves size this study)
backbone_args: {}
embed: true
data:
  root: null            # default OUT/data, generated from the preset when missing
  preset: small
  max_frames_per_batch: 2048
  num_workers: null
pretrain: {max_frames: 300000, lr: 0.001}
probe: {max_frames: 300000, max_frames_per_batch: 512, lr: 0.003, end_to_end_lr: 0.001, budgets: [30000, 100000], budget_seeds: [0]}
# Closed loop of seed 0's probes on the first 200 test episodes per task (the other seeds' would
# triple its cost for a figure the report quotes per row).
evaluate: {episodes: 200, mode: first_action, max_steps: 200, seeds: [0]}
# What each belief encodes (docs/decode.md): every checkpoint of every seed and the untrained
# architecture once per seed, at decode's default episode counts (about 40 CPU-s a job; the 63 jobs
# cost about 5 % of the study's probe training). Added after the rows ran: it reruns none of them.
decode: {seeds: null, train_episodes: 200, val_episodes: 50, test_episodes: 100, decoders: [linear, mlp], untrained: true}
equivalence_margin: 0.005
wandb: {project: embodied-aux, group: null, mode: null}
parallel: 1
trainer:
  accelerator: cpu
  val_check_interval: null
  check_val_every_n_epoch: 1
  log_every_n_steps: 10
  enable_progress_bar: false
