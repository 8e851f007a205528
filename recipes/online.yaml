# Table II / Fig. 3 left (online learning) in the simulated cell, sized for a 2-core laptop (< 60 min with
# the warm start): 32x32 heightmaps, a tiny network, 40 bins per run, 4 variants x 2 seeds = 8 runs.
#   sslbench online --recipe recipes/online.yaml --runs-dir runs/online --workers 2 --report reports/online
description: "Table II (quick): online learning in simulation, 32x32, 40 bins of 10-12 objects, 2 seeds"
pretrain:                       # the warm start, made when the checkpoint is missing
  checkpoint: runs/online-pretrain/pretrain.pt
  collect:                      # sslbench.sim.CollectConfig: offline 4-object scenes with ground truth
    out: runs/online-pretrain/offline
    logs: runs/online-pretrain/offline-logs
    attempts: 300
    scene_set: offline
    objects: "4"
    policy: heuristic
    resolution: 32
    camera_width: 160
    camera_height: 120
    seed: 1000
    workers: 2
  train:                        # sslbench.train.pretrain.PretrainConfig (dense ground-truth pretraining)
    epochs: 60
    threads: 2
    seed: 0
    network: {widths: [8, 16], embed_dim: 16, head_hidden: 16}
online:                         # sslbench.online.OnlineConfig: the defaults of every run
  bins: 40
  max_attempts_per_bin: 15      # an episode ends when the bin is clear or after 15 attempts
  train_steps_per_attempt: 10   # the paper's 10:1 asynchronous ratio, interleaved
  replay_capacity: 500
  window: 15                    # SR and BCR over the latest 15 bins
  policy_net: train
  exploration: {rule: epsilon_greedy, epsilon: 0.05, taboo_radius_m: 0.02}
  sim: {objects: "10-12", scene_set: online, resolution: 32, camera_width: 160, camera_height: 120}
  optim: {lr: 1.0e-5, batch_size: 4}   # the paper's online learning rate, actor and critic
  augment: {weak_shift_px: 2.5, strong_shift_px: 7.5}   # the paper's 10/30 px at 128, scaled to 32
  dataset: true                 # ingest each run's episode logs into RUN_DIR/dataset at the end
grid:
  axes:
    seed: [0, 1]
  blocks:
    - name: "on"
      axes: {variant: ["on"]}
    - name: fixmatch
      axes: {variant: [fixmatch], tau: [0.95]}
    - name: flexmatch
      axes: {variant: [flexmatch], tau: [0.95], tau_lb: [0.9], soft: [false], contextual: [false]}
    - name: flexmatch-soft-ctx
      axes: {variant: [flexmatch], tau: [0.95], tau_lb: [0.9], soft: [true], contextual: [true], topk: [full]}
