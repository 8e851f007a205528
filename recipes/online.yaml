# Table II / Fig. 3 left (online learning) in the simulated cell, sized for a 2-core laptop (<= 60 min from
# nothing, the warm start included): 64x64 heightmaps of online bins (10-12 everyday objects), 80 bins per run
# (~1,150 attempts: the length of the paper's Fig. 3 and of online_paper.yaml), 4 variants x 2 seeds = 8 runs and 2 control runs, from a warm start of
# its own: pretrained on the data and with the settings of the one recipes/quick.yaml and recipes/table1.yaml share,
# with pretraining seeds 0-2, and the best of them on online validation bins kept (pretrain.select below).
#   sslbench online --recipe recipes/online.yaml --runs-dir runs/online --workers 2 --report reports/online
# Why these settings (docs/learning.md): at 32x32 and with the paper's lr 1e-5 on both heads, the earlier
# recipe's success fell in every run (the sparse actor loss moved the actor off the seal cone); here the actor
# stays the warm start's (actor_lr 0) and the critic learns at 1e-4, the replay holds the latest 500 attempts.
# The critic's map is anchored to the warm start's away from the labelled pixels (anchor_weight 10, not in the
# paper): without it the sparse fine-tune let the map drift and tripled the failures on edges and the bin.
# 3 training steps per attempt, not the paper's 10: on this budget attempts are what learning lacks, not steps
# (docs/studies/online-steps-pilots.yaml: at the same 30 bins ON at 3:1 did at least as well as at 10:1, and 3:1
# plays 80 bins in the time 10:1 plays 30).
# The control block is the warm start acting on the same bins and seeds without training (0 steps): Table II's
# "SR - WS" column and finding T2-learn compare every variant's windows with it. Every run's final policy is then
# played greedy on 600 held-out attempts (evaluation.sim, as `sslbench evaluate RUN --sim --attempts 600`); the
# control's figure there is the warm start's.
description: "Table II (quick): online learning in simulation, 64x64, 80 bins of 10-12 objects, 3 steps per attempt, 2 seeds, from a warm start chosen among 3 pretraining seeds, beside the warm start acting alone"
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
  blocks:
    - name: control             # the warm start acting alone on the same bins: no training steps
      axes: {variant: ["on"]}
      train: {train_steps_per_attempt: 0}
    - name: "on"
      axes: {variant: ["on"]}
    - name: fixmatch
      axes: {variant: [fixmatch], tau: [0.95]}
    - name: flexmatch
      axes: {variant: [flexmatch], tau: [0.95], tau_lb: [0.9], soft: [false], contextual: [false]}
    - name: flexmatch-soft-ctx
      axes: {variant: [flexmatch], tau: [0.95], tau_lb: [0.9], soft: [true], contextual: [true], topk: [full]}
