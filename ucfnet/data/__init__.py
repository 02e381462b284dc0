"""Data layer: file formats, dataset specs, synthetic domains, manifests, torch datasets."""

from ucfnet.data.augment import AugmentConfig
from ucfnet.data.formats import (
    Calibration,
    read_calib,
    read_disparity,
    read_image,
    read_kitti_disparity,
    read_occlusion_mask,
    read_pfm,
    write_calib,
    write_image,
    write_kitti_disparity,
    write_pfm,
)
from ucfnet.data.manifest import RejectedFile, read_manifest, read_rejected, write_manifest, write_rejected
from ucfnet.data.motorcycle import prepare_motorcycle
from ucfnet.data.pairs import StereoPair
from ucfnet.data.prepare import prepare_builtin_datasets
from ucfnet.data.specs import (
    KNOWN_KINDS,
    ScanResult,
    manifest_path,
    rejected_path,
    resolve_dataset,
    scan_dataset,
)
from ucfnet.data.synthetic import (
    DEFAULT_SOURCE,
    DEFAULT_TARGET,
    SyntheticSpec,
    generate_synthetic_domain,
    render_scene,
)
from ucfnet.data.torch_datasets import StereoEvalDataset, StereoTrainDataset

__all__ = [
    "DEFAULT_SOURCE",
    "DEFAULT_TARGET",
    "KNOWN_KINDS",
    "AugmentConfig",
    "Calibration",
    "RejectedFile",
    "ScanResult",
    "StereoEvalDataset",
    "StereoPair",
    "StereoTrainDataset",
    "SyntheticSpec",
    "generate_synthetic_domain",
    "manifest_path",
    "prepare_builtin_datasets",
    "prepare_motorcycle",
    "read_calib",
    "read_disparity",
    "read_image",
    "read_kitti_disparity",
    "read_manifest",
    "read_occlusion_mask",
    "read_pfm",
    "read_rejected",
    "rejected_path",
    "render_scene",
    "resolve_dataset",
    "scan_dataset",
    "write_calib",
    "write_image",
    "write_kitti_disparity",
    "write_manifest",
    "write_pfm",
    "write_rejected",
]
