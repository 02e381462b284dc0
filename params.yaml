# Embedded default profile: the whole `dvc repro` on a 2-core CPU in about half an hour.
# The paper's settings are in params/paper.yaml (see the README to switch).
common:
  device: auto          # auto (CUDA when available, else CPU), cpu, or cuda:N
  seed: 0
  num_threads: 2        # torch intra-op threads on CPU (0 = torch's default)
  mixed_precision: false  # autocast on CUDA only

prepare:
  source:               # SceneFlow-like synthetic source domain (with ground truth)
    n_pairs: 160
    height: 192
    width: 384
    min_disparity: 2.0
    max_disparity: 60.0
    seed: 1
  target:               # synthetic target domain with a real gap (ground truth kept for measuring)
    n_pairs: 40
    height: 192
    width: 384
    min_disparity: 4.0
    max_disparity: 48.0
    seed: 2
    grayscale: false

model:
  max_disp: 64          # paper: 256
  width: 0.25           # channel multiplier; paper: 1.0
  cascade_planes: [16, 12]
  refinement: true

area_model:
  width: 0.25           # paper: 1.0 (ResNet-34)

pretrain:
  dataset: synthetic-source
  crop: [128, 256]
  batch_size: 2
  lr: 0.001
  relu_epochs: 7        # switch training: ReLU first (paper 20) …
  mish_epochs: 5        # … then Mish (paper 15)
  refine_epochs: 1      # refinement alone, trunk frozen (paper 20)
  refine_lr: 0.0001
  loss_weights: {stage3: 0.5, stage2: 0.7, stage1: 1.0, refined: 1.0}
  checkpoint_every: 100
  num_workers: 0

area_net:
  dataset: synthetic-source
  crop: [128, 256]
  batch_size: 2
  epochs: 2             # paper 15, lr halved at 10/15, 12/15, 14/15 of the run
  lr: 0.001
  milestones: [0.6667, 0.8, 0.9333]
  delta: 1.0
  checkpoint_every: 100

# Targets to adapt to (dataset specs, see README): pooled into one unlabelled target set.
targets: [synthetic-target, middlebury-motorcycle]

# One entry per round; round k+1 predicts with round k's model.
rounds:
  r1:
    input_model: runs/area_net/model.pt
    filter: area          # area (U_area < t, paper best 0.2) or pixel (sqrt(U_pixel) < t, paper best 0.9)
    threshold: 0.4        # paper 0.2; this small CPU-trained area net is over-cautious on the target (docs/results.md)
    epochs: 6             # trunk, refinement frozen (paper 50 at lr 1e-3; 1e-3 hurt this short run)
    lr: 0.0001
    refine_epochs: 1      # refinement alone (paper 50, lr 1e-4)
    refine_lr: 0.0001
    area_epochs: 0        # re-training the area net on its own labels made round 2 worse here (docs/results.md)
    area_lr: 0.001
    crop: [128, 256]
    batch_size: 2
  r2:
    input_model: runs/rounds/r1/model.pt
    filter: area
    threshold: 0.4
    epochs: 6
    lr: 0.0001
    refine_epochs: 1
    refine_lr: 0.0001
    area_epochs: 0
    area_lr: 0.001
    crop: [128, 256]
    batch_size: 2

iterate:
  final_round: null     # null = the last round

mono:
  dataset: synthetic-target   # the pairs mono trains on (their pseudo-labels) and is scored on
  test_pairs: 10         # that dataset's last pairs, held out for the evaluation (need ground truth)
  width: 0.25
  max_depth: 10.0      # metres; the synthetic target spans about 0.8–9.6 m
  crop: [128, 256]
  batch_size: 4
  epochs: 25
  lr: 0.0005
  silog_lambda: 0.85
  compare: true         # also train on ground truth and on dense predictions (the paper's comparison)

evaluate:
  targets: [synthetic-target, middlebury-motorcycle]
  sparsification_step: 0.05
  sgbm_num_disparities: 64
  sgbm_block_size: 5
