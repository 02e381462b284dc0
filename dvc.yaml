# The UCFNet pipeline. Every stage is a thin script in stages/ over the ucfnet package;
# every dep, param, out, metric and plot is named here. Rounds come from params.yaml `rounds`.
stages:
  prepare:
    desc: Generate the synthetic source and target domains and write the real Middlebury pair.
    cmd: python -m stages.prepare
    deps:
      - stages/prepare.py
      - ucfnet/data
    params:
      - prepare
    outs:
      - data/synthetic:
          persist: true
      - data/middlebury-motorcycle:
          persist: true

  manifests:
    desc: Resolve every dataset spec in params into a Parquet manifest.
    cmd: python -m stages.manifests
    deps:
      - stages/manifests.py
      - ucfnet/data
      - data/synthetic
      - data/middlebury-motorcycle
      - data/ingested            # pairs the Prefect ingest flow accepted (add pairs:data/ingested to targets)
    params:
      - pretrain.dataset
      - area_net.dataset
      - targets
      - evaluate.targets
      - prepare.target_test_pairs
    outs:
      - data/manifests:
          persist: true

  pretrain:
    desc: Train UCFNet on the source domain (switch training ReLU → Mish), then the refinement alone.
    cmd: python -m stages.pretrain
    deps:
      - stages/pretrain.py
      - ucfnet/models
      - ucfnet/losses
      - ucfnet/training
      - ucfnet/data
      - data/manifests
      - data/synthetic
    params:
      - common
      - model
      - pretrain
    outs:
      - runs/pretrain/model.pt:
          persist: true
      - runs/pretrain/live:
          cache: false
    metrics:
      - metrics/pretrain.json:
          cache: false

  area_net:
    desc: Train the area-level uncertainty network with the stereo network frozen.
    cmd: python -m stages.area_net
    deps:
      - stages/area_net.py
      - ucfnet/models
      - ucfnet/losses
      - ucfnet/training
      - ucfnet/data
      - data/manifests
      - data/synthetic
      - runs/pretrain/model.pt
    params:
      - common
      - area_model
      - area_net
    outs:
      - runs/area_net/model.pt:
          persist: true
      - runs/area_net/live:
          cache: false
    metrics:
      - metrics/area_net.json:
          cache: false

  predict:
    foreach: ${rounds}
    do:
      desc: Dense disparity, pixel- and area-level uncertainty for every target pair.
      cmd: python -m stages.predict --round ${key}
      deps:
        - stages/predict.py
        - ucfnet/inference.py
        - ucfnet/models
        - ucfnet/data
        - data/manifests
        - data/synthetic
        - data/middlebury-motorcycle
        - ${item.input_model}
      params:
        - common.device
        - common.num_threads
        - rounds.${key}.input_model
      outs:
        - runs/rounds/${key}/predictions:
            persist: true
      metrics:
        - metrics/rounds/${key}/predict.json:
            cache: false

  filter:
    foreach: ${rounds}
    do:
      desc: Keep the pixels the network is sure of; write pseudo-labels and their Parquet metadata.
      cmd: python -m stages.filter --round ${key}
      deps:
        - stages/filter.py
        - ucfnet/labels.py
        - ucfnet/data
        - data/manifests
        - runs/rounds/${key}/predictions
      params:
        - rounds.${key}.filter
        - rounds.${key}.threshold
      outs:
        - runs/rounds/${key}/labels:
            persist: true
      metrics:
        - metrics/rounds/${key}/labels.json:
            cache: false

  adapt:
    foreach: ${rounds}
    do:
      desc: Fine-tune trunk, then refinement, then the area net on the round's pseudo-labels.
      cmd: python -m stages.adapt --round ${key}
      deps:
        - stages/adapt.py
        - ucfnet/models
        - ucfnet/losses
        - ucfnet/training
        - ucfnet/data
        - data/manifests
        - data/synthetic
        - data/middlebury-motorcycle
        - runs/rounds/${key}/labels
        - ${item.input_model}
      params:
        - common
        - rounds.${key}.epochs
        - rounds.${key}.lr
        - rounds.${key}.refine_epochs
        - rounds.${key}.refine_lr
        - rounds.${key}.area_epochs
        - rounds.${key}.area_lr
        - rounds.${key}.crop
        - rounds.${key}.batch_size
        - area_net.delta
        - pretrain.loss_weights
      outs:
        - runs/rounds/${key}/model.pt:
            persist: true
        - runs/rounds/${key}/live:
            cache: false
      metrics:
        - metrics/rounds/${key}/adapt.json:
            cache: false

  iterate:
    desc: The round ledger (every round's label metadata and metrics) and the final model.
    cmd: python -m stages.iterate
    deps:
      - stages/iterate.py
      - ucfnet/ledger.py
      - runs/rounds
      - metrics/rounds
    params:
      - iterate
    outs:
      - runs/iterate:
          persist: true
    metrics:
      - metrics/iterate.json:
          cache: false

  mono_train:
    desc: Train a monocular depth network on the final round's pseudo-labels alone.
    cmd: python -m stages.mono_train
    deps:
      - stages/mono_train.py
      - ucfnet/models
      - ucfnet/losses
      - ucfnet/training
      - ucfnet/depth.py
      - ucfnet/data
      - data/manifests
      - data/synthetic
      - runs/iterate
    params:
      - common
      - mono
    outs:
      - runs/mono:
          persist: true
    metrics:
      - metrics/mono.json:
          cache: false

  evaluate:
    desc: Every metric against ground truth, the paper's tables and figures, and the report.
    cmd: python -m stages.evaluate
    deps:
      - stages/evaluate.py
      - ucfnet/evaluation.py
      - ucfnet/report.py
      - ucfnet/figures.py
      - ucfnet/sparsification.py
      - ucfnet/baselines.py
      - data/manifests
      - data/synthetic
      - data/middlebury-motorcycle
      - runs/pretrain/model.pt
      - runs/area_net/model.pt
      - runs/iterate
      - runs/mono
    params:
      - common.device
      - common.num_threads
      - evaluate
    outs:
      - runs/evaluate:
          persist: true
      - docs/report:
          cache: false
    metrics:
      - metrics/evaluate.json:
          cache: false
    plots:
      - plots:
          cache: false

plots:
  - Sparsification, synthetic target (D1 % of the pixels kept):
      x: fraction_removed
      y:
        plots/sparsification_synthetic-target.csv: [u_pixel, u_area, lrc, sgbm_lrc, oracle]
  - Sparsification, Middlebury motorcycle (D1 % of the pixels kept):
      x: fraction_removed
      y:
        plots/sparsification_middlebury-motorcycle.csv: [u_pixel, u_area, lrc, sgbm_lrc, oracle]
  - Target D1 per round:
      x: round_index
      y:
        plots/rounds.csv: [synthetic-target, middlebury-motorcycle]
  - Training loss (pretrain):
      x: step
      y:
        runs/pretrain/live/plots/metrics/loss.tsv: loss
  - Training loss (area net):
      x: step
      y:
        runs/area_net/live/plots/metrics/loss.tsv: loss
  - Training loss (adaptation):
      x: step
      y:
        runs/rounds/r1/live/plots/metrics/loss.tsv: loss
        runs/rounds/r2/live/plots/metrics/loss.tsv: loss
