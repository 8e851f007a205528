# Table I's findings, sized for a 2-core laptop (~20 min from nothing), on data like the paper's evaluation
# data: a warm start is pretrained on offline scenes with dense ground truth (shared with recipes/online.yaml
# and recipes/table1.yaml), it collects 780 grasps on online scenes (10-12 everyday objects) as the paper
# collects its 900, and every run is fine-tuned from it on the sparse 0/1 rewards.
#   sslbench ablate --grid recipes/quick.yaml --workers 2 --report reports/quick
# The 9 cells (45 runs) are those the paper's three findings compare (ON at two sizes, FixMatch, FlexMatch tau_lb 0.9 and
# 0.5 with and without soft weighting + contextual curriculum, FreeMatch tau_lb 0.7 both ways; all Full), 5
# seeds paired by seed; recipes/table1.yaml is all 75 cells at this scale.
# - sizes 100 and 600: the paper's 500 and 3000 (1:6) scaled to this dataset; at 250 vs 600 (1:2.4) ON's
#   difference was 0.89x with a CI reaching 1.01x over 3 seeds.
#
# Why these settings (numbers in docs/learning.md):
# - 64x64, not 32x32: at 32 px an object is a few pixels and even the analytic heuristic succeeds on 38-45% of
#   online grasps (64 px: 59-70%); no network trained at 32 px beat a random policy in closed loop.
# - the warm start: trained from scratch on a few hundred sparse rewards no network learned grasp quality
#   (a constant beat it on dense ground truth); the paper fine-tunes its pretrained ConvSAC online too.
# - actor_lr 0: the sparse actor loss (one action per image, at a pixel the critic chose) moved the warm
#   start's actor off the seal cone (out-of-cone actions 5% -> 34-60%, closed-loop success 0.565 -> 0.33-0.45);
#   with the actor kept, the critic learns from the rewards and the pseudo-labels (the paper's SSL target is Q).
# - critic lr 3e-4 and 6 epochs (150 steps at n100, 900 at n600): the paper's 1e-4 x 500 epochs does not fit;
#   6 epochs halve the warm start's eval MSE (0.070 -> 0.037 at n250, seed 0).
description: "Table I findings (quick): 64x64 online heightmaps collected by the warm start, fine-tuned from it; ON 100/600, SSL on 100, 5 seeds"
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
    seed: [0, 1, 2, 3, 4]
    train_size: [100]
  blocks:
    - name: "on"
      axes: {variant: ["on"], train_size: [100, 600]}
    - name: fixmatch
      axes: {variant: [fixmatch], tau: [0.95], topk: [full]}
    - name: flexmatch           # S and C both off or both on
      axes: {variant: [flexmatch], tau: [0.95], tau_lb: [0.9, 0.5], soft: [false, true], contextual: [false, true],
             topk: [full]}
      exclude: [{soft: [true], contextual: [false]}, {soft: [false], contextual: [true]}]
    - name: freematch
      axes: {variant: [freematch], tau_lb: [0.7], soft: [false, true], contextual: [false, true], topk: [full]}
      exclude: [{soft: [true], contextual: [false]}, {soft: [false], contextual: [true]}]
