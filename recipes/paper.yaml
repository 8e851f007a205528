# Table I of the paper at the paper's scale: 75 configurations x 3 seeds = 225 runs.
# 500 epochs, batch 4, 128x128 heightmaps, 3000 train / 400 eval attempts. Meant for GPUs or a cluster:
#   sslbench ablate --grid recipes/paper.yaml --engine ray --address auto --gpus-per-run 0.25
#   sslbench ablate --grid recipes/paper.yaml --engine slurm --partition gpu --gpus-per-run 1 --time-min 240
description: "Table I (paper scale): ON 500/3000, FixMatch, FlexMatch and FreeMatch x tau_lb x S x C x top-k, 3 seeds"
# The paper's evaluation data: grasps on online scenes (10-12 everyday objects) collected by its pretrained
# ConvSAC (the warm start of recipes/online_paper.yaml, the same spec and checkpoint); its runs train from
# scratch at the paper's lr 1e-4 (the paper names the warm start for collection and online learning only).
# The paper collects 900 points but also trains ON on 3000: 3400 are collected here (3000 train, 400 eval).
pretrain:
  checkpoint: runs/online-paper-pretrain/pretrain.pt
  collect:
    out: runs/online-paper-pretrain/offline
    logs: runs/online-paper-pretrain/offline-logs
    attempts: 1000
    scene_set: offline
    objects: "4"
    policy: heuristic
    resolution: 128
    seed: 1000
    workers: 4
  train:
    epochs: 100
    seed: 0
dataset:
  path: datasets/paper
  train_size: 3000
  eval_size: 400
  split_seed: 0
  negatives_per_image: 4
  collect:                  # sslbench.sim.CollectConfig, used when datasets/paper is missing
    attempts: 3400
    scene_set: online
    objects: "10-12"
    policy: "model:runs/online-paper-pretrain/pretrain.pt"
    epsilon: 0.1
    resolution: 128
    seed: 0
    workers: 8
    ground_truth: true
    logs: datasets/paper-logs
train:                      # defaults of every run (sslbench.train.TrainConfig)
  epochs: 500
  device: cuda
  optim: {batch_size: 4, lr: 1.0e-4, weight_decay: 1.0e-4, ema_momentum: 0.99}
grid:
  axes:                     # shared by every block
    seed: [0, 1, 2]
    train_size: [500]
  blocks:
    - name: "on"             # ConvSAC without SSL: the 500 and 3000 baselines
      axes: {variant: ["on"], train_size: [500, 3000]}
    - name: fixmatch        # fixed threshold 0.95, every pseudo-label
      axes: {variant: [fixmatch], tau: [0.95], topk: [full]}
    - name: flexmatch       # class-wise curriculum on top of tau 0.95
      axes: {variant: [flexmatch], tau: [0.95], tau_lb: [0.9, 0.7, 0.5], soft: [false, true],
             contextual: [false, true], topk: [5, 100, full]}
    - name: freematch       # self-adaptive threshold
      axes: {variant: [freematch], tau_lb: [0.9, 0.7, 0.5], soft: [false, true],
             contextual: [false, true], topk: [5, 100, full]}
