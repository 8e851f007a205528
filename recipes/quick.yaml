# Table I's grid shape (75 configurations x 3 seeds = 225 runs) sized for a 2-core laptop:
# 32x32 heightmaps, a tiny network, 5 epochs; train sizes 60 and 240 stand in for 500 and 3000.
# Measured on the 2-core dev machine (shared with other jobs, load ~6): collect + 225 runs + report in 12m45s.
#   sslbench ablate --grid recipes/quick.yaml --report reports/quick
description: "Table I (quick): the paper's grid on 32x32 heightmaps, 60/240 train attempts, 40 eval"
dataset:
  path: datasets/quick
  train_size: 240
  eval_size: 40
  split_seed: 0
  negatives_per_image: 4
  collect:
    attempts: 300
    scene_set: offline
    objects: "10-12"
    policy: heuristic
    resolution: 32
    seed: 0
    workers: 2
    logs: datasets/quick-logs
train:
  epochs: 5                 # the paper's 500 epochs do not fit 30 minutes for 225 runs on 2 cores ...
  device: cpu
  network: {widths: [8, 16], embed_dim: 16, head_hidden: 16}
  optim: {batch_size: 4, lr: 1.0e-3}   # ... so a 10x learning rate makes progress in 5 epochs (paper: 1e-4)
  augment: {weak_shift_px: 2.5, strong_shift_px: 7.5}   # the paper's 10/30 px at 128, scaled to 32
grid:
  axes:
    seed: [0, 1, 2]
    train_size: [60]
  blocks:
    - name: "on"
      axes: {variant: ["on"], train_size: [60, 240]}
    - name: fixmatch
      axes: {variant: [fixmatch], tau: [0.95], topk: [full]}
    - name: flexmatch
      axes: {variant: [flexmatch], tau: [0.95], tau_lb: [0.9, 0.7, 0.5], soft: [false, true],
             contextual: [false, true], topk: [5, 100, full]}
    - name: freematch
      axes: {variant: [freematch], tau_lb: [0.9, 0.7, 0.5], soft: [false, true],
             contextual: [false, true], topk: [5, 100, full]}
