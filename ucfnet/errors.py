"""Exceptions a user can cause. Each names the input and what was expected."""


class UCFNetError(Exception):
    """Base class for every error caused by user input (files, params, datasets, checkpoints)."""


class InputFileError(UCFNetError, ValueError):
    """A file given by the user is missing, unreadable or of the wrong format."""


class DatasetError(UCFNetError, ValueError):
    """A dataset spec names a missing folder, a wrong layout or an unknown kind."""


class ConfigError(UCFNetError, ValueError):
    """params.yaml (or a CLI override) has an unknown key, a wrong type or an out-of-range value."""


class CheckpointError(UCFNetError, ValueError):
    """A checkpoint file is missing, corrupt, or not a ucfnet checkpoint."""


class InvalidInputError(UCFNetError, ValueError):
    """A tensor or array argument has the wrong shape, dtype or range, or a numeric argument is out of range."""


class StageBusyError(UCFNetError, RuntimeError):
    """Another process is already running the same pipeline stage (its lock names the holder)."""


class DisparityRangeError(DatasetError):
    """A target's disparities exceed what the network sees (``model.max_disp``) at its scale."""
