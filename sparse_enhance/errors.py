"""Typed errors raised by sparse_enhance libraries; only the CLIs print them."""

from pathlib import Path


class SparseEnhanceError(Exception):
    """Base class of every error sparse_enhance raises on purpose."""


class DataError(SparseEnhanceError):
    """A dataset file is missing, unreadable or malformed.

    Args:
        path: The offending file (or folder).
        reason: What is wrong with it.
    """

    def __init__(self, path: 'Path | str', reason: str) -> None:
        self.path = Path(path)
        self.reason = reason
        super().__init__(f'{self.path}: {reason}')


class MessageError(SparseEnhanceError):
    """A ROS message cannot be converted (bad encoding, step, size or fields)."""


class ConfigError(SparseEnhanceError):
    """A configuration value or file is invalid."""


class EgoMotionError(SparseEnhanceError):
    """No trustworthy ego-motion is available between two stamps (gap, no data)."""


class WeightsError(SparseEnhanceError):
    """A weights file is missing, corrupt, or does not match the network it is loaded into."""
