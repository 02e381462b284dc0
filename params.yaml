# Embedded default profile: from the shipped pre-trained weights (weights/README.md: the campaign's release at
# step 7,132), the whole `dvc repro` of a fresh clone took 23 min 42 s on a 2-core AMD EPYC at two threads, the
# campaign paused (2026-12-24, experiment rem-s0; docs/results.md).
# The paper's settings are in params/paper.yaml (see the README to switch).
common:
  device: auto          # auto (CUDA when available, else CPU), cpu, or cuda:N
  seed: 0
  num_threads: 2        # torch intra-op threads on CPU (0 = torch's default); untracked by DVC: speed, not method,
                        # though it changes float rounding (a run reproduces at its own count); 1 beside other work
  mixed_precision: false  # autocast on CUDA only
  max_pixels: 16000000  # an image above this many pixels is refused from its header (ingest quarantines it)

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
  holdout:              # evaluation only, no choice is tuned on it (own textures, vignetting, JPEG)
    n_pairs: 20
    height: 192
    width: 384
    min_disparity: 3.0
    max_disparity: 56.0
    seed: 3

model:
  max_disp: 64          # paper: 256
  width: 0.25           # channel multiplier; paper: 1.0
  cascade_planes: [16, 12]
  refinement: true
  kernels: fast         # fast = ucfnet/models/ops CPU kernels on CPU float32; reference = stock PyTorch ops
  pixel_uncertainty: cascade  # the σ the filters and the area net use: the three stages' summed (not the
                              # paper's; its AUC below LRC's on 3 targets x 3 seeds, docs/results.md); paper:
                              # final_stage

area_model:
  width: 0.25           # paper: 1.0 (ResNet-34)

pretrain:
  dataset: synthetic-source
  scenes: fixed         # prepare.source's cached pairs, as the paper's fixed SceneFlow
  crop: [128, 256]
  batch_size: 2
  lr: 0.001
  relu_epochs: 0        # switch training: ReLU first (paper 20) …
  mish_epochs: 0        # … then Mish (paper 15); 0 + 0 + 0: the shipped weights below are the pre-trained
  refine_epochs: 0      # refinement alone, trunk frozen (paper 20); model as they are (weights/README.md
                        # has the from-scratch command: 2 + 1 + 1 epochs of 1,500 source pairs)
  refine_lr: 0.0001
  mish_milestones: []  # fractions of the Mish phase after which lr halves (not in the paper: docs/training.md)
  loss_weights: {stage3: 0.5, stage2: 0.7, stage1: 1.0, refined: 1.0}
  checkpoint_every: 100
  num_workers: 0
  init_checkpoint: weights/ucfnet-campaign-step30000-w0.25.pt  # where pre-training starts: the shipped weights (a DVC
                        # dep of pretrain, templated in dvc.yaml: a DVC profile names a file). Unset here,
                        # pretrain.init_format is ucfnet; cfnet (CFNet's own checkpoint, converted in this
                        # stage): params/cfnet.yaml; scratch (a seeded network): params/paper.yaml

area_net:
  dataset: synthetic-source
  crop: [128, 256]
  batch_size: 2
  epochs: 6             # paper 15, lr halved at 10/15, 12/15, 14/15 of the run; 6 against 2 lowered U_area's
                        # AUC in every seed on all three targets (docs/results.md)
  lr: 0.001
  milestones: [0.6667, 0.8, 0.9333]
  delta: 1.0
  checkpoint_every: 100

# Targets to adapt to (dataset specs, see README): pooled into one unlabelled target set. data/ingested holds the
# pairs the ingest flow accepted (none in a fresh clone: a target with no pairs); scale=auto sees them at the
# largest scale at which their measured disparity range fits model.max_disp (docs/own-camera.md).
targets: [synthetic-target, middlebury-motorcycle, "pairs:data/ingested?scale=auto"]

# One entry per round. predict_model predicts the round's labels; init_model is where its training
# starts (the paper's iteration study fine-tunes the pre-trained model again on the new labels).
rounds:
  r1:
    predict_model: runs/area_net/model.pt
    init_model: runs/area_net/model.pt
    filter: sgbm_area     # the network's disparity where U_area < t, or where SGBM passes its left-right
    threshold: 0.2        # check and agrees with the network within 1 px: UCFNet's area uncertainty with the
                          # classical proxy (paper: area alone, U_area < 0.2 — params/paper.yaml; the SGBM-only
                          # rounds side by side: docs/results.md)
    density: null         # pixel/area only: the threshold that labels this share of the pixels instead of t
                          # (label sources side by side at equal density; not the paper)
    epochs: 7             # trunk, refinement frozen (paper 50 at lr 1e-3); 7 with the source crops below is
                          # the steps of 14 without them
    lr: 0.0001            # paper 1e-3; from the campaign's release 5e-4 made every target but the motorcycle
                          # worse (docs/results.md, 2026-12-24)
    refine_epochs: 1      # refinement alone (paper 50, lr 1e-4)
    refine_lr: 0.0001
    area_epochs: 0        # re-training the area net on its own labels made round 2 worse here (docs/results.md)
    area_lr: 0.001
    crop: [128, 256]
    batch_size: 2
    batch_norm: frozen    # every batch norm's statistics kept while adapting (paper: train; not the paper's)
    augment: paper        # strong: the campaign's augmentation of the student's view (not the paper)
    trunk: all            # the part of the trunk that adapts: all (the paper), features (the 2-D
                          # extractor alone) or volumes (all after it); the rest stays the start's
    source_fraction: 0.5  # of each epoch: source crops with ground truth mixed in (not the paper; both against
                          # forgetting, docs/training.md)
    l2sp: 0.0             # weight of L2-SP toward the round's start weights (not the paper)
    ema_agreement_px: null  # DKT-Stereo's EMA teacher: labels it disagrees with by more px are dropped
    ema_decay: 0.99       # (not the paper; null = off, docs/training.md)
    teacher:              # filter: teacher only: a folder of a teacher's maps and the tests
      maps: data/teachers/none  # its pixels pass (docs/teacher.md); null/false = off
      lrc_px: null
      agreement_px: null
      area: false
    sampling: dataset     # each target dataset half the crops (the motorcycle 20 of 41, not 4 by pixel
                          # count); paper: one crop per image, its KITTI images share one size
  r2:
    predict_model: runs/rounds/r1/model.pt
    init_model: runs/rounds/r1/model.pt  # round 1's model trained on; measured better here than the paper's
                                         # reading (the pre-trained model again, params/paper.yaml): docs/results.md
    filter: sgbm_area     # as round 1, now from round 1's model: its own U_area and its agreement with SGBM
    threshold: 0.2        # choose the labels, so they differ from round 1's and come from the better model
    density: null
    epochs: 6             # with the source crops: the steps of 12 without them
    lr: 0.0001            # a gentle second pass from round 1's model (5e-4 undid round 1's gain here:
                          # docs/results.md)
    refine_epochs: 1
    refine_lr: 0.0001
    area_epochs: 0
    area_lr: 0.001
    crop: [128, 256]
    batch_size: 2
    batch_norm: frozen
    augment: paper
    trunk: all
    source_fraction: 0.5
    l2sp: 0.0
    ema_agreement_px: null
    ema_decay: 0.99
    teacher:
      maps: data/teachers/none
      lrc_px: null
      agreement_px: null
      area: false
    sampling: dataset     # each target dataset half the crops (the motorcycle 20 of 41, not 4 by pixel
                          # count); paper: one crop per image, its KITTI images share one size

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
  transductive: true    # also on the held-out images' labels (no ground truth): the paper's "_full" rows
  filter: null          # the labels' filter and threshold; null = the final round's (today sgbm_area, 0.2; when the
  threshold: null       # final round was sgbm 1 px, sgbm_area 0.2 did no better: AbsRel 0.53 vs dense 0.49, docs/results.md)

evaluate:
  targets: [synthetic-target, middlebury-motorcycle, synthetic-holdout]
  sparsification_step: 0.05
  exclude_beyond_max_disp: false  # true: score only ground truth below model.max_disp (not comparable to benchmarks)

# OpenCV SGBM with a left-right check: the classical baseline of the evaluation, and the proxy the
# sgbm / sgbm_area filters label with (not the paper's method).
inference:             # the predict and evaluate stages (ucfnet infer/evaluate: --precision)
  precision: fp32       # fp32 | bf16 (autocast; docs/inference.md)

sgbm:
  num_disparities: 64
  block_size: 5
