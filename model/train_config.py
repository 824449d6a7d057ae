"""Training configuration: a TOML file parsed into frozen dataclasses.

A file has two tables, ``[model]`` and ``[train]``. ``[model]`` starts from a preset
(``preset = "lite"`` or ``"paper"``) and overrides fields of :class:`model.ModelConfig`;
``[train]`` sets :class:`TrainConfig`. Unknown keys anywhere are an error, so a typo never
silently trains the wrong recipe. ``--set train.lr=1e-4`` style overrides are applied on
top of the file with the same checks.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from model.config import ModelConfig


class ConfigError(ValueError):
    """A training configuration that cannot be used (unknown key, bad value)."""


@dataclass(frozen=True, slots=True)
class TrainConfig:
    """How to train. Step counts are optimiser steps; times are seconds.

    ``splits`` maps synthetic split names to sampling weights. ``part`` is the seed
    partition the training frames come from (always ``"train"``; validation uses
    ``"val"``). ``real_data`` lists folders with ``labels.jsonl`` (the ``lanenav synth``
    format); ``real_ratio`` is the share of each batch drawn from them (1.0 = real only).
    """

    splits: dict[str, float] = field(default_factory=lambda: {"mms-urban": 1.0})
    steps: int = 20000
    batch_size: int = 64
    lr: float = 5e-5
    weight_decay: float = 0.0
    warmup_steps: int = 500
    min_lr_ratio: float = 0.02
    grad_clip: float = 5.0
    augment: bool = True
    # Overrides of model.synth.augment.AugmentConfig fields (e.g. occlusion_prob): the
    # paper's masks make early training from scratch much harder, so the CPU recipe
    # uses them sparingly.
    augment_overrides: dict[str, float] = field(default_factory=dict)
    val_every: int = 500
    val_count: int = 256
    val_splits: tuple[str, ...] = ()
    early_stopping_patience: int = 0
    seed: int = 0
    threads: int = 0
    workers: int = 1
    # Channels-last memory format for the network and its batches: less time per step
    # on this 2-core CPU (lite, 192x128, batch 32; BENCHMARKS "Training throughput",
    # `lanenav bench model --train 32`).
    channels_last: bool = True
    real_data: tuple[str, ...] = ()
    real_ratio: float = 0.0
    threshold: float = 0.5
    log_every: int = 25
    # Wall-clock budget in seconds (0 = none): the run validates, checkpoints and stops
    # cleanly when it is spent, so a CPU run fits in the background of a session.
    max_seconds: float = 0.0
    # Look families of the synthetic frames and their weights (empty: every family but
    # the held-out one, uniformly). The held-out family is refused: it is the unseen-look
    # test (model.synth.look.HELD_OUT_LOOK).
    looks: dict[str, float] = field(default_factory=dict)
    # Share of synthetic frames drawn on real HD-map geometry, and the stretch bank
    # (.npz of service.datagen.bank, built from the training maps when missing).
    map_share: float = 0.0
    map_bank: str = ""
    # Weight of the auxiliary dense losses (model.aux_dense; 0 = no auxiliary heads).
    aux_dense_weight: float = 0.0
    # Warm start: network weights to start from (same architecture), not a resume.
    init_weights: str = ""
    # Pretrained backbone (model.finetune): "imagenet" loads the ImageNet weights of the
    # training-only extra (EfficientNet-Lite0); its layers may train at a lower rate
    # (backbone_lr_scale x lr) and the stem plus the first freeze_stages stages may be
    # frozen, weights and batch-norm statistics.
    backbone_init: str = ""
    backbone_lr_scale: float = 1.0
    freeze_stages: int = 0

    def __post_init__(self) -> None:
        if not self.splits:
            raise ConfigError("train.splits must name at least one split")
        for name, w in self.splits.items():
            if not (w > 0):
                raise ConfigError(f"train.splits[{name!r}] must be > 0, got {w}")
        for key in ("steps", "batch_size", "val_every", "val_count", "log_every"):
            if getattr(self, key) < 1:
                raise ConfigError(f"train.{key} must be >= 1, got {getattr(self, key)}")
        if not (self.lr > 0):
            raise ConfigError(f"train.lr must be > 0, got {self.lr}")
        if not 0.0 <= self.real_ratio <= 1.0:
            raise ConfigError(f"train.real_ratio must be in [0, 1], got {self.real_ratio}")
        if self.real_ratio > 0 and not self.real_data:
            raise ConfigError("train.real_ratio > 0 needs train.real_data folders")
        if not 0.0 < self.threshold <= 1.0:
            raise ConfigError(f"train.threshold must be in (0, 1], got {self.threshold}")
        from model.synth.augment import AugmentConfig

        known = {f.name for f in dataclasses.fields(AugmentConfig)}
        bad = sorted(set(self.augment_overrides) - known)
        if bad:
            raise ConfigError(f"unknown train.augment_overrides keys: {', '.join(bad)}")
        if self.workers < 0 or self.threads < 0:
            raise ConfigError("train.workers and train.threads must be >= 0")
        from model.synth.look import HELD_OUT_LOOK, LOOK_FAMILIES

        for name, w in self.looks.items():
            if name not in LOOK_FAMILIES:
                raise ConfigError(f"unknown train.looks family {name!r}; expected {LOOK_FAMILIES}")
            if name == HELD_OUT_LOOK:
                raise ConfigError(
                    f"train.looks: {HELD_OUT_LOOK!r} is held out of training (the unseen-look test)"
                )
            if not (w > 0):
                raise ConfigError(f"train.looks[{name!r}] must be > 0, got {w}")
        if not 0.0 <= self.map_share <= 1.0:
            raise ConfigError(f"train.map_share must be in [0, 1], got {self.map_share}")
        if self.map_share > 0 and not self.map_bank:
            raise ConfigError("train.map_share > 0 needs train.map_bank (a stretch bank path)")
        from model.finetune import BACKBONE_INITS

        if self.backbone_init not in BACKBONE_INITS:
            raise ConfigError(
                f"train.backbone_init must be one of {BACKBONE_INITS}, got {self.backbone_init!r}"
            )
        if not (self.backbone_lr_scale > 0):
            raise ConfigError(f"train.backbone_lr_scale must be > 0, got {self.backbone_lr_scale}")
        if self.freeze_stages < 0:
            raise ConfigError(f"train.freeze_stages must be >= 0, got {self.freeze_stages}")
        if self.aux_dense_weight < 0:
            raise ConfigError(f"train.aux_dense_weight must be >= 0, got {self.aux_dense_weight}")

    @property
    def validation_splits(self) -> tuple[str, ...]:
        return self.val_splits or tuple(self.splits)


@dataclass(frozen=True, slots=True)
class RunConfig:
    model: ModelConfig
    train: TrainConfig

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.model.to_dict(), "train": dataclasses.asdict(self.train)}


def _parse_value(text: str) -> Any:
    """A ``--set`` value: TOML syntax (numbers, booleans, strings, arrays, inline tables),
    falling back to a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(raw: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``section.key=value`` overrides to a raw TOML dict (returns a new dict)."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in raw.items()}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set expects section.key=value, got {item!r}")
        path, value = item.split("=", 1)
        parts = path.strip().split(".")
        if len(parts) != 2 or parts[0] not in ("model", "train"):
            raise ConfigError(f"--set key must be model.<field> or train.<field>, got {path!r}")
        out.setdefault(parts[0], {})[parts[1]] = _parse_value(value.strip())
    return out


def _build_train(table: dict[str, Any]) -> TrainConfig:
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(table) - names)
    if unknown:
        raise ConfigError(f"unknown [train] keys: {', '.join(unknown)}")
    kwargs = dict(table)
    for key in ("val_splits", "real_data"):
        if key in kwargs:
            kwargs[key] = tuple(kwargs[key])
    try:
        return TrainConfig(**kwargs)
    except TypeError as e:
        raise ConfigError(f"[train]: {e}") from e


def _build_model(table: dict[str, Any]) -> ModelConfig:
    table = dict(table)
    preset = table.pop("preset", "lite")
    presets = {"lite": ModelConfig.lite, "paper": ModelConfig.paper}
    if preset not in presets:
        raise ConfigError(f"model.preset must be one of {sorted(presets)}, got {preset!r}")
    base = presets[preset]().to_dict()
    unknown = sorted(set(table) - set(base))
    if unknown:
        raise ConfigError(f"unknown [model] keys: {', '.join(unknown)}")
    base.update(table)
    try:
        return ModelConfig.from_dict(base)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"[model]: {e}") from e


def load_run_config(path: str | Path | None, overrides: list[str] | None = None) -> RunConfig:
    """Read a TOML training config (or defaults when ``path`` is None) plus overrides."""
    raw: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"config file not found: {p}")
        try:
            raw = tomllib.loads(p.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise ConfigError(f"{p}: not valid TOML: {e}") from e
    unknown = sorted(set(raw) - {"model", "train"})
    if unknown:
        raise ConfigError(
            f"unknown config tables: {', '.join(unknown)} (expected [model], [train])"
        )
    raw = apply_overrides(raw, overrides or [])
    return RunConfig(
        model=_build_model(raw.get("model", {})), train=_build_train(raw.get("train", {}))
    )
