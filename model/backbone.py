"""ResNet18 with output stride 16, written with torchvision's module names.

Read top to bottom like torchvision's ``models/resnet.py``: helpers, the block, the
network. Attribute names (``conv1``, ``bn1``, ``layer1.0.conv1``, ``layer2.0.downsample.0``
...) are state-dict keys: with ``base_width=64`` a torchvision ``resnet18`` state dict,
minus ``fc.*``, loads with ``strict=True``.

Output stride 16 (paper Section IV-A): ``layer4`` keeps stride 1 and dilates its 3x3
convolutions by 2 instead, as torchvision's ``replace_stride_with_dilation=[F, F, T]``
does (the first block of the dilated stage keeps the previous dilation, 1, so its
receptive field grows like the strided original). Parameter shapes are unchanged, so
ImageNet weights still apply.
"""

from __future__ import annotations

from torch import Tensor, nn


def conv3x3(in_ch: int, out_ch: int, stride: int = 1, dilation: int = 1) -> nn.Conv2d:
    return nn.Conv2d(
        in_ch, out_ch, 3, stride=stride, padding=dilation, dilation=dilation, bias=False
    )


def conv1x1(in_ch: int, out_ch: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_ch, out_ch, 1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with a residual connection (torchvision's ``BasicBlock``)."""

    expansion = 1

    def __init__(
        self,
        in_ch: int,
        out_ch: int,
        stride: int = 1,
        downsample: nn.Module | None = None,
        dilation: int = 1,
    ) -> None:
        super().__init__()
        self.conv1 = conv3x3(in_ch, out_ch, stride, dilation)
        self.bn1 = nn.BatchNorm2d(out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = conv3x3(out_ch, out_ch, 1, dilation)
        self.bn2 = nn.BatchNorm2d(out_ch)
        self.downsample = downsample

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18(nn.Module):
    """ResNet18 feature extractor at output stride 16.

    Input ``(B, 3, H, W)`` (already normalised), output T ``(B, 8*base_width, H/16, W/16)``;
    with ``base_width=64`` and 384x256 input T is ``(B, 512, 16, 24)``. No ``avgpool``/``fc``.
    """

    def __init__(self, base_width: int = 64) -> None:
        super().__init__()
        if isinstance(base_width, bool) or not isinstance(base_width, int) or base_width <= 0:
            raise ValueError(f"base_width must be a positive int, got {base_width!r}")
        self.base_width = base_width
        w = base_width
        self._in_ch = w
        self._dilation = 1
        self.conv1 = nn.Conv2d(3, w, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(w)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self.layer1 = self._make_layer(w, 2)
        self.layer2 = self._make_layer(2 * w, 2, stride=2)
        self.layer3 = self._make_layer(4 * w, 2, stride=2)
        self.layer4 = self._make_layer(8 * w, 2, stride=2, dilate=True)
        self.out_channels = 8 * w
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        # Zero-init the last BN of each block (torchvision's zero_init_residual): every
        # block starts as identity, which trains faster from scratch.
        for m in self.modules():
            if isinstance(m, BasicBlock):
                nn.init.zeros_(m.bn2.weight)

    def _make_layer(
        self, out_ch: int, blocks: int, stride: int = 1, dilate: bool = False
    ) -> nn.Sequential:
        previous_dilation = self._dilation
        if dilate:
            self._dilation *= stride
            stride = 1
        downsample = None
        if stride != 1 or self._in_ch != out_ch:
            downsample = nn.Sequential(conv1x1(self._in_ch, out_ch, stride), nn.BatchNorm2d(out_ch))
        layers = [BasicBlock(self._in_ch, out_ch, stride, downsample, previous_dilation)]
        self._in_ch = out_ch
        layers += [BasicBlock(out_ch, out_ch, dilation=self._dilation) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def stages(self) -> list[nn.Module]:
        """The stem and ``layer1``-``layer4``, input to output (the units that
        ``model.finetune`` freezes)."""
        stem = nn.ModuleList([self.conv1, self.bn1])
        return [stem, self.layer1, self.layer2, self.layer3, self.layer4]

    @property
    def stride4(self) -> nn.Module:
        """The module whose output is the stride-4 feature map (the dense decoder's input)."""
        return self.layer1

    @property
    def stride4_channels(self) -> int:
        return self.base_width

    def forward(self, x: Tensor) -> Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))  # (B, w, H/4, W/4)
        x = self.layer1(x)  # (B, w, H/4, W/4)
        x = self.layer2(x)  # (B, 2w, H/8, W/8)
        x = self.layer3(x)  # (B, 4w, H/16, W/16)
        return self.layer4(x)  # (B, 8w, H/16, W/16): stride 1, dilation 2

    def load_torchvision_state_dict(self, state_dict: dict[str, Tensor]) -> None:
        """Load a torchvision ``resnet18`` state dict (its ``fc.*`` keys are dropped).

        Raises ``RuntimeError`` (from ``load_state_dict(strict=True)``) on any other
        mismatch, e.g. when ``base_width != 64``.
        """
        sd = {k: v for k, v in state_dict.items() if not k.startswith("fc.")}
        self.load_state_dict(sd, strict=True)


__all__ = ["BasicBlock", "ResNet18", "conv1x1", "conv3x3"]
