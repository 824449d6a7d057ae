"""Configuration of :class:`model.network.EgoLaneNet`.

``ModelConfig.paper()`` is the network of the paper (Section IV-A): ResNet18 at output
stride 16 on a 384x256 input, T of 512 x 16 x 24, attention with 8 heads x 64.
``ModelConfig.lite()`` is a reduced network for a 2-core CPU (see its docstring for the
measured FLOPs).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

EvidenceActivation = Literal["relu", "softplus"]
_EVIDENCE = ("relu", "softplus")
BackboneName = Literal["resnet18", "efficientnet_lite0"]
BACKBONES = ("resnet18", "efficientnet_lite0")


@dataclass(frozen=True, slots=True)
class ModelConfig:
    """Arguments that rebuild an :class:`~model.network.EgoLaneNet` exactly.

    Sizes are in pixels (``input_width`` x ``input_height``, width:height must be 3:2 so
    the 3:2 centre crop of ``model.geometry`` resizes without distortion) and in channels.
    The backbone's feature map T has ``8 * base_width`` channels and spatial size
    ``input_height/16 x input_width/16`` (output stride 16), whichever the backbone.

    Attributes:
        input_width, input_height: model input in pixels (paper 384 x 256).
        num_classes: classes per head, M (paper 3).
        backbone: "resnet18" (the paper's, ``model.backbone``) or "efficientnet_lite0"
            (``model.efficientnet``: ImageNet weights ship in a registry wheel; its 1280
            head channels are projected to ``8 * base_width``).
        base_width: channels of ResNet18's first stage (64 = torchvision's resnet18);
            for EfficientNet-Lite0 it only sets T's width, ``8 * base_width``.
        attention_heads, head_dim: multi-head attention size (paper 8 x 64).
        context_dim: width of the context vector d = MLP(mean(T)).
        mlp_dim: hidden width of the evidence MLP (L1 in E = L2 GELU(L1 A V)).
        use_attention: False = the paper's "no attention" ablation (uniform attention,
            i.e. pooled features through the same MLP).
        use_vpl: False = no vanishing point/line head (the network returns a fixed
            "level horizon through the image centre" so output shapes stay stable).
        evidence: "relu" (the paper's max(0, .)) or "softplus" (smooth, never dead).
        dropout: dropout probability before L2 during training.
    """

    input_width: int = 384
    input_height: int = 256
    num_classes: int = 3
    backbone: BackboneName = "resnet18"
    base_width: int = 64
    attention_heads: int = 8
    head_dim: int = 64
    context_dim: int = 512
    mlp_dim: int = 512
    use_attention: bool = True
    use_vpl: bool = True
    evidence: EvidenceActivation = "relu"
    dropout: float = 0.1

    def __post_init__(self) -> None:
        ints = (
            "input_width",
            "input_height",
            "num_classes",
            "base_width",
            "attention_heads",
            "head_dim",
            "context_dim",
            "mlp_dim",
        )
        for name in ints:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"ModelConfig.{name} must be a positive int, got {value!r}")
        if self.input_width % 16 or self.input_height % 16:
            raise ValueError(
                "input_width and input_height must be multiples of 16 (output stride), "
                f"got {self.input_width}x{self.input_height}"
            )
        if self.input_width * 2 != self.input_height * 3:
            raise ValueError(
                f"input must be 3:2 (width:height), got {self.input_width}x{self.input_height}"
            )
        if self.num_classes < 2:
            raise ValueError(f"num_classes must be >= 2, got {self.num_classes}")
        for name in ("use_attention", "use_vpl"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ModelConfig.{name} must be a bool")
        if self.backbone not in BACKBONES:
            raise ValueError(f"backbone must be one of {BACKBONES}, got {self.backbone!r}")
        if self.evidence not in _EVIDENCE:
            raise ValueError(f"evidence must be one of {_EVIDENCE}, got {self.evidence!r}")
        if not isinstance(self.dropout, int | float) or not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout!r}")

    @property
    def feature_channels(self) -> int:
        """Channels of T (ResNet18's last stage, or EfficientNet's projection: 8 x base_width)."""
        return 8 * self.base_width

    @property
    def feature_size_hw(self) -> tuple[int, int]:
        """Spatial size of T, ``(H/16, W/16)``."""
        return self.input_height // 16, self.input_width // 16

    @property
    def attention_dim(self) -> int:
        return self.attention_heads * self.head_dim

    @classmethod
    def paper(cls, **overrides: Any) -> ModelConfig:
        """The paper's network: 384x256 input, T = 512 x 16 x 24, attention 8 x 64."""
        return dataclasses.replace(cls(), **overrides)

    @classmethod
    def lite(cls, **overrides: Any) -> ModelConfig:
        """Reduced network for a 2-core CPU.

        192x128 input, base_width 32 (T = 256 x 8 x 12), attention 8 heads x 32,
        context/MLP width 256. Counted with ``torch.utils.flop_counter.FlopCounterMode``
        (``lanenav bench model --config lite``; a multiply-add counts as 2 FLOPs):
        0.80 GFLOP per frame against 12.34 GFLOP for ``paper()`` (~15x less), 3.2 M
        parameters against 12.8 M. On the shared 2-core CPU a training step runs at about
        20-60 samples/s at batch 32 (load-dependent) and batch-1 inference takes 3-10 ms
        (figures and commands in ``docs/BENCHMARKS.md``).
        """
        base = cls(
            input_width=192,
            input_height=128,
            base_width=32,
            attention_heads=8,
            head_dim=32,
            context_dim=256,
            mlp_dim=256,
        )
        return dataclasses.replace(base, **overrides)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Rebuild from :meth:`to_dict`; unknown keys raise ``ValueError`` (no silent drop)."""
        if not isinstance(data, dict):
            raise ValueError(f"model config must be a dict, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown ModelConfig keys: {', '.join(unknown)}")
        return cls(**data)
