# Table I's grid shape (75 configurations x 3 seeds = 225 runs) sized for a 2-core laptop:
# 32x32 heightmaps of online scenes (10-12 everyday objects, the paper's evaluation data), a tiny network,
# 30 epochs; train sizes 60 and 240 stand in for 500 and 3000.
#   sslbench ablate --grid recipes/quick.yaml --report reports/quick
# Single runs measured on the 2-core dev machine (2 runs at a time, 1 thread each, another job running) on this
# recipe's data (300 attempts, 126 successes; eval 40 attempts + 160 background negatives):
#   run                                     eval MSE  constant predictor  wall
#   on, n60, seed 0 / seed 1                0.112 / 0.127     0.186        4.0 / 5.4 s
#   on, n240                                0.084             0.195       18.3 s
#   fixmatch tau 0.95, full, n60            0.062             0.186        8.6 s
#   flexmatch lb 0.9 soft ctx top100, n60   0.112             0.186       10.9 s
#   freematch lb 0.7 hard global full, n60  0.106             0.186       10.5 s
#   (best constant in hindsight 0.069; the old recipe, offline scenes and 5 epochs, gave ~0.24 for every variant)
#   `sslbench ablate --only` from a fresh directory: collect + split + the 2 ON seed-0 runs 32 s (same MSEs);
#   6 freematch lb0.9 soft runs 44 s at 2 workers (9.0-10.4 s each, 21 s for two while the other job ran).
#   25 epochs: ON n60 0.126 / 0.116, ON n240 0.105 (too close), fixmatch 0.074, flexmatch 0.093, SSL 8 s a run.
# Expected grid: 3 x (4.7 + 18.3) s + 216 x 9-12.3 s (mean of 9 measured SSL runs 12.3 s) = 2000-2730 s of runs
# / 2 workers = 17-23 min, + collect and split (~15 s) + report: ~18-23 min of the 30 min budget.
description: "Table I (quick): the paper's grid on 32x32 online heightmaps, 60/240 train attempts, 40 eval, 30 epochs"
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
    epsilon: 0.4            # paper-like collection explores less (default 0.15); at 32 px the quality map is
                            # often empty anyway, and more exploration gives more labeled floor failures, the
                            # only signal for the eval's background negatives (ON n60 0.22 -> 0.09-0.13 with it)
    resolution: 32
    seed: 0
    workers: 2
    logs: datasets/quick-logs
train:
  epochs: 30                # paper: 500; 30 x 15 steps is where ON n60 has left the constant predictor behind
                            # (5 epochs: no variant beat it) and 225 runs still fit ~20 min on 2 cores
  device: cpu
  network: {widths: [8, 16], embed_dim: 16, head_hidden: 16}
  optim: {batch_size: 4, lr: 1.0e-3}   # paper 1e-4: 10x so that 30 epochs of 15 steps train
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
