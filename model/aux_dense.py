"""Auxiliary dense heads, used in training only.

A light decoder on the backbone's features predicts, at output stride 4, the dense
targets of the synthetic engine (:func:`model.synth.stream.dense_targets`): which lane
each cell of the road belongs to relative to the ego lane (``k = -5..5`` or off the
carriageway) and the share of lane-marking pixels in it. The signal tells the backbone
where the lines are, which the two image-level counts alone say only indirectly.

The decoder reads the backbone through forward hooks (``layer1`` at stride 4 and the
backbone's stride-16 output), so :class:`~model.network.EgoLaneNet` is untouched: the
exported and shipped network is the paper's two-head network, and checkpoints for
inference never contain these weights (:func:`model.checkpoint.save_checkpoint` saves
``net`` only; resumable training checkpoints keep the decoder under ``extra``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from model.network import EgoLaneNet
from model.synth.stream import DENSE_CLASSES

DENSE_STRIDE = 4


class DenseAuxHead(nn.Module):
    """Decoder: 1x1-reduced stride-16 features, upsampled to stride 4, concatenated with
    ``layer1`` and fused by a 3x3 conv; 1x1 convs give ``DENSE_CLASSES`` lane logits and
    one marking logit per cell."""

    def __init__(self, net: EgoLaneNet, width: int = 64) -> None:
        super().__init__()
        c4 = net.backbone.stride4_channels
        self.reduce = nn.Sequential(
            nn.Conv2d(net.cfg.feature_channels, width, 1, bias=False),
            nn.BatchNorm2d(width),
            nn.ReLU(inplace=True),
        )
        self.fuse = nn.Sequential(
            nn.Conv2d(width + c4, width, 3, padding=1, bias=False),
            nn.BatchNorm2d(width),
            nn.ReLU(inplace=True),
        )
        self.lane = nn.Conv2d(width, DENSE_CLASSES, 1)
        self.mark = nn.Conv2d(width, 1, 1)
        self._feats: dict[str, Tensor] = {}
        self._hooks = [
            net.backbone.stride4.register_forward_hook(self._keep("s4")),
            net.backbone.register_forward_hook(self._keep("s16")),
        ]

    def _keep(self, name: str):
        def hook(_module, _inputs, output):
            self._feats[name] = output

        return hook

    def forward(self) -> tuple[Tensor, Tensor]:
        """Lane logits (B, DENSE_CLASSES, H/4, W/4) and marking logits (B, 1, H/4, W/4) of
        the batch the network saw last."""
        s4, s16 = self._feats.pop("s4"), self._feats.pop("s16")
        up = F.interpolate(
            self.reduce(s16), size=s4.shape[-2:], mode="bilinear", align_corners=False
        )
        z = self.fuse(torch.cat([up, s4], dim=1))
        return self.lane(z), self.mark(z)


def dense_loss(
    lane_logits: Tensor, mark_logits: Tensor, lane_target: Tensor, mark_target: Tensor
) -> tuple[Tensor, dict[str, float]]:
    """Cross-entropy over lane classes (cells labelled -1 ignored) plus binary
    cross-entropy of the marking share (a soft target in [0, 1])."""
    h, w = lane_target.shape[-2:]
    if lane_logits.shape[-2:] != (h, w):
        lane_logits = F.interpolate(lane_logits, size=(h, w), mode="bilinear", align_corners=False)
        mark_logits = F.interpolate(mark_logits, size=(h, w), mode="bilinear", align_corners=False)
    valid = (lane_target >= 0).any()
    ce = (
        F.cross_entropy(lane_logits, lane_target.long(), ignore_index=-1)
        if valid
        else lane_logits.sum() * 0.0
    )
    bce = F.binary_cross_entropy_with_logits(mark_logits[:, 0], mark_target.float())
    return ce + bce, {"dense_lane": float(ce.detach()), "dense_mark": float(bce.detach())}
