# Table I's grid shape (75 configurations x 3 seeds = 225 runs) sized for a 2-core laptop:
# 32x32 heightmaps of online scenes (10-12 everyday objects, the paper's evaluation data), a tiny network,
# 25 epochs; train sizes 60 and 240 stand in for 500 and 3000.
#   sslbench ablate --grid recipes/quick.yaml --report reports/quick
# Single runs measured on the 2-core dev machine (2 runs at a time, 1 thread each, another job running, load ~3)
# on this recipe's data (300 attempts, 111 successes, 41 on the floor; eval 40 attempts + 160 background negatives;
# constant predictor (train success rate) 0.162 at n60, 0.165 at n240; best constant in hindsight 0.061):
#   30 epochs:                              eval MSE (seed 0 / 1 / 2)     wall
#   on, n60                                 0.107 / 0.134 / 0.076          4-8 s
#   on, n240                                0.079 / 0.074 / 0.047          18 s
#   fixmatch tau 0.95 full, n60             0.058                          16 s
#   flexmatch lb0.9 soft ctx top100, n60    0.072                           9 s
#   flexmatch lb0.5 hard global top5, n60   0.120                          12 s
#   freematch lb0.7 hard global full, n60   0.058                          15 s
#   at epoch 25 (metrics.jsonl): on n60 0.109 / 0.152 / 0.086, on n240 0.066 / 0.058 / 0.053.
# Before (offline scenes, 5 epochs) every variant gave ~0.24, worse than the constant. Collection epsilon 0.4 and
# weight decay 1e-4 gave on n240 0.083 / 0.095 / 0.210 (seed 2 overfit the background) against on n60
# 0.112 / 0.127 / 0.162; weight decay 1e-2 alone: n240 seed 2 0.157; lr 5e-4: n240 seed 2 0.188, n60 0.193.
# This file (25 epochs), `sslbench ablate --only` from a fresh directory, 2 workers, the other job running:
#   collect + split + 6 ON runs 47 s: on n60 0.109 / 0.152 / 0.086 (3.7-6.5 s), on n240 0.066 / 0.058 / 0.053
#   (12.6-17.7 s); 6 flexmatch lb0.9 soft runs (seed 0) 40 s: 0.075-0.100 (8.6-15.1 s each).
# Expected grid: 216 SSL runs x 40 s / 6 = ~24 min under that load (~16 min at 9 s a run)
# + ON runs ~36 s + collect and split ~11 s + report: ~21-25 min of the 30 min budget.
description: "Table I (quick): the paper's grid on 32x32 online heightmaps, 60/240 train attempts, 40 eval, 25 epochs"
dataset:
  path: datasets/quick
  train_size: 240
  eval_size: 40
  split_seed: 0
  negatives_per_image: 4
  collect:
    attempts: 300
    scene_set: online       # the paper's evaluation scenes (offline = 4 simple objects, a different task)
    objects: "10-12"
    policy: heuristic
    epsilon: 0.8            # paper-like collection explores less (default 0.15, success ~0.6); at 32 px the
                            # quality map is often empty (a random object pixel) anyway, and exploring gives the
                            # labeled floor failures (41 of 300 here, 16 at 0.4, 7 at 0.15) that are the only
                            # signal for the eval's background negatives; success rate here 0.37 (paper ~0.64)
    resolution: 32
    seed: 0
    workers: 2
    logs: datasets/quick-logs
train:
  epochs: 25                # paper: 500; by 25 x 15 steps ON n60 has left the constant predictor behind
                            # (5 epochs: no variant beat it) and 225 runs still fit ~20 min on 2 cores
  device: cpu
  network: {widths: [8, 16], embed_dim: 16, head_hidden: 16}
  optim: {batch_size: 4, lr: 1.0e-3, weight_decay: 1.0e-2}   # wd paper 1e-4: 1e-2 keeps n240 from overfitting
                                                            # the background (see above); lr paper 1e-4: 10x so 25 x
                                                            # 15 steps train (lr 5e-4 did not beat the constant)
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
