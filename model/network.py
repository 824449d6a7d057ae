"""EgoLaneNet: the paper's two-head evidential network (Section III).

::

    x (B,3,H,W) RGB [0,1] -> ImageNet normalisation -> ResNet18 (or EfficientNet-Lite0)/OS16 -> T (B,C,h,w)
    d = MLP(mean_hw(T))                                   context vector   (B, Dc)
    Q = Lq d, K = Lk T, V = Lv T                          multi-head, N = head_dim
    A = softmax(Q K^T / sqrt(N))                          (B, heads, h*w)
    E = act(L2 GELU(L1 A V))                              (B, 2, M) evidence >= 0
    (vp, l) = Lg d                                        vp (B,2), unit normal l (B,2)

Two heads from one attended vector: the paper forms a *single* query from d and a single
evidence vector E that "is converted to probabilities and uncertainty of each head"
(Fig. 2), so L2 outputs ``2*M`` numbers reshaped to ``(2, M)`` (head 0 = left, head 1 =
right). One query also keeps the attention map ``(B, heads, h*w)`` of the interface.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from model.backbone import ResNet18
from model.config import ModelConfig
from model.efficientnet import EfficientNetLite0

IMAGENET_MEAN_RGB = (0.485, 0.456, 0.406)
IMAGENET_STD_RGB = (0.229, 0.224, 0.225)


def build_backbone(cfg: ModelConfig) -> nn.Module:
    """The feature extractor ``cfg.backbone`` names, with T of ``cfg.feature_channels``."""
    if cfg.backbone == "efficientnet_lite0":
        return EfficientNetLite0(cfg.feature_channels)
    return ResNet18(cfg.base_width)


class EgoLaneOutput(NamedTuple):
    """Raw network outputs (tensors; they never leave ``model``).

    evidence: ``(B, 2, M)``, >= 0; head 0 = left, head 1 = right.
    vp: ``(B, 2)`` vanishing point in normalised input coords ``(x/W*2-1, y/H*2-1)``.
    horizon: ``(B, 2)`` unit normal ``(a, b)`` of the horizon in input pixel space,
        pointing from the sky side to the road side (``(0, 1)`` = level horizon).
    attention: ``(B, heads, h*w)`` attention weights (rows sum to 1) when asked for and
        ``use_attention``; else None.
    features: ``(B, C)`` the pooled backbone features ``mean_hw(T)`` (the context MLP's
        input): what the domain check (``model.domain``) measures against the training
        distribution. None only where an output is built by hand (tests).
    """

    evidence: Tensor
    vp: Tensor
    horizon: Tensor
    attention: Tensor | None
    features: Tensor | None = None


class EgoLaneNet(nn.Module):
    """The ego-lane network of the paper; build it from a :class:`ModelConfig`.

    Ablations (Table I): ``use_attention=False`` replaces A by uniform weights, which is
    the mean-pooled T through the same ``Lv -> L1 -> GELU -> L2`` path (Lv is linear, so
    ``Lv mean(T) = mean(Lv T)``); ``use_vpl=False`` drops the VP/horizon layer and returns
    the constant "vp at the image centre, level horizon" (``vp = (0, 0)``,
    ``horizon = (0, 1)``) so output shapes stay stable; the trainer must not apply the
    geometric loss then.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        if not isinstance(cfg, ModelConfig):
            raise ValueError(f"EgoLaneNet needs a ModelConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        c = cfg.feature_channels
        da = cfg.attention_dim
        m = cfg.num_classes
        # Non-persistent: the normalisation is part of the architecture, not a weight, and
        # torchvision-format checkpoints do not carry it.
        self.register_buffer(
            "pixel_mean", torch.tensor(IMAGENET_MEAN_RGB).view(1, 3, 1, 1), persistent=False
        )
        self.register_buffer(
            "pixel_std", torch.tensor(IMAGENET_STD_RGB).view(1, 3, 1, 1), persistent=False
        )
        self.backbone = build_backbone(cfg)
        self.context = nn.Sequential(
            nn.Linear(c, cfg.context_dim), nn.GELU(), nn.Linear(cfg.context_dim, cfg.context_dim)
        )
        if cfg.use_attention:
            self.q_proj = nn.Linear(cfg.context_dim, da)
            self.k_proj = nn.Linear(c, da)
        self.v_proj = nn.Linear(c, da)
        self.l1 = nn.Linear(da, cfg.mlp_dim)
        self.dropout = nn.Dropout(cfg.dropout)
        self.l2 = nn.Linear(cfg.mlp_dim, 2 * m)
        if cfg.use_vpl:
            self.geometry_head = nn.Linear(cfg.context_dim, 4)

    def forward(self, x: Tensor, return_attention: bool = False) -> EgoLaneOutput:
        """``x``: float32 ``(B, 3, input_height, input_width)`` RGB in [0, 1]."""
        cfg = self.cfg
        b = x.shape[0]
        x = (x - self.pixel_mean) / self.pixel_std
        t = self.backbone(x)  # (B, C, h, w), e.g. (B, 512, 16, 24)
        tokens = t.flatten(2).transpose(1, 2)  # (B, hw, C)
        pooled = tokens.mean(dim=1)  # (B, C)
        d = self.context(pooled)  # (B, Dc)

        attention = None
        if cfg.use_attention:
            nh, hd = cfg.attention_heads, cfg.head_dim
            q = self.q_proj(d).view(b, nh, 1, hd)  # (B, nh, 1, hd)
            k = self.k_proj(tokens).view(b, -1, nh, hd).transpose(1, 2)  # (B, nh, hw, hd)
            v = self.v_proj(tokens).view(b, -1, nh, hd).transpose(1, 2)  # (B, nh, hw, hd)
            a = torch.softmax((q @ k.transpose(-2, -1)) / math.sqrt(hd), dim=-1)  # (B,nh,1,hw)
            av = (a @ v).reshape(b, nh * hd)  # (B, nh*hd): heads concatenated
            if return_attention:
                attention = a.squeeze(2)  # (B, nh, hw)
        else:
            av = self.v_proj(pooled)  # uniform attention

        z = self.l2(self.dropout(F.gelu(self.l1(av))))  # (B, 2M)
        if cfg.evidence == "relu":
            evidence = F.relu(z)
        else:
            evidence = F.softplus(z)
        evidence = evidence.view(b, 2, cfg.num_classes)

        if cfg.use_vpl:
            g = self.geometry_head(d)  # (B, 4)
            vp = g[:, :2]
            horizon = F.normalize(g[:, 2:], dim=1, eps=1e-6)
        else:
            vp = d.new_zeros(b, 2)
            horizon = torch.cat([d.new_zeros(b, 1), d.new_ones(b, 1)], dim=1)
        return EgoLaneOutput(evidence, vp, horizon, attention, pooled)
