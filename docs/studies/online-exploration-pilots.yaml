# Exploration pilots for issue 16's "never below the warm start" target (docs/learning.md section 4): ON's
# trailing windows include the recipe's epsilon-greedy samples (epsilon 0.05: 4-5% of attempts, random pixels that
# succeed ~5% of the time), which cost the windows ~2.8 points against the warm start's greedy figure. Everything
# is recipes/online.yaml as at 6950a98 (its warm start, the best of pretraining seeds 0-2, and its bins) except,
# per block: epsilon 0 (the taboo kept) for ON and for the control of those bins, and epsilon 0 with the critic at
# 2e-4. 2 seeds, 80 bins at 3 steps per attempt, each final policy greedy on the 600 held-out attempts:
#   sslbench online --recipe docs/studies/online-exploration-pilots.yaml --runs-dir runs/online-explore --workers 2
# (no --report: every block is ON, one cell of Table II; docs/learning.md reads each run's result.json and
# metrics.jsonl; the epsilon-0.05 runs to compare with are recipes/online.yaml's own)
description: "Online ON exploration pilots (docs/learning.md section 4): epsilon 0, and epsilon 0 with the critic at 2e-4, beside an epsilon-0 control"
pretrain:                       # the shared warm start's data and settings, the best of 3 pretraining seeds on validation bins
  checkpoint: runs/warm-start-64-best3/pretrain.pt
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
  select:                       # seeds 0-2 (seed 0 is the shared warm start), each greedy on 600 attempts of online
    seeds: [0, 1, 2]            # bins of scene seed 777 (not the held-out 4242); the best is kept (docs/learning.md,
    sim: {attempts: 600, seed: 777}   # section 2: these bins rank pretraining seeds as the held-out ones do)
online:                         # sslbench.online.OnlineConfig: the defaults of every run
  bins: 80
  max_attempts_per_bin: 15      # an episode ends when the bin is clear or after 15 attempts
  train_steps_per_attempt: 3    # interleaved; the paper's asynchronous ratio is 10:1 (see the header)
  replay_capacity: 500
  window: 15                    # SR and BCR over the latest 15 bins
  policy_net: train
  exploration: {rule: epsilon_greedy, epsilon: 0.05, taboo_radius_m: 0.02}
  sim: {objects: "10-12", scene_set: online, resolution: 64}
  optim: {lr: 1.0e-4, actor_lr: 0.0, batch_size: 4, anchor_weight: 10.0}   # paper: 1e-5 for both heads, no anchor
  augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}   # the paper's 10/30 px at 128, scaled to 64
  dataset: true                 # ingest each run's episode logs into RUN_DIR/dataset at the end
  evaluation:
    sim: {attempts: 600}        # the final policy, greedy on held-out online bins (seed 4242), beside the heuristic
grid:
  axes:
    seed: [0, 1]
    variant: ["on"]
  blocks:
    - name: eps0-control        # the warm start acting greedy (with the taboo) on the same bins: no training
      train: {train_steps_per_attempt: 0, exploration: {epsilon: 0.0}}
    - name: eps0
      train: {exploration: {epsilon: 0.0}}
    - name: eps0-lr2e-4
      train: {exploration: {epsilon: 0.0}, optim: {lr: 2.0e-4}}
