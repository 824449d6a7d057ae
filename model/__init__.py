"""lanenav's ego-lane network: config, EgoLaneNet, evidential heads, preprocessing,
checkpoints and the inference predictor (torch and ONNX Runtime backends).

Heavy submodules (torch) are imported here because every public name needs them; the
command line imports ``model`` only inside ``run()``.
"""

from model.checkpoint import load_checkpoint, save_checkpoint
from model.config import ModelConfig
from model.errors import (
    CheckpointError,
    ImageDecodeError,
    ImageTooLargeError,
    ModelError,
    UnsupportedImageError,
    WeightsNotFoundError,
)
from model.evidential import DEFAULT_THRESHOLD, decide, dirichlet
from model.fusion import fuse_heads, lane_from_left
from model.network import EgoLaneNet, EgoLaneOutput
from model.predictor import EgoLanePredictor, LanePrediction
from model.preprocess import decode_image, decode_image_scaled, prepare, to_input_tensor

__all__ = [
    "DEFAULT_THRESHOLD",
    "CheckpointError",
    "EgoLaneNet",
    "EgoLaneOutput",
    "EgoLanePredictor",
    "ImageDecodeError",
    "ImageTooLargeError",
    "LanePrediction",
    "ModelConfig",
    "ModelError",
    "UnsupportedImageError",
    "WeightsNotFoundError",
    "decide",
    "decode_image",
    "decode_image_scaled",
    "dirichlet",
    "fuse_heads",
    "lane_from_left",
    "load_checkpoint",
    "prepare",
    "save_checkpoint",
    "to_input_tensor",
]
