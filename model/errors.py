"""Errors raised by the ``model`` package.

One base, :class:`ModelError`, and a shallow tree under it. Third-party errors (OpenCV,
torch, ONNX Runtime) are translated at the boundary so callers only ever catch these.
"""

from __future__ import annotations


class ModelError(Exception):
    """Base of every error the ``model`` package raises on purpose."""


class ImageDecodeError(ModelError):
    """The bytes are not a decodable image (empty, truncated, not an image at all)."""


class UnsupportedImageError(ModelError):
    """A decodable image the model cannot use (e.g. far too small, odd format)."""


class ImageTooLargeError(ModelError):
    """The image header announces dimensions beyond what we are willing to decode."""


class CheckpointError(ModelError):
    """A checkpoint file is corrupt, from another config, or does not match the network."""


class WeightsNotFoundError(ModelError):
    """No weights file at the requested (or default) path."""
