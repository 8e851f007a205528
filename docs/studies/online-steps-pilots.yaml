# The step-ratio pilots behind recipes/online.yaml's 80 bins at 3 training steps per attempt (docs/learning.md
# section 4), on ON: everything is that recipe as it was at f60d473 (30 bins at the paper's 10:1, the anchor
# at 10) except, per block, the schedule: as it was (steps10), 80 bins at 3:1 (steps3-bins80: the recipe's ON
# now, the same runs), and the control of those 80 bins, the warm start acting without training
# (no-training-bins80). 2 seeds; about 7 min a steps10 run, 7 min a steps3-bins80 run and 70 s a control run
# on one core:
#   sslbench online --recipe docs/studies/online-steps-pilots.yaml --runs-dir runs/online-steps --workers 2
# (no --report: every block is ON, one cell of Table II; docs/learning.md reads each run's result.json and
# metrics.jsonl, and `sslbench evaluate RUN --sim --attempts 200`)
description: "Online ON pilots (docs/learning.md section 4): 30 bins at 10 steps per attempt against 80 bins at 3, and the 80 bins' control"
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
online:                         # sslbench.online.OnlineConfig: the defaults of every run
  bins: 30
  max_attempts_per_bin: 15      # an episode ends when the bin is clear or after 15 attempts
  train_steps_per_attempt: 10   # the paper's 10:1 asynchronous ratio, interleaved
  replay_capacity: 500
  window: 15                    # SR and BCR over the latest 15 bins
  policy_net: train
  exploration: {rule: epsilon_greedy, epsilon: 0.05, taboo_radius_m: 0.02}
  sim: {objects: "10-12", scene_set: online, resolution: 64}
  optim: {lr: 1.0e-4, actor_lr: 0.0, batch_size: 4, anchor_weight: 10.0}   # paper: 1e-5 for both heads, no anchor
  augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}   # the paper's 10/30 px at 128, scaled to 64
  dataset: true                 # ingest each run's episode logs into RUN_DIR/dataset at the end
grid:
  axes:
    seed: [0, 1]
    variant: ["on"]
  blocks:
    - name: steps10
      train: {}
    - name: steps3-bins80
      train: {bins: 80, train_steps_per_attempt: 3}
    - name: no-training-bins80
      train: {bins: 80, train_steps_per_attempt: 0}
