# The learning study's training-steps sweep (docs/learning.md section 5): the critic fine-tuned from the warm
# start on 600 grasps for 2, 6 (recipes/learning.yaml's on-warm-critic-n600, rerun here so the rows are paired)
# and 18 epochs; the same data, eval grasps and 200 closed-loop attempts as recipes/learning.yaml. It lives
# beside the docs until recipes/learning.yaml is next regenerated in full, when its rows move there.
#   sslbench study docs/studies/critic-steps.yaml --runs-dir runs/learning --out reports/learning-steps --workers 2
description: "Learning study, training steps: the warm start, and its critic fine-tuned on 600 grasps for 2, 6 and 18 epochs"
pretrain:                       # the shared warm start (identical to recipes/learning.yaml's)
  checkpoint: runs/warm-start-64/pretrain.pt
  collect:
    out: runs/warm-start-64/offline
    logs: runs/warm-start-64/offline-logs
    attempts: 600
    scene_set: offline
    objects: "4"
    policy: heuristic
    resolution: 64
    seed: 1000
    workers: 2
  train:
    epochs: 20
    threads: 2
    seed: 0
    network: {widths: [16, 32, 64], embed_dim: 32, head_hidden: 32, state_skip: true}
    optim: {lr: 1.0e-3}
    augment: {dihedral: true, colour: true}
datasets:
  online64:                     # recipes/learning.yaml's online64 (same path, collection and split)
    path: datasets/learning64
    collect: {attempts: 1200, scene_set: online, objects: "10-12", policy: "model:runs/warm-start-64/pretrain.pt",
              epsilon: 0.1, resolution: 64, seed: 7, workers: 2, ground_truth: true}
    split: {train: 1000, eval: 140, negatives: 4}
evaluation:
  data: online64
  sim: {attempts: 200}
settings:
  - name: warm-start
    note: "the shared warm start the rows start from, as it is (this machine's: the simulator's scenes differ a little between machines)"
    checkpoint: runs/warm-start-64/pretrain.pt
  - name: on-warm-critic-n600-epochs2
    note: "as recipes/learning.yaml's on-warm-critic-n600, 2 epochs (a third of its steps)"
    seeds: [0, 1]
    train: {data: online64, train_size: 600, init: runs/warm-start-64/pretrain.pt, epochs: 2,
            optim: {lr: 3.0e-4, actor_lr: 0.0}, augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  - name: on-warm-critic-n600
    note: "recipes/learning.yaml's on-warm-critic-n600: 6 epochs"
    seeds: [0, 1]
    train: {data: online64, train_size: 600, init: runs/warm-start-64/pretrain.pt, epochs: 6,
            optim: {lr: 3.0e-4, actor_lr: 0.0}, augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  - name: on-warm-critic-n600-epochs18
    note: "as on-warm-critic-n600, 18 epochs (three times its steps)"
    seeds: [0, 1]
    train: {data: online64, train_size: 600, init: runs/warm-start-64/pretrain.pt, epochs: 18,
            optim: {lr: 3.0e-4, actor_lr: 0.0}, augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
