# Two pilots of the warm-start anchor (docs/learning.md section 4) on ON as recipes/online.yaml ran it before the
# anchor: everything is that recipe's (no anchor) except, per block, optim.anchor_weight 1 or 10, 2 seeds. The
# 10 block is what recipes/online.yaml now uses (its ON runs are these runs). Like the other studies here it is
# not regenerated with the reports.
#   sslbench online --recipe docs/studies/online-anchor-pilots.yaml --runs-dir runs/online-anchor --workers 2
# (no --report: both blocks are ON, one cell of Table II; docs/learning.md reads each run's result.json and
# metrics.jsonl, and `sslbench evaluate RUN --sim --attempts 200`)
description: "Online ON pilots (docs/learning.md section 4): the warm-start anchor at weights 1 and 10"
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
  optim: {lr: 1.0e-4, actor_lr: 0.0, batch_size: 4}   # paper: 1e-5 for actor and critic (docs/learning.md)
  augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}   # the paper's 10/30 px at 128, scaled to 64
  dataset: true                 # ingest each run's episode logs into RUN_DIR/dataset at the end
grid:
  axes:
    seed: [0, 1]
    variant: ["on"]
  blocks:
    - name: anchor1
      train: {optim: {anchor_weight: 1.0}}
    - name: anchor10
      train: {optim: {anchor_weight: 10.0}}
