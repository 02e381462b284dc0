# The UCFNet pipeline. Every stage is a thin script in stages/ over the ucfnet package;
# every dep, param, out, metric and plot is named here. Rounds come from params.yaml `rounds`.
stages:
  validate:
    desc: Check the whole params.yaml before any stage runs (a typo anywhere fails here, deleting nothing).
    cmd: python -m stages.validate
    deps:
      - stages/__init__.py
      - stages/validate.py
      - ucfnet/__init__.py
      - ucfnet/config.py
      - ucfnet/cpu_isa.py
      - ucfnet/errors.py
      - ucfnet/io/__init__.py
      - ucfnet/io/atomic.py
      - ucfnet/io/jsonio.py
      - ucfnet/io/pixel_limit.py
      - ucfnet/models/__init__.py
      - ucfnet/models/ops/__init__.py
      - ucfnet/models/ops/switch.py
      - ucfnet/runtime/__init__.py
      - ucfnet/runtime/allocator.py
      - ucfnet/runtime/devices.py
      - ucfnet/runtime/lifetime.py
      - ucfnet/runtime/paths.py
      - ucfnet/runtime/precision.py
      - ucfnet/runtime/seeding.py
      - ucfnet/runtime/stage.py
      - ucfnet/spec_options.py
    params:
      - params.yaml:              # every key: any edit re-runs the check
    outs:
      - runs/validate/params.json: # the same for every valid params.yaml, so a valid edit re-runs only
          persist: true           # the stages whose own params changed; persist: a failed check keeps it

  prepare:
    desc: Generate the synthetic source and target domains and write the real Middlebury pair.
    cmd: python -m stages.prepare
    deps:
      - runs/validate/params.json # every stage is downstream of validate, through prepare
      - stages/__init__.py
      - stages/prepare.py
      - ucfnet/__init__.py
      - ucfnet/config.py
      - ucfnet/cpu_isa.py
      - ucfnet/data/__init__.py
      - ucfnet/data/formats.py
      - ucfnet/data/manifest.py
      - ucfnet/data/motorcycle.py
      - ucfnet/data/pairs.py
      - ucfnet/data/prepare.py
      - ucfnet/data/rescale.py
      - ucfnet/data/specs.py
      - ucfnet/data/synthetic.py
      - ucfnet/data/textures.py
      - ucfnet/errors.py
      - ucfnet/io/__init__.py
      - ucfnet/io/atomic.py
      - ucfnet/io/pixel_limit.py
      - ucfnet/io/tables.py
      - ucfnet/models/__init__.py
      - ucfnet/models/ops/__init__.py
      - ucfnet/models/ops/switch.py
      - ucfnet/runtime/__init__.py
      - ucfnet/runtime/allocator.py
      - ucfnet/runtime/devices.py
      - ucfnet/runtime/lifetime.py
      - ucfnet/runtime/paths.py
      - ucfnet/runtime/precision.py
      - ucfnet/runtime/seeding.py
      - ucfnet/runtime/stage.py
      - ucfnet/spec_options.py
    params:
      - prepare
    outs:
      - data/synthetic:
          persist: true
      - data/middlebury-motorcycle:
          persist: true

  source_manifests:
    desc: Resolve the source-domain dataset specs (pretraining, area net) into Parquet manifests.
    cmd: python -m stages.manifests --group source
    deps:
      - stages/__init__.py
      - stages/manifests.py
      - ucfnet/__init__.py
      - ucfnet/config.py
      - ucfnet/cpu_isa.py
      - ucfnet/data/__init__.py
      - ucfnet/data/classical_stereo.py
      - ucfnet/data/formats.py
      - ucfnet/data/manifest.py
      - ucfnet/data/motorcycle.py
      - ucfnet/data/pairs.py
      - ucfnet/data/prepare.py
      - ucfnet/data/rectification.py
      - ucfnet/data/rescale.py
      - ucfnet/data/specs.py
      - ucfnet/data/synthetic.py
      - ucfnet/data/target_checks.py
      - ucfnet/data/textures.py
      - ucfnet/errors.py
      - ucfnet/io/__init__.py
      - ucfnet/io/atomic.py
      - ucfnet/io/pixel_limit.py
      - ucfnet/io/tables.py
      - ucfnet/models/__init__.py
      - ucfnet/models/ops/__init__.py
      - ucfnet/models/ops/switch.py
      - ucfnet/runtime/__init__.py
      - ucfnet/runtime/allocator.py
      - ucfnet/runtime/devices.py
      - ucfnet/runtime/lifetime.py
      - ucfnet/runtime/paths.py
      - ucfnet/runtime/precision.py
      - ucfnet/runtime/seeding.py
      - ucfnet/runtime/stage.py
      - ucfnet/spec_options.py
      - data/synthetic
    params:
      - pretrain.dataset
      - area_net.dataset
      - common.max_pixels
    outs:
      - data/manifests/source:
          persist: true

  target_manifests:
    desc: Resolve the target, evaluation and mono dataset specs into Parquet manifests.
    cmd: python -m stages.manifests --group targets
    deps:
      - stages/__init__.py
      - stages/manifests.py
      - ucfnet/__init__.py
      - ucfnet/config.py
      - ucfnet/cpu_isa.py
      - ucfnet/data/__init__.py
      - ucfnet/data/classical_stereo.py
      - ucfnet/data/formats.py
      - ucfnet/data/manifest.py
      - ucfnet/data/motorcycle.py
      - ucfnet/data/pairs.py
      - ucfnet/data/prepare.py
      - ucfnet/data/rectification.py
      - ucfnet/data/rescale.py
      - ucfnet/data/specs.py
      - ucfnet/data/synthetic.py
      - ucfnet/data/target_checks.py
      - ucfnet/data/textures.py
      - ucfnet/errors.py
      - ucfnet/io/__init__.py
      - ucfnet/io/atomic.py
      - ucfnet/io/pixel_limit.py
      - ucfnet/io/tables.py
      - ucfnet/models/__init__.py
      - ucfnet/models/ops/__init__.py
      - ucfnet/models/ops/switch.py
      - ucfnet/runtime/__init__.py
      - ucfnet/runtime/allocator.py
      - ucfnet/runtime/devices.py
      - ucfnet/runtime/lifetime.py
      - ucfnet/runtime/paths.py
      - ucfnet/runtime/precision.py
      - ucfnet/runtime/seeding.py
      - ucfnet/runtime/stage.py
      - ucfnet/spec_options.py
      - data/synthetic
      - data/middlebury-motorcycle
      - data/ingested            # pairs the Prefect ingest flow accepted (a default target, pairs:data/ingested?scale=auto)
    params:
      - targets
      - evaluate.targets
      - mono.dataset
      - mono.test_pairs
      - common.max_pixels
      - model.max_disp           # what a target's ?scale=auto is chosen for
    outs:
      - data/manifests/targets:
          persist: true

  pretrain:
    desc: Train UCFNet on the source domain (switch training ReLU → Mish), then the refinement alone.
    cmd: python -m stages.pretrain
    deps:
      - stages/__init__.py
      - stages/pretrain.py
      - ucfnet/__init__.py
      - ucfnet/config.py
      - ucfnet/cpu_isa.py
      - ucfnet/data/__init__.py
      - ucfnet/data/augment.py
      - ucfnet/data/campaign_augment.py
      - ucfnet/data/formats.py
      - ucfnet/data/generated.py
      - ucfnet/data/manifest.py
      - ucfnet/data/mixing.py
      - ucfnet/data/pairs.py
      - ucfnet/data/rescale.py
      - ucfnet/data/sampling.py
      - ucfnet/data/specs.py
      - ucfnet/data/synthetic.py
      - ucfnet/data/textures.py
      - ucfnet/data/torch_datasets.py
      - ucfnet/errors.py
      - ucfnet/interop/__init__.py
      - ucfnet/interop/cfnet.py
      - ucfnet/interop/cfnet_layout.py
      - ucfnet/io/__init__.py
      - ucfnet/io/atomic.py
      - ucfnet/io/checkpoints.py
      - ucfnet/io/checksums.py
      - ucfnet/io/jsonio.py
      - ucfnet/io/pixel_limit.py
      - ucfnet/io/tables.py
      - ucfnet/losses/__init__.py
      - ucfnet/losses/area.py
      - ucfnet/losses/stereo.py
      - ucfnet/models/__init__.py
      - ucfnet/models/area/__init__.py
      - ucfnet/models/area/fold_aspp.py
      - ucfnet/models/area/gates.py
      - ucfnet/models/area/network.py
      - ucfnet/models/conv_blocks.py
      - ucfnet/models/inputs.py
      - ucfnet/models/mono.py
      - ucfnet/models/ops/__init__.py
      - ucfnet/models/ops/conv3d.py
      - ucfnet/models/ops/cost_volume.py
      - ucfnet/models/ops/norm_act.py
      - ucfnet/models/ops/switch.py
      - ucfnet/models/resnet.py
      - ucfnet/models/stereo/__init__.py
      - ucfnet/models/stereo/aggregation.py
      - ucfnet/models/stereo/cascade.py
      - ucfnet/models/stereo/extractor.py
      - ucfnet/models/stereo/layers.py
      - ucfnet/models/stereo/network.py
      - ucfnet/models/stereo/refinement.py
      - ucfnet/models/stereo/uncertainty.py
      - ucfnet/runtime/__init__.py
      - ucfnet/runtime/allocator.py
      - ucfnet/runtime/datasets.py
      - ucfnet/runtime/devices.py
      - ucfnet/runtime/lifetime.py
      - ucfnet/runtime/paths.py
      - ucfnet/runtime/precision.py
      - ucfnet/runtime/resume.py
      - ucfnet/runtime/seeding.py
      - ucfnet/runtime/stage.py
      - ucfnet/spec_options.py
      - ucfnet/training/__init__.py
      - ucfnet/training/area.py
      - ucfnet/training/distributed.py
      - ucfnet/training/ema.py
      - ucfnet/training/engine.py
      - ucfnet/training/live.py
      - ucfnet/training/schedules.py
      - ucfnet/training/stereo.py
      - data/manifests/source
      - data/synthetic
      - ${pretrain.init_checkpoint}  # where pre-training starts (pretrain.init_format): the shipped weights,
                                    # CFNet's checkpoint, or params/from-scratch.txt
    params:
      - common.device
      - common.seed
      - common.mixed_precision
      - common.max_pixels
      - model.max_disp            # not model.pixel_uncertainty: a read-out, set by area_net
      - model.width
      - model.cascade_planes
      - model.refinement
      - model.kernels
      - pretrain
      - prepare.source            # pretrain.scenes generated: the domain its fresh scenes come from
    outs:
      - runs/pretrain/model.pt:
          persist: true
      - runs/pretrain/live:            # persistent: a resumed run keeps the curve up to its checkpoint
          persist: true
    metrics:
      - metrics/pretrain.json:
          cache: false
          persist: true

  area_net:
    desc: Train the area-level uncertainty network with the stereo network frozen.
    cmd: python -m stages.area_net
    deps:
      - stages/__init__.py
      - stages/area_net.py
      - ucfnet/__init__.py
      - ucfnet/config.py
      - ucfnet/cpu_isa.py
      - ucfnet/data/__init__.py
      - ucfnet/data/augment.py
      - ucfnet/data/campaign_augment.py
      - ucfnet/data/formats.py
      - ucfnet/data/manifest.py
      - ucfnet/data/mixing.py
      - ucfnet/data/pairs.py
      - ucfnet/data/rescale.py
      - ucfnet/data/sampling.py
      - ucfnet/data/specs.py
      - ucfnet/data/torch_datasets.py
      - ucfnet/errors.py
      - ucfnet/io/__init__.py
      - ucfnet/io/atomic.py
      - ucfnet/io/checkpoints.py
      - ucfnet/io/checksums.py
      - ucfnet/io/jsonio.py
      - ucfnet/io/pixel_limit.py
      - ucfnet/io/tables.py
      - ucfnet/losses/__init__.py
      - ucfnet/losses/area.py
      - ucfnet/losses/stereo.py
      - ucfnet/models/__init__.py
      - ucfnet/models/area/__init__.py
      - ucfnet/models/area/fold_aspp.py
      - ucfnet/models/area/gates.py
      - ucfnet/models/area/network.py
      - ucfnet/models/conv_blocks.py
      - ucfnet/models/inputs.py
      - ucfnet/models/mono.py
      - ucfnet/models/ops/__init__.py
      - ucfnet/models/ops/conv3d.py
      - ucfnet/models/ops/cost_volume.py
      - ucfnet/models/ops/norm_act.py
      - ucfnet/models/ops/switch.py
      - ucfnet/models/resnet.py
      - ucfnet/models/stereo/__init__.py
      - ucfnet/models/stereo/aggregation.py
      - ucfnet/models/stereo/cascade.py
      - ucfnet/models/stereo/extractor.py
      - ucfnet/models/stereo/layers.py
      - ucfnet/models/stereo/network.py
      - ucfnet/models/stereo/refinement.py
      - ucfnet/models/stereo/uncertainty.py
      - ucfnet/runtime/__init__.py
      - ucfnet/runtime/allocator.py
      - ucfnet/runtime/datasets.py
      - ucfnet/runtime/devices.py
      - ucfnet/runtime/lifetime.py
      - ucfnet/runtime/paths.py
      - ucfnet/runtime/precision.py
      - ucfnet/runtime/resume.py
      - ucfnet/runtime/seeding.py
      - ucfnet/runtime/stage.py
      - ucfnet/spec_options.py
      - ucfnet/training/__init__.py
      - ucfnet/training/area.py
      - ucfnet/training/distributed.py
      - ucfnet/training/ema.py
      - ucfnet/training/engine.py
      - ucfnet/training/live.py
      - ucfnet/training/schedules.py
      - ucfnet/training/stereo.py
      - data/manifests/source
      - data/synthetic
      - runs/pretrain/model.pt
    params:
      - common.device
      - common.seed
      - common.mixed_precision
      - common.max_pixels
      - model.pixel_uncertainty
      - area_model
      - area_net
    outs:
      - runs/area_net/model.pt:
          persist: true
      - runs/area_net/live:            # persistent: a resumed run keeps the curve up to its checkpoint
          persist: true
    metrics:
      - metrics/area_net.json:
          cache: false
          persist: true

  predict:
    foreach: ${rounds}
    do:
      desc: Dense disparity, pixel- and area-level uncertainty for every target pair.
      cmd: python -m stages.predict --round ${key}
      deps:
        - stages/__init__.py
        - stages/predict.py
        - ucfnet/__init__.py
        - ucfnet/colorize.py
        - ucfnet/config.py
        - ucfnet/cpu_isa.py
        - ucfnet/data/__init__.py
        - ucfnet/data/classical_stereo.py
        - ucfnet/data/formats.py
        - ucfnet/data/manifest.py
        - ucfnet/data/pairs.py
        - ucfnet/data/rectification.py
        - ucfnet/data/rescale.py
        - ucfnet/data/specs.py
        - ucfnet/data/target_checks.py
        - ucfnet/errors.py
        - ucfnet/inference/__init__.py
        - ucfnet/inference/predictor.py
        - ucfnet/inference/store.py
        - ucfnet/io/__init__.py
        - ucfnet/io/atomic.py
        - ucfnet/io/checkpoints.py
        - ucfnet/io/checksums.py
        - ucfnet/io/jsonio.py
        - ucfnet/io/pixel_limit.py
        - ucfnet/io/tables.py
        - ucfnet/metrics.py
        - ucfnet/models/__init__.py
        - ucfnet/models/area/__init__.py
        - ucfnet/models/area/fold_aspp.py
        - ucfnet/models/area/gates.py
        - ucfnet/models/area/network.py
        - ucfnet/models/conv_blocks.py
        - ucfnet/models/inputs.py
        - ucfnet/models/mono.py
        - ucfnet/models/ops/__init__.py
        - ucfnet/models/ops/conv3d.py
        - ucfnet/models/ops/cost_volume.py
        - ucfnet/models/ops/norm_act.py
        - ucfnet/models/ops/switch.py
        - ucfnet/models/resnet.py
        - ucfnet/models/stereo/__init__.py
        - ucfnet/models/stereo/aggregation.py
        - ucfnet/models/stereo/cascade.py
        - ucfnet/models/stereo/extractor.py
        - ucfnet/models/stereo/layers.py
        - ucfnet/models/stereo/network.py
        - ucfnet/models/stereo/refinement.py
        - ucfnet/models/stereo/uncertainty.py
        - ucfnet/pseudo_labels/__init__.py
        - ucfnet/pseudo_labels/filters.py
        - ucfnet/pseudo_labels/ledger.py
        - ucfnet/pseudo_labels/store.py
        - ucfnet/pseudo_labels/teacher_maps.py
        - ucfnet/runtime/__init__.py
        - ucfnet/runtime/allocator.py
        - ucfnet/runtime/datasets.py
        - ucfnet/runtime/devices.py
        - ucfnet/runtime/lifetime.py
        - ucfnet/runtime/paths.py
        - ucfnet/runtime/precision.py
        - ucfnet/runtime/seeding.py
        - ucfnet/runtime/stage.py
        - ucfnet/spec_options.py
        - data/manifests/targets
        - data/synthetic
        - data/middlebury-motorcycle
        - ${item.predict_model}
      params:
        - common.device
        - common.max_pixels
        - inference
        - rounds.${key}.predict_model
        - evaluate.exclude_beyond_max_disp
      outs:
        - runs/rounds/${key}/predictions:
            persist: true
      metrics:
        - metrics/rounds/${key}/predict.json:
            cache: false
            persist: true

  filter:
    foreach: ${rounds}
    do:
      desc: Keep the pixels the network is sure of; write pseudo-labels and their Parquet metadata.
      cmd: python -m stages.filter --round ${key}
      deps:
        - stages/__init__.py
        - stages/filter.py
        - ucfnet/__init__.py
        - ucfnet/config.py
        - ucfnet/cpu_isa.py
        - ucfnet/data/__init__.py
        - ucfnet/data/classical_stereo.py
        - ucfnet/data/formats.py
        - ucfnet/data/manifest.py
        - ucfnet/data/pairs.py
        - ucfnet/data/rectification.py
        - ucfnet/data/rescale.py
        - ucfnet/data/specs.py
        - ucfnet/data/target_checks.py
        - ucfnet/errors.py
        - ucfnet/inference/__init__.py
        - ucfnet/inference/store.py
        - ucfnet/io/__init__.py
        - ucfnet/io/atomic.py
        - ucfnet/io/checksums.py
        - ucfnet/io/jsonio.py
        - ucfnet/io/pixel_limit.py
        - ucfnet/io/tables.py
        - ucfnet/metrics.py
        - ucfnet/models/__init__.py
        - ucfnet/models/ops/__init__.py
        - ucfnet/models/ops/switch.py
        - ucfnet/pseudo_labels/__init__.py
        - ucfnet/pseudo_labels/filters.py
        - ucfnet/pseudo_labels/store.py
        - ucfnet/pseudo_labels/teacher_maps.py
        - ucfnet/runtime/__init__.py
        - ucfnet/runtime/allocator.py
        - ucfnet/runtime/datasets.py
        - ucfnet/runtime/devices.py
        - ucfnet/runtime/lifetime.py
        - ucfnet/runtime/paths.py
        - ucfnet/runtime/precision.py
        - ucfnet/runtime/seeding.py
        - ucfnet/runtime/stage.py
        - ucfnet/spec_options.py
        - data/manifests/targets
        - data/synthetic               # the images: the sgbm filters match them
        - data/middlebury-motorcycle
        - runs/rounds/${key}/predictions
        - ${item.teacher.maps}         # a teacher's maps (filter: teacher); data/teachers/none by default
      params:
        - rounds.${key}.filter
        - rounds.${key}.threshold
        - rounds.${key}.density
        - rounds.${key}.teacher
        - rounds.${key}.predict_model
        - common.max_pixels
        - sgbm
      outs:
        - runs/rounds/${key}/labels:
            persist: true
      metrics:
        - metrics/rounds/${key}/labels.json:
            cache: false
            persist: true

  label_sources:
    foreach: ${rounds}
    do:
      desc: Each label source (SGBM, U_area, U_pixel, the round's filter) at its own cut and at equal density.
      cmd: python -m stages.label_sources --round ${key}
      deps:
        - stages/__init__.py
        - stages/label_sources.py
        - ucfnet/__init__.py
        - ucfnet/config.py
        - ucfnet/cpu_isa.py
        - ucfnet/data/__init__.py
        - ucfnet/data/classical_stereo.py
        - ucfnet/data/formats.py
        - ucfnet/data/manifest.py
        - ucfnet/data/pairs.py
        - ucfnet/data/rescale.py
        - ucfnet/data/specs.py
        - ucfnet/errors.py
        - ucfnet/evaluation/__init__.py
        - ucfnet/evaluation/label_sources.py
        - ucfnet/inference/__init__.py
        - ucfnet/inference/store.py
        - ucfnet/io/__init__.py
        - ucfnet/io/atomic.py
        - ucfnet/io/jsonio.py
        - ucfnet/io/pixel_limit.py
        - ucfnet/io/tables.py
        - ucfnet/metrics.py
        - ucfnet/models/__init__.py
        - ucfnet/models/ops/__init__.py
        - ucfnet/models/ops/switch.py
        - ucfnet/pseudo_labels/__init__.py
        - ucfnet/pseudo_labels/filters.py
        - ucfnet/pseudo_labels/store.py
        - ucfnet/pseudo_labels/teacher_maps.py
        - ucfnet/runtime/__init__.py
        - ucfnet/runtime/allocator.py
        - ucfnet/runtime/datasets.py
        - ucfnet/runtime/devices.py
        - ucfnet/runtime/lifetime.py
        - ucfnet/runtime/paths.py
        - ucfnet/runtime/precision.py
        - ucfnet/runtime/seeding.py
        - ucfnet/runtime/stage.py
        - ucfnet/spec_options.py
        - data/manifests/targets
        - data/synthetic               # the images: SGBM runs on them
        - data/middlebury-motorcycle
        - runs/rounds/${key}/predictions
        - runs/rounds/${key}/labels
      params:
        - common.max_pixels
        - sgbm
      metrics:
        - metrics/rounds/${key}/label_sources.json:
            cache: false
            persist: true

  adapt:
    foreach: ${rounds}
    do:
      desc: Fine-tune trunk, then refinement, then the area net on the round's pseudo-labels.
      cmd: python -m stages.adapt --round ${key}
      deps:
        - stages/__init__.py
        - stages/adapt.py
        - ucfnet/__init__.py
        - ucfnet/config.py
        - ucfnet/cpu_isa.py
        - ucfnet/data/__init__.py
        - ucfnet/data/augment.py
        - ucfnet/data/campaign_augment.py
        - ucfnet/data/classical_stereo.py
        - ucfnet/data/formats.py
        - ucfnet/data/manifest.py
        - ucfnet/data/mixing.py
        - ucfnet/data/pairs.py
        - ucfnet/data/rescale.py
        - ucfnet/data/sampling.py
        - ucfnet/data/specs.py
        - ucfnet/data/torch_datasets.py
        - ucfnet/errors.py
        - ucfnet/inference/__init__.py
        - ucfnet/inference/store.py
        - ucfnet/io/__init__.py
        - ucfnet/io/atomic.py
        - ucfnet/io/checkpoints.py
        - ucfnet/io/checksums.py
        - ucfnet/io/jsonio.py
        - ucfnet/io/pixel_limit.py
        - ucfnet/io/tables.py
        - ucfnet/losses/__init__.py
        - ucfnet/losses/area.py
        - ucfnet/losses/stereo.py
        - ucfnet/metrics.py
        - ucfnet/models/__init__.py
        - ucfnet/models/area/__init__.py
        - ucfnet/models/area/fold_aspp.py
        - ucfnet/models/area/gates.py
        - ucfnet/models/area/network.py
        - ucfnet/models/conv_blocks.py
        - ucfnet/models/inputs.py
        - ucfnet/models/mono.py
        - ucfnet/models/ops/__init__.py
        - ucfnet/models/ops/conv3d.py
        - ucfnet/models/ops/cost_volume.py
        - ucfnet/models/ops/norm_act.py
        - ucfnet/models/ops/switch.py
        - ucfnet/models/resnet.py
        - ucfnet/models/stereo/__init__.py
        - ucfnet/models/stereo/aggregation.py
        - ucfnet/models/stereo/cascade.py
        - ucfnet/models/stereo/extractor.py
        - ucfnet/models/stereo/layers.py
        - ucfnet/models/stereo/network.py
        - ucfnet/models/stereo/refinement.py
        - ucfnet/models/stereo/uncertainty.py
        - ucfnet/pseudo_labels/__init__.py
        - ucfnet/pseudo_labels/filters.py
        - ucfnet/pseudo_labels/store.py
        - ucfnet/pseudo_labels/teacher_maps.py
        - ucfnet/runtime/__init__.py
        - ucfnet/runtime/allocator.py
        - ucfnet/runtime/datasets.py
        - ucfnet/runtime/devices.py
        - ucfnet/runtime/lifetime.py
        - ucfnet/runtime/paths.py
        - ucfnet/runtime/precision.py
        - ucfnet/runtime/resume.py
        - ucfnet/runtime/seeding.py
        - ucfnet/runtime/stage.py
        - ucfnet/spec_options.py
        - ucfnet/training/__init__.py
        - ucfnet/training/area.py
        - ucfnet/training/distributed.py
        - ucfnet/training/ema.py
        - ucfnet/training/engine.py
        - ucfnet/training/live.py
        - ucfnet/training/schedules.py
        - ucfnet/training/stereo.py
        - data/manifests/targets
        - data/manifests/source   # the source crops a round mixes in (source_fraction)
        - data/synthetic
        - data/middlebury-motorcycle
        - runs/rounds/${key}/labels
        - ${item.init_model}
      params:
        - common.device
        - common.seed
        - common.mixed_precision
        - common.max_pixels
        - rounds.${key}.init_model
        - rounds.${key}.epochs
        - rounds.${key}.lr
        - rounds.${key}.refine_epochs
        - rounds.${key}.refine_lr
        - rounds.${key}.area_epochs
        - rounds.${key}.area_lr
        - rounds.${key}.crop
        - rounds.${key}.batch_size
        - rounds.${key}.sampling
        - rounds.${key}.batch_norm
        - rounds.${key}.augment
        - rounds.${key}.trunk
        - rounds.${key}.source_fraction
        - rounds.${key}.l2sp
        - rounds.${key}.ema_agreement_px
        - rounds.${key}.ema_decay
        - pretrain.dataset
        - area_net.delta
        - pretrain.loss_weights
      outs:
        - runs/rounds/${key}/model.pt:
            persist: true
        - runs/rounds/${key}/live:
            persist: true
      metrics:
        - metrics/rounds/${key}/adapt.json:
            cache: false
            persist: true

  iterate:
    desc: The round ledger (every round's label metadata and metrics) and the final model.
    cmd: python -m stages.iterate
    deps:
      - stages/__init__.py
      - stages/iterate.py
      - ucfnet/__init__.py
      - ucfnet/config.py
      - ucfnet/cpu_isa.py
      - ucfnet/data/__init__.py
      - ucfnet/data/classical_stereo.py
      - ucfnet/data/formats.py
      - ucfnet/data/manifest.py
      - ucfnet/data/pairs.py
      - ucfnet/data/rescale.py
      - ucfnet/data/specs.py
      - ucfnet/errors.py
      - ucfnet/inference/__init__.py
      - ucfnet/inference/store.py
      - ucfnet/io/__init__.py
      - ucfnet/io/atomic.py
      - ucfnet/io/jsonio.py
      - ucfnet/io/pixel_limit.py
      - ucfnet/io/tables.py
      - ucfnet/metrics.py
      - ucfnet/models/__init__.py
      - ucfnet/models/ops/__init__.py
      - ucfnet/models/ops/switch.py
      - ucfnet/pseudo_labels/__init__.py
      - ucfnet/pseudo_labels/filters.py
      - ucfnet/pseudo_labels/ledger.py
      - ucfnet/pseudo_labels/store.py
      - ucfnet/pseudo_labels/teacher_maps.py
      - ucfnet/runtime/__init__.py
      - ucfnet/runtime/allocator.py
      - ucfnet/runtime/datasets.py
      - ucfnet/runtime/devices.py
      - ucfnet/runtime/lifetime.py
      - ucfnet/runtime/paths.py
      - ucfnet/runtime/precision.py
      - ucfnet/runtime/seeding.py
      - ucfnet/runtime/stage.py
      - ucfnet/spec_options.py
      - runs/rounds
      - metrics/rounds
      - data/manifests/targets    # the target pairs the ledger lists
    params:
      - iterate
    outs:
      - runs/iterate:
          persist: true
    metrics:
      - metrics/iterate.json:
          cache: false
          persist: true

  mono_train:
    desc: Predict mono.dataset with the final model, filter those predictions itself (mono.filter; null = the
      final round's filter), and train a monocular depth network on these labels alone (with mono.compare also
      on ground truth and on the dense predictions), scored on the held-out pairs.
    cmd: python -m stages.mono_train
    deps:
      - stages/__init__.py
      - stages/mono_train.py
      - ucfnet/__init__.py
      - ucfnet/colorize.py
      - ucfnet/config.py
      - ucfnet/cpu_isa.py
      - ucfnet/data/__init__.py
      - ucfnet/data/augment.py
      - ucfnet/data/campaign_augment.py
      - ucfnet/data/classical_stereo.py
      - ucfnet/data/formats.py
      - ucfnet/data/manifest.py
      - ucfnet/data/mixing.py
      - ucfnet/data/pairs.py
      - ucfnet/data/rescale.py
      - ucfnet/data/sampling.py
      - ucfnet/data/specs.py
      - ucfnet/data/torch_datasets.py
      - ucfnet/errors.py
      - ucfnet/inference/__init__.py
      - ucfnet/inference/predictor.py
      - ucfnet/inference/store.py
      - ucfnet/io/__init__.py
      - ucfnet/io/atomic.py
      - ucfnet/io/checkpoints.py
      - ucfnet/io/checksums.py
      - ucfnet/io/jsonio.py
      - ucfnet/io/pixel_limit.py
      - ucfnet/io/tables.py
      - ucfnet/losses/__init__.py
      - ucfnet/losses/area.py
      - ucfnet/losses/mono.py
      - ucfnet/losses/stereo.py
      - ucfnet/metrics.py
      - ucfnet/models/__init__.py
      - ucfnet/models/area/__init__.py
      - ucfnet/models/area/fold_aspp.py
      - ucfnet/models/area/gates.py
      - ucfnet/models/area/network.py
      - ucfnet/models/conv_blocks.py
      - ucfnet/models/inputs.py
      - ucfnet/models/mono.py
      - ucfnet/models/ops/__init__.py
      - ucfnet/models/ops/conv3d.py
      - ucfnet/models/ops/cost_volume.py
      - ucfnet/models/ops/norm_act.py
      - ucfnet/models/ops/switch.py
      - ucfnet/models/resnet.py
      - ucfnet/models/stereo/__init__.py
      - ucfnet/models/stereo/aggregation.py
      - ucfnet/models/stereo/cascade.py
      - ucfnet/models/stereo/extractor.py
      - ucfnet/models/stereo/layers.py
      - ucfnet/models/stereo/network.py
      - ucfnet/models/stereo/refinement.py
      - ucfnet/models/stereo/uncertainty.py
      - ucfnet/mono/__init__.py
      - ucfnet/mono/depth.py
      - ucfnet/mono/experiment.py
      - ucfnet/mono/kinds.py
      - ucfnet/pseudo_labels/__init__.py
      - ucfnet/pseudo_labels/filters.py
      - ucfnet/pseudo_labels/teacher_maps.py
      - ucfnet/runtime/__init__.py
      - ucfnet/runtime/allocator.py
      - ucfnet/runtime/datasets.py
      - ucfnet/runtime/devices.py
      - ucfnet/runtime/lifetime.py
      - ucfnet/runtime/paths.py
      - ucfnet/runtime/precision.py
      - ucfnet/runtime/seeding.py
      - ucfnet/runtime/stage.py
      - ucfnet/spec_options.py
      - ucfnet/training/__init__.py
      - ucfnet/training/area.py
      - ucfnet/training/distributed.py
      - ucfnet/training/ema.py
      - ucfnet/training/engine.py
      - ucfnet/training/live.py
      - ucfnet/training/mono.py
      - ucfnet/training/schedules.py
      - ucfnet/training/stereo.py
      - data/manifests/targets
      - data/synthetic
      - runs/iterate
    params:
      - common.device
      - common.seed
      - common.mixed_precision
      - common.max_pixels
      - mono
      - sgbm
    outs:
      - runs/mono:
          persist: true
    metrics:
      - metrics/mono.json:
          cache: false
          persist: true

  evaluate:
    desc: Every metric against ground truth, the paper's tables and figures, and the report.
    cmd: python -m stages.evaluate
    deps:
      - stages/__init__.py
      - stages/evaluate.py
      - ucfnet/__init__.py
      - ucfnet/colorize.py
      - ucfnet/config.py
      - ucfnet/cpu_isa.py
      - ucfnet/data/__init__.py
      - ucfnet/data/classical_stereo.py
      - ucfnet/data/formats.py
      - ucfnet/data/manifest.py
      - ucfnet/data/pairs.py
      - ucfnet/data/rectification.py
      - ucfnet/data/rescale.py
      - ucfnet/data/specs.py
      - ucfnet/data/target_checks.py
      - ucfnet/errors.py
      - ucfnet/evaluation/__init__.py
      - ucfnet/evaluation/baselines.py
      - ucfnet/evaluation/engine.py
      - ucfnet/evaluation/figures.py
      - ucfnet/evaluation/inputs.py
      - ucfnet/evaluation/report.py
      - ucfnet/evaluation/scoring.py
      - ucfnet/evaluation/sparsification.py
      - ucfnet/evaluation/teacher.py
      - ucfnet/headline.py
      - ucfnet/inference/__init__.py
      - ucfnet/inference/predictor.py
      - ucfnet/inference/store.py
      - ucfnet/io/__init__.py
      - ucfnet/io/atomic.py
      - ucfnet/io/checkpoints.py
      - ucfnet/io/checksums.py
      - ucfnet/io/jsonio.py
      - ucfnet/io/pixel_limit.py
      - ucfnet/io/tables.py
      - ucfnet/metrics.py
      - ucfnet/models/__init__.py
      - ucfnet/models/area/__init__.py
      - ucfnet/models/area/fold_aspp.py
      - ucfnet/models/area/gates.py
      - ucfnet/models/area/network.py
      - ucfnet/models/conv_blocks.py
      - ucfnet/models/inputs.py
      - ucfnet/models/mono.py
      - ucfnet/models/ops/__init__.py
      - ucfnet/models/ops/conv3d.py
      - ucfnet/models/ops/cost_volume.py
      - ucfnet/models/ops/norm_act.py
      - ucfnet/models/ops/switch.py
      - ucfnet/models/resnet.py
      - ucfnet/models/stereo/__init__.py
      - ucfnet/models/stereo/aggregation.py
      - ucfnet/models/stereo/cascade.py
      - ucfnet/models/stereo/extractor.py
      - ucfnet/models/stereo/layers.py
      - ucfnet/models/stereo/network.py
      - ucfnet/models/stereo/refinement.py
      - ucfnet/models/stereo/uncertainty.py
      - ucfnet/pseudo_labels/__init__.py
      - ucfnet/pseudo_labels/filters.py
      - ucfnet/pseudo_labels/ledger.py
      - ucfnet/pseudo_labels/store.py
      - ucfnet/pseudo_labels/teacher_maps.py
      - ucfnet/runtime/__init__.py
      - ucfnet/runtime/allocator.py
      - ucfnet/runtime/devices.py
      - ucfnet/runtime/lifetime.py
      - ucfnet/runtime/paths.py
      - ucfnet/runtime/precision.py
      - ucfnet/runtime/seeding.py
      - ucfnet/runtime/stage.py
      - ucfnet/spec_options.py
      - data/manifests/targets
      - data/synthetic
      - data/middlebury-motorcycle
      - runs/pretrain/model.pt
      - runs/area_net/model.pt
      - runs/iterate
      - runs/mono
      - metrics/rounds           # label_sources@rK's label_sources.json, predict@rK's predict.json (label sources, targets' scales)
    params:
      - common.device
      - common.max_pixels
      - inference
      - evaluate
      - sgbm
    outs:
      - runs/evaluate:
          persist: true
      - docs/report:
          cache: false
    metrics:
      - metrics/evaluate.json:
          cache: false
          persist: true
      - metrics/sparsification.json:   # AUC per target and uncertainty source
          cache: false
          persist: true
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
  - Sparsification, held-out synthetic domain (D1 % of the pixels kept):
      x: fraction_removed
      y:
        plots/sparsification_synthetic-holdout.csv: [u_pixel, u_area, lrc, sgbm_lrc, oracle]
  - Target D1 per round:
      x: round_index
      y:
        plots/rounds.csv: [synthetic-target, middlebury-motorcycle, synthetic-holdout]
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
