# The learning study behind recipes/quick.yaml and recipes/online.yaml: does ConvSAC learn, and from what?
# Every setting is scored on the same held-out grasps (MSE with the constant predictor beside it, dense ground
# truth with a constant map's) and in closed loop on the same 200 held-out online attempts (beside the heuristic
# and random policies). ~10 min on 2 cores after the shared warm start (made first when missing):
#   sslbench study recipes/learning.yaml --runs-dir runs/learning --out reports/learning --workers 2
description: "Learning study: warm start, sparse training from scratch, fine-tuning both heads or the critic alone (64x64)"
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
datasets:
  online64:                     # like recipes/quick.yaml's data, another scene seed
    path: datasets/learning64
    collect: {attempts: 780, scene_set: online, objects: "10-12", policy: "model:runs/warm-start-64/pretrain.pt",
              epsilon: 0.1, resolution: 64, seed: 7, workers: 2, ground_truth: true}
    split: {train: 600, eval: 140, negatives: 4}
  synthetic:                    # boxes whose reward is a known function of the state (sslbench.dataset.synthetic)
    path: datasets/learning-synthetic
    synthetic: {episodes: 60, attempts: 10, resolution: 32, seed: 0}
    split: {train: 500, eval: 100, negatives: 4}
evaluation:
  data: online64
  sim: {attempts: 200}
settings:
  - name: known-answer
    note: "sparse ON from scratch on synthetic data with a known answer: the training loop can learn"
    evaluation: {data: synthetic}
    train: {data: synthetic, epochs: 20, network: {widths: [8, 16], embed_dim: 16, head_hidden: 16},
            optim: {lr: 1.0e-3}, augment: {weak_shift_px: 1.0, strong_shift_px: 3.0}}
  - name: warm-start
    note: "the shared warm start (dense ground-truth pretraining on offline scenes), as it is"
    checkpoint: runs/warm-start-64/pretrain.pt
  - name: on-scratch-n600
    note: "sparse ON from scratch, 600 grasps, 20 epochs at lr 1e-3 (the warm start's network)"
    seeds: [0]
    train: {data: online64, epochs: 20,
            network: {widths: [16, 32, 64], embed_dim: 32, head_hidden: 32, state_skip: true},
            optim: {lr: 1.0e-3}, augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  - name: on-warm-n600-both-heads
    note: "fine-tuned from the warm start, actor and critic at lr 3e-4, 6 epochs"
    seeds: [0, 1]
    train: {data: online64, init: runs/warm-start-64/pretrain.pt, epochs: 6, optim: {lr: 3.0e-4},
            augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  - name: on-warm-n600-critic
    note: "fine-tuned from the warm start, critic at lr 3e-4, the actor kept (recipes/quick.yaml's setting)"
    seeds: [0, 1]
    train: {data: online64, init: runs/warm-start-64/pretrain.pt, epochs: 6, optim: {lr: 3.0e-4, actor_lr: 0.0},
            augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
