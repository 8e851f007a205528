# Table I's whole grid (75 configurations x 3 seeds = 225 runs) at recipes/quick.yaml's scale and on its data
# (the same warm start, dataset and training settings; see that file for why). The quick recipe runs 9 of
# these cells; this one is for an afternoon on a laptop or minutes on a cluster:
#   sslbench ablate --grid recipes/table1.yaml --workers 2 --report reports/table1
#   sslbench ablate --grid recipes/table1.yaml --engine packed --pack 16 --report reports/table1
# Expected on 2 cores (estimated from the quick recipe's runs: ~35 s an SSL run at n100, ~65 s an ON run at
# n600, each with its 100-attempt closed-loop evaluation): ~225 x 35 s / 2 = ~1.1 h.
description: "Table I (laptop scale): all 75 cells on 64x64 online heightmaps collected by the warm start, fine-tuned from it; ON 100/600, SSL on 100, 3 seeds"
pretrain:                       # the shared warm start (identical in quick, table1 and online recipes)
  checkpoint: runs/warm-start-64/pretrain.pt
  collect:                      # sslbench.sim.CollectConfig: offline 4-object scenes with ground truth
    out: runs/warm-start-64/offline
    logs: runs/warm-start-64/offline-logs
    attempts: 600
    scene_set: offline
    objects: "4"
    policy: heuristic
    resolution: 64
    seed: 1000
    workers: 2
  train:                        # sslbench.train.pretrain.PretrainConfig: dense ground-truth losses (defaults)
    epochs: 20
    threads: 2
    seed: 0
    network: {widths: [16, 32, 64], embed_dim: 32, head_hidden: 32, state_skip: true}
    optim: {lr: 1.0e-3}
    augment: {dihedral: true, colour: true}   # the bin's flips and transpose, RGB channel order (docs/learning.md)
dataset:
  path: datasets/quick64
  train_size: 600
  eval_size: 140
  split_seed: 0
  negatives_per_image: 4
  collect:
    attempts: 780
    scene_set: online           # the paper's evaluation scenes, 10-12 everyday objects
    objects: "10-12"
    policy: "model:runs/warm-start-64/pretrain.pt"   # the paper collects its evaluation data with its warm start
    epsilon: 0.1
    resolution: 64
    seed: 0
    workers: 2
    ground_truth: true          # dense ground truth on the eval images: does a model know grasp quality?
    logs: datasets/quick64-logs
train:
  epochs: 6
  device: cpu
  init: runs/warm-start-64/pretrain.pt
  optim: {batch_size: 4, lr: 3.0e-4, actor_lr: 0.0, weight_decay: 1.0e-4}
  augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}   # the paper's 10/30 px at 128, scaled to 64
  evaluation:
    sim: {attempts: 100}        # closed-loop greedy success on held-out online bins, beside heuristic and random
grid:
  axes:
    seed: [0, 1, 2]
    train_size: [100]
  blocks:
    - name: "on"
      axes: {variant: ["on"], train_size: [100, 600]}
    - name: fixmatch
      axes: {variant: [fixmatch], tau: [0.95], topk: [full]}
    - name: flexmatch
      axes: {variant: [flexmatch], tau: [0.95], tau_lb: [0.9, 0.7, 0.5], soft: [false, true],
             contextual: [false, true], topk: [5, 100, full]}
    - name: freematch
      axes: {variant: [freematch], tau_lb: [0.9, 0.7, 0.5], soft: [false, true],
             contextual: [false, true], topk: [5, 100, full]}
