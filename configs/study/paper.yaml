# The reference study's shape (Li & Weihs 2023), for a GPU machine: 100M pretraining frames, ~50M probe
# frames per task and seed, best of 3 seeds, CLIP RN50 layer4 features. Precompute the features once
# (the backbone is frozen, so every run would recompute the same ones):
#   embodied-aux make-data --preset large --out data/large
#   embodied-aux embed --backbone clip_rn50 --data.root data/large --out data/large-clip   # needs CLIP weights
#   embodied-aux study --config configs/study/paper.yaml --data.root=data/large-clip
# Rows: the reference study's objectives, plus Ye et al. 2021's gid, adp and pbl at their paper's horizons.
# Cost: 20 rows x 3 seeds = 60 fit runs of 100M + 2 x 50M frames each, plus 3 end-to-end runs; see
# docs/reproduce.md. One GPU runs one job at a time (parallel: 1); several GPUs: one study per GPU
# with disjoint --seeds and the same --out is NOT supported (one live study per folder), use one
# --out per seed and merge the CSVs.
# On a SLURM cluster one study fans all runs out as jobs: add --launcher=slurm --slurm.partition=P
# --slurm.gpus_per_node=N (docs/cluster.md, with a 4-GPU DDP run per job).
name: paper
out: studies/paper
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
seeds: [0, 1, 2]
tasks: [objectnav, leave_and_return]
baselines: [move_ahead, modal|A, modal|T, end_to_end]
backbone: precomputed   # CLIP RN50 layer4 features written by `embodied-aux embed` (2048 x 7 x 7)
backbone_args: {}
data:
  root: null            # pass --data.root=DIR of the feature dataset
  preset: null
  max_frames_per_batch: 8192
  num_workers: 4
pretrain: {max_frames: 100000000, lr: 0.0003}
probe: {max_frames: 50000000}
wandb: {project: embodied-aux, group: paper, mode: null}
parallel: 1
trainer: {accelerator: gpu, devices: 1, precision: bf16-mixed, enable_progress_bar: false, log_every_n_steps: 50}
