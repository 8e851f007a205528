# The learning study behind recipes/quick.yaml and recipes/online.yaml: does ConvSAC learn, and from what?
# Every setting is scored on the same held-out grasps (MSE with the constant predictor beside it, dense ground
# truth with a constant map's; the 32x32 rows on 32x32 grasps) and in closed loop on the same 200 held-out online
# attempts (beside the heuristic and random policies). Its time on 2 cores is in docs/learning.md (the shared warm start is made first when missing):
#   sslbench study recipes/learning.yaml --runs-dir runs/learning --out reports/learning --workers 2
description: "Learning study: known-answer checks, the warm start (its seeds, without augmentation, narrower, at 32x32), sparse training from scratch, fine-tuning both heads or the critic alone at 60-3000 grasps, its training steps and learning rate, the collection policy's success rate, 32 vs 64"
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
datasets:
  online64:                     # like recipes/quick.yaml's data, another scene seed
    path: datasets/learning64
    collect: {attempts: 1200, scene_set: online, objects: "10-12", policy: "model:runs/warm-start-64/pretrain.pt",
              epsilon: 0.1, resolution: 64, seed: 7, workers: 2, ground_truth: true}
    split: {train: 1000, eval: 140, negatives: 4}   # split by episode: 1200 leaves room for whole episodes
  online64-large:               # the same collection at another scene seed, big enough for 3000 training grasps
    path: datasets/learning64-large   # (its eval split is the runs' per-epoch check; rows are scored on online64's)
    collect: {attempts: 3400, scene_set: online, objects: "10-12", policy: "model:runs/warm-start-64/pretrain.pt",
              epsilon: 0.1, resolution: 64, seed: 17, workers: 2, ground_truth: true}
    split: {train: 3000, eval: 140, negatives: 4}
  online64-weak:                # the warm start with half its grasps at random object pixels: a weaker collector (47%)
    path: datasets/learning64-weak
    collect: {attempts: 860, scene_set: online, objects: "10-12", policy: "model:runs/warm-start-64/pretrain.pt",
              epsilon: 0.5, resolution: 64, seed: 27, workers: 2, ground_truth: true}
    split: {train: 600, eval: 140, negatives: 4}
  online64-heuristic:           # the heuristic policy (heightmap normals), the strongest collector here
    path: datasets/learning64-heuristic
    collect: {attempts: 860, scene_set: online, objects: "10-12", policy: heuristic,
              epsilon: 0.05, resolution: 64, seed: 37, workers: 2, ground_truth: true}
    split: {train: 600, eval: 140, negatives: 4}
  offline64:                    # the warm start's own pretraining data (made with it)
    path: runs/warm-start-64/offline
  offline32:                    # the warm start's pretraining data at 32x32 (same scenes and policy)
    path: datasets/learning32-offline
    collect: {attempts: 600, scene_set: offline, objects: "4", policy: heuristic, resolution: 32, seed: 1000,
              workers: 2}
  online32:                     # the 32x32 rows' eval data (the heuristic's grasps: the 32x32 warm start is a setting)
    path: datasets/learning32
    collect: {attempts: 400, scene_set: online, objects: "10-12", policy: heuristic,
              epsilon: 0.1, resolution: 32, seed: 7, workers: 2, ground_truth: true}
    split: {train: 200, eval: 140, negatives: 4}
  online32-train:               # online64's collection at 32x32: by the 32x32 warm start at epsilon 0.1
    path: datasets/learning32-train
    collect: {attempts: 860, scene_set: online, objects: "10-12", policy: "model:@warm-start-32",
              epsilon: 0.1, resolution: 32, seed: 47, workers: 2, ground_truth: true}
    split: {train: 600, eval: 140, negatives: 4}
  synthetic:                    # boxes whose reward is a known function of the state (sslbench.dataset.synthetic)
    path: datasets/learning-synthetic
    synthetic: {episodes: 600, attempts: 5, resolution: 32, seed: 0}
    split: {train: 2500, eval: 500, negatives: 4}
evaluation:
  data: online64
  sim: {attempts: 200}
settings:
  # known answers: can each stage learn a map that is a known function of the state? (600 synthetic scenes)
  - name: known-answer-dense
    note: "dense pretraining on synthetic ground truth: error away from the label's edges near zero"
    evaluation: {data: synthetic}
    pretrain: {data: synthetic, split: train, epochs: 12, threads: 1,
               network: {widths: [16, 32], embed_dim: 16, head_hidden: 16, state_skip: true},
               optim: {lr: 1.0e-3}, loss: {cone_deg: 20.0}}   # the synthetic cup's seal angle
  - name: known-answer-sparse-n500
    note: "sparse ON from scratch on 500 synthetic grasps, 5,000 steps"
    evaluation: {data: synthetic}
    train: {data: synthetic, train_size: 500, epochs: 40, network: {widths: [8, 16], embed_dim: 16, head_hidden: 16},
            optim: {lr: 1.0e-3}, augment: {weak_shift_px: 1.0, strong_shift_px: 3.0}}
  - name: known-answer-sparse-n2500
    note: "sparse ON from scratch on 2,500 synthetic grasps, 5,000 steps: more data, not more steps"
    evaluation: {data: synthetic}
    train: {data: synthetic, train_size: 2500, epochs: 8, network: {widths: [8, 16], embed_dim: 16, head_hidden: 16},
            optim: {lr: 1.0e-3}, augment: {weak_shift_px: 1.0, strong_shift_px: 3.0}}
  # the warm start; its pretraining at other seeds, without its augmentation, and at half the width
  - name: warm-start
    note: "the shared warm start (dense ground-truth pretraining on offline scenes), as it is"
    checkpoint: runs/warm-start-64/pretrain.pt
  - name: warm-start-other-seeds
    note: "the warm start's pretraining at seeds 1 and 2 (the shared one is seed 0): its spread"
    seeds: [1, 2]
    pretrain: {data: offline64, epochs: 20, threads: 1,
               network: {widths: [16, 32, 64], embed_dim: 32, head_hidden: 32, state_skip: true},
               optim: {lr: 1.0e-3}, augment: {dihedral: true, colour: true}}
  - name: warm-start-unaugmented
    note: "the warm start's pretraining without flips or colour permutation (the earlier warm start), 3 seeds"
    seeds: [0, 1, 2]
    pretrain: {data: offline64, epochs: 20, threads: 1,
               network: {widths: [16, 32, 64], embed_dim: 32, head_hidden: 32, state_skip: true},
               optim: {lr: 1.0e-3}, augment: {dihedral: false, colour: false}}
  - name: warm-start-narrow
    note: "the warm start's pretraining at half the width (widths 8/16/32, embedding and heads 16)"
    pretrain: {data: offline64, epochs: 20, threads: 1,
               network: {widths: [8, 16, 32], embed_dim: 16, head_hidden: 16, state_skip: true},
               optim: {lr: 1.0e-3}, augment: {dihedral: true, colour: true}}
  # sparse rewards on online grasps the warm start collected
  - name: on-scratch-n600
    note: "sparse ON from scratch, 600 grasps, 20 epochs at lr 1e-3 (the warm start's network)"
    seeds: [0]
    train: {data: online64, train_size: 600, epochs: 20,
            network: {widths: [16, 32, 64], embed_dim: 32, head_hidden: 32, state_skip: true},
            optim: {lr: 1.0e-3}, augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  - name: on-warm-n600-both-heads
    note: "fine-tuned from the warm start, actor and critic at lr 3e-4, 6 epochs"
    seeds: [0, 1]
    train: {data: online64, train_size: 600, init: runs/warm-start-64/pretrain.pt, epochs: 6, optim: {lr: 3.0e-4},
            augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  # the critic alone (recipes/quick.yaml's setting) at four train sizes, 6 epochs each
  - name: on-warm-critic-n60
    note: "fine-tuned from the warm start, critic at lr 3e-4, the actor kept; 60 grasps"
    seeds: [0, 1]
    train: {data: online64, train_size: 60, init: runs/warm-start-64/pretrain.pt, epochs: 6,
            optim: {lr: 3.0e-4, actor_lr: 0.0}, augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  - name: on-warm-critic-n240
    note: "as n60, 240 grasps"
    seeds: [0, 1]
    train: {data: online64, train_size: 240, init: runs/warm-start-64/pretrain.pt, epochs: 6,
            optim: {lr: 3.0e-4, actor_lr: 0.0}, augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  - name: on-warm-critic-n600
    note: "as n60, 600 grasps"
    seeds: [0, 1]
    train: {data: online64, train_size: 600, init: runs/warm-start-64/pretrain.pt, epochs: 6,
            optim: {lr: 3.0e-4, actor_lr: 0.0}, augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  # training steps at 600 grasps: a third and three times n600's 6 epochs (300 / 900 / 2,700 steps at batch 4)
  - name: on-warm-critic-n600-epochs2
    note: "as n600, 2 epochs"
    seeds: [0, 1]
    train: {data: online64, train_size: 600, init: runs/warm-start-64/pretrain.pt, epochs: 2,
            optim: {lr: 3.0e-4, actor_lr: 0.0}, augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  - name: on-warm-critic-n600-epochs18
    note: "as n600, 18 epochs"
    seeds: [0, 1]
    train: {data: online64, train_size: 600, init: runs/warm-start-64/pretrain.pt, epochs: 18,
            optim: {lr: 3.0e-4, actor_lr: 0.0}, augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  - name: on-warm-critic-n1000
    note: "as n60, 1000 grasps"
    seeds: [0, 1]
    train: {data: online64, train_size: 1000, init: runs/warm-start-64/pretrain.pt, epochs: 6,
            optim: {lr: 3.0e-4, actor_lr: 0.0}, augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  - name: on-warm-critic-n3000
    note: "as n60, 3000 grasps (online64-large: the same collection at another scene seed)"
    seeds: [0, 1]
    train: {data: online64-large, train_size: 3000, init: runs/warm-start-64/pretrain.pt, epochs: 6,
            optim: {lr: 3.0e-4, actor_lr: 0.0}, augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  # the critic's learning rate (3e-4 above) at 600 grasps
  - name: on-warm-critic-n600-lr1e-4
    note: "as n600, critic lr 1e-4 (the online recipe's)"
    seeds: [0, 1]
    train: {data: online64, train_size: 600, init: runs/warm-start-64/pretrain.pt, epochs: 6,
            optim: {lr: 1.0e-4, actor_lr: 0.0}, augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  - name: on-warm-critic-n600-lr1e-3
    note: "as n600, critic lr 1e-3"
    seeds: [0, 1]
    train: {data: online64, train_size: 600, init: runs/warm-start-64/pretrain.pt, epochs: 6,
            optim: {lr: 1.0e-3, actor_lr: 0.0}, augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  # the collection policy's success rate: 600 grasps from a weaker and a stronger collector
  - name: on-warm-critic-n600-weak-data
    note: "as n600, grasps collected by the warm start at epsilon 0.5 (online64-weak)"
    seeds: [0, 1]
    train: {data: online64-weak, train_size: 600, init: runs/warm-start-64/pretrain.pt, epochs: 6,
            optim: {lr: 3.0e-4, actor_lr: 0.0}, augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  - name: on-warm-critic-n600-heuristic-data
    note: "as n600, grasps collected by the heuristic at epsilon 0.05 (online64-heuristic)"
    seeds: [0, 1]
    train: {data: online64-heuristic, train_size: 600, init: runs/warm-start-64/pretrain.pt, epochs: 6,
            optim: {lr: 3.0e-4, actor_lr: 0.0}, augment: {weak_shift_px: 5.0, strong_shift_px: 15.0}}
  # resolution: the warm start and the critic fine-tuning at 32x32, scored at 32x32 (online32, the same bins)
  - name: warm-start-32
    note: "the warm start's pretraining on 32x32 offline scenes, 3 seeds (compare warm-start + other seeds)"
    seeds: [0, 1, 2]
    evaluation: {data: online32, sim: {attempts: 200}}
    pretrain: {data: offline32, epochs: 20, threads: 1,
               network: {widths: [16, 32, 64], embed_dim: 32, head_hidden: 32, state_skip: true},
               optim: {lr: 1.0e-3}, augment: {dihedral: true, colour: true}}
  - name: on-warm32-critic-n600
    note: "as n600 at 32x32: from warm-start-32 on online32-train (shifts halved: 2.5 / 7.5 px)"
    seeds: [0, 1]
    evaluation: {data: online32, sim: {attempts: 200}}
    train: {data: online32-train, train_size: 600, init: warm-start-32, epochs: 6,
            optim: {lr: 3.0e-4, actor_lr: 0.0}, augment: {weak_shift_px: 2.5, strong_shift_px: 7.5}}
