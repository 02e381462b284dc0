# The paper's settings (UCFNet, TPAMI 2023, "Implementation Details"): max_disp 256, width 1.0,
# switch training 20 ReLU + 15 Mish epochs, refinement 20 epochs at 1e-4, area net 15 epochs at 1e-3
# halved after 10/12/14, adaptation 50 + 50 epochs, area filter at 0.2, two rounds.
# Use it with:  cp params/paper.yaml params.yaml && dvc repro   (a GPU is strongly advised).
# Point pretrain.dataset at SceneFlow and `targets` at your target data (dataset specs, see README).
common:
  device: auto          # auto (CUDA when available, else CPU), cpu, or cuda:N
  seed: 0
  num_threads: 2        # torch intra-op threads on CPU (0 = torch's default)
  mixed_precision: false  # autocast on CUDA only
  max_pixels: 16000000  # an image above this many pixels is refused from its header (ingest quarantines it)

prepare:
  source:               # SceneFlow-like synthetic source domain (with ground truth)
    n_pairs: 2000
    height: 384
    width: 768
    min_disparity: 2.0
    max_disparity: 192.0
    seed: 1
  target:               # synthetic target domain with a real gap (ground truth kept for measuring)
    n_pairs: 200
    height: 384
    width: 768
    min_disparity: 4.0
    max_disparity: 96.0
    seed: 2
    grayscale: false
  holdout:              # evaluation only, no choice is tuned on it (own textures, vignetting, JPEG)
    n_pairs: 100
    height: 384
    width: 768
    min_disparity: 3.0
    max_disparity: 120.0
    seed: 3

model:
  max_disp: 256
  width: 1.0
  cascade_planes: [16, 12]
  refinement: true
  kernels: fast         # fast = ucfnet/models/ops CPU kernels on CPU float32; reference = stock PyTorch ops
  pixel_uncertainty: final_stage  # the 1/2 stage's σ: this project's reading of the paper's √U (Eq. 7)

area_model:
  width: 1.0

pretrain:
  dataset: synthetic-source   # e.g. sceneflow:/data/SceneFlow
  scenes: fixed               # the pairs of `dataset`, as the paper trains on SceneFlow
  crop: [256, 512]
  batch_size: 16
  lr: 0.001
  relu_epochs: 20
  mish_epochs: 15
  refine_epochs: 20
  refine_lr: 0.0001
  mish_milestones: []   # the paper states no pre-training decay (its halving at epochs 10, 12, 14 of 15 is the area net's)
  loss_weights: {stage3: 0.5, stage2: 0.7, stage1: 1.0, refined: 1.0}
  checkpoint_every: 100
  num_workers: 0
  init_format: scratch  # the paper's: a seeded network (ucfnet or cfnet: start from init_checkpoint; params/cfnet.yaml)
  init_checkpoint: params/from-scratch.txt  # a DVC dep of pretrain, so a file even from scratch; read by nothing

area_net:
  dataset: synthetic-source
  crop: [256, 512]
  batch_size: 16        # global batch (paper)
  epochs: 15
  lr: 0.001
  milestones: [0.6667, 0.8, 0.9333]
  delta: 1.0
  checkpoint_every: 100

# Targets to adapt to (dataset specs, see README): pooled into one unlabelled target set; data/ingested holds the
# pairs the ingest flow accepted (none in a fresh clone), seen at the scale ?scale=auto chooses, as in params.yaml.
targets: [synthetic-target, middlebury-motorcycle, "pairs:data/ingested?scale=auto"]

# One entry per round. predict_model predicts the round's labels; init_model is where its training
# starts (the paper's iteration study fine-tunes the pre-trained model again on the new labels).
rounds:
  r1:
    predict_model: runs/area_net/model.pt
    init_model: runs/area_net/model.pt
    filter: area          # area (U_area < t, paper best 0.2) or pixel (sqrt(U_pixel) < t, paper best 0.9)
    threshold: 0.2
    density: null         # the paper's cut is its threshold (a density instead: not the paper)
    epochs: 50
    lr: 0.001
    refine_epochs: 50
    refine_lr: 0.0001
    area_epochs: 15
    area_lr: 0.001
    crop: [256, 512]
    batch_size: 16        # global batch (paper)
    batch_norm: train     # frozen: every batch norm's statistics fixed while adapting (not the paper)
    augment: paper
    trunk: all
    source_fraction: 0.0  # of each epoch: source crops with ground truth mixed in (not the paper)
    l2sp: 0.0             # weight of L2-SP toward the round's start weights (not the paper)
    ema_agreement_px: null  # DKT-Stereo's EMA teacher filter (not the paper): off
    ema_decay: 0.99
    teacher:              # filter: teacher only: a folder of a teacher's maps and the tests
      maps: data/teachers/none  # its pixels pass (docs/teacher.md); null/false = off
      lrc_px: null
      agreement_px: null
      area: false
    sampling: pair        # one crop per image an epoch (the paper's KITTI images share one size)
  r2:
    predict_model: runs/rounds/r1/model.pt
    init_model: runs/area_net/model.pt   # the pre-trained model, fine-tuned again (paper §4, iteration number)
    filter: area
    threshold: 0.2
    density: null
    epochs: 50
    lr: 0.001
    refine_epochs: 50
    refine_lr: 0.0001
    area_epochs: 15
    area_lr: 0.001
    crop: [256, 512]
    batch_size: 16        # global batch (paper)
    batch_norm: train
    augment: paper
    trunk: all
    source_fraction: 0.0
    l2sp: 0.0
    ema_agreement_px: null
    ema_decay: 0.99
    teacher:
      maps: data/teachers/none
      lrc_px: null
      agreement_px: null
      area: false
    sampling: pair

iterate:
  final_round: null     # null = the last round

mono:
  dataset: synthetic-target   # the pairs mono trains on (their pseudo-labels) and is scored on
  test_pairs: 10         # that dataset's last pairs, held out for the evaluation (need ground truth)
  width: 0.25
  max_depth: 20.0      # metres (synthetic target); 80 for KITTI
  crop: [256, 512]
  batch_size: 8
  epochs: 20
  lr: 0.0001
  silog_lambda: 0.85
  compare: true         # also train on ground truth and on dense predictions (the paper's comparison)
  transductive: true    # also on the held-out images' labels (no ground truth): the paper's "_full" rows
  filter: null          # the final round's labels, as the paper trains its monocular networks
  threshold: null

evaluate:
  targets: [synthetic-target, middlebury-motorcycle, synthetic-holdout]
  sparsification_step: 0.05
  exclude_beyond_max_disp: false  # true: score only ground truth below model.max_disp (not comparable to benchmarks)

# OpenCV SGBM with a left-right check: the classical baseline of the evaluation, and the proxy the
# sgbm / sgbm_area filters label with (not the paper's method).
inference:             # the predict and evaluate stages (ucfnet infer/evaluate: --precision)
  precision: fp32       # fp32 | bf16 (autocast; docs/inference.md)

sgbm:
  num_disparities: 192
  block_size: 5
