# Tiny, for tests and smoke checks: 16x16, one epoch, 7 runs of the Table I grid's kinds.
description: "CI: a few tiny runs of each kind"
dataset:
  path: datasets/ci
  train_size: 24
  eval_size: 8
  split_seed: 0
  negatives_per_image: 2
  collect:
    attempts: 40
    scene_set: offline
    objects: "10-12"
    policy: heuristic
    resolution: 16
    seed: 0
    workers: 1
    logs: datasets/ci-logs
train:
  epochs: 1
  device: cpu
  network: {widths: [4, 8], embed_dim: 8, head_hidden: 8}
  optim: {batch_size: 4}
  augment: {weak_shift_px: 1.0, strong_shift_px: 3.0}
grid:
  axes:
    seed: [0]
    train_size: [12]
  blocks:
    - name: "on"
      axes: {variant: ["on"], train_size: [12, 24]}
    - name: fixmatch
      axes: {variant: [fixmatch], tau: [0.95], topk: [full]}
    - name: adaptive
      axes: {variant: [flexmatch, freematch], tau_lb: [0.5], soft: [true], contextual: [true], topk: [5, full]}
