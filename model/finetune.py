"""How the trainer treats a pretrained backbone: ImageNet initialisation, frozen early
stages, a lower learning rate for the pretrained layers.

These are the variants that usually decide whether ImageNet features survive training on
rendered frames (and so whether the model keeps some skill on real photos): the early
stages hold generic edge and texture filters that rendered frames can only degrade, the
later ones must adapt. Frozen stages keep their batch-norm statistics too (ImageNet's):
their modules stay in eval mode whenever the network is put in training mode.
"""

from __future__ import annotations

import logging

from torch import nn

from model.efficientnet import load_imagenet_weights
from model.network import EgoLaneNet

log = logging.getLogger(__name__)

BACKBONE_INITS = ("", "imagenet")


def init_backbone(net: EgoLaneNet, how: str) -> None:
    """``how = "imagenet"``: load the ImageNet weights that ship in a registry wheel
    (EfficientNet-Lite0 only: no ResNet18 weights ship in a package here)."""
    if how not in BACKBONE_INITS:
        raise ValueError(f"train.backbone_init must be one of {BACKBONE_INITS}, got {how!r}")
    if not how:
        return
    if net.cfg.backbone != "efficientnet_lite0":
        raise ValueError(
            "train.backbone_init = 'imagenet' needs model.backbone = 'efficientnet_lite0' "
            f"(got {net.cfg.backbone!r}: no ImageNet ResNet18 weights ship in a package)"
        )
    load_imagenet_weights(net.backbone)
    log.info("backbone initialised from the ImageNet weights of efficientnet-lite0")


def freeze_stages(net: EgoLaneNet, n: int) -> list[nn.Module]:
    """Freeze the stem and the first ``n`` stages (weights and BN statistics); return the
    frozen modules for :func:`set_train_mode`."""
    stages = (
        net.backbone.stages()
    )  # stem first (ResNet18: + layer1-4; EfficientNet: + 7 stages, head)
    if n < 0 or n >= len(stages):
        raise ValueError(
            f"train.freeze_stages must be in [0, {len(stages) - 1}] for {net.cfg.backbone}, got {n}"
        )
    frozen = stages[: n + 1] if n else []
    for module in frozen:
        for p in module.parameters():
            p.requires_grad_(False)
    return frozen


def set_train_mode(net: EgoLaneNet, frozen: list[nn.Module]) -> None:
    """``net.train()``, with the frozen stages left in eval mode (their BN statistics
    stay ImageNet's)."""
    net.train()
    for module in frozen:
        module.eval()


def param_groups(net: EgoLaneNet, lr: float, backbone_lr_scale: float) -> list[dict]:
    """Optimiser groups: the backbone's trainable parameters at ``lr * backbone_lr_scale``,
    the rest at ``lr`` (the schedule scales each group's initial rate alike)."""
    backbone = [p for p in net.backbone.parameters() if p.requires_grad]
    ids = {id(p) for p in net.backbone.parameters()}
    rest = [p for p in net.parameters() if id(p) not in ids and p.requires_grad]
    groups = [{"params": rest, "lr": lr}]
    if backbone:
        groups.append({"params": backbone, "lr": lr * backbone_lr_scale})
    return groups


__all__ = [
    "BACKBONE_INITS",
    "freeze_stages",
    "init_backbone",
    "param_groups",
    "set_train_mode",
]
