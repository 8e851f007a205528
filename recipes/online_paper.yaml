# Table II / Fig. 3 left at the paper's scale: 128x128 heightmaps, the default ConvSAC network, a warm start
# pretrained 100 epochs on about 72 offline 4-object scenes, 80 bins (about 1000 grasp attempts) per run,
# 10 training steps per attempt at lr 1e-5, 4 variants x 2 seeds. Hours per run on a CPU; use a GPU:
#   sslbench online --recipe recipes/online_paper.yaml --runs-dir runs/online-paper --device cuda
description: "Table II (paper scale): online learning in simulation, 128x128, 80 bins of 10-12 objects, 2 seeds"
pretrain:
  checkpoint: runs/online-paper-pretrain/pretrain.pt
  collect:
    out: runs/online-paper-pretrain/offline
    logs: runs/online-paper-pretrain/offline-logs
    attempts: 1000
    scene_set: offline
    objects: "4"
    policy: heuristic
    resolution: 128
    seed: 1000
    workers: 4
  train:
    epochs: 100
    seed: 0
online:
  bins: 80
  max_attempts_per_bin: 15
  train_steps_per_attempt: 10
  replay_capacity: 500
  window: 15
  policy_net: train
  exploration: {rule: epsilon_greedy, epsilon: 0.05, taboo_radius_m: 0.02}
  sim: {objects: "10-12", scene_set: online, resolution: 128}
  optim: {lr: 1.0e-5, batch_size: 4}
  dataset: true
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
