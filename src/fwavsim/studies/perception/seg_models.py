"""The segmentation networks of the seed paper's Table I, built without downloaded weights:
U-Net, DeepLabV3+ and PSPNet on a ResNet-34 encoder (the encoder, decoders and heads of
segmentation-models-pytorch's defaults), and SegFormer-B2 from ``transformers``.

Why hand-written: segmentation-models-pytorch and timm import torchvision, and PyPI's
torchvision 0.28 is a CUDA build that does not load against the CPU torch wheel these
machines hold ("operator torchvision::nms does not exist"); docs/perception.md. The
ResNet-34 here is He et al.'s (BasicBlocks 3-4-6-3, widths 64-512), so that the
decoders see the features they were designed for. SegFormer-B2 is
``transformers.SegformerForSemanticSegmentation`` with the B2 configuration (depths
3-4-6-3, hidden sizes 64-128-320-512, decoder 768), which needs no torchvision.

Every model maps a normalised image batch (b, 3, h, w) to class logits (b, classes, h, w);
:class:`Padded` pads inputs to a multiple of 32 px (reflect) and crops the logits back.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

MODELS = ("unet", "deeplabv3plus", "pspnet", "segformer-b2")
LABELS = {
    "unet": "U-Net",
    "deeplabv3plus": "DeepLabV3+",
    "pspnet": "PSPNet",
    "segformer-b2": "SegFormer-B2",
}


def _conv_bn_relu(cin: int, cout: int, k: int = 3, dilation: int = 1) -> nn.Sequential:
    pad = dilation * (k // 2)
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, padding=pad, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class BasicBlock(nn.Module):
    """ResNet's two 3 x 3 convolutions with a residual connection."""

    def __init__(self, cin: int, cout: int, stride: int = 1, dilation: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(
            cin, cout, 3, stride, padding=dilation, dilation=dilation, bias=False
        )
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=dilation, dilation=dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.down = None
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout)
            )

    def forward(self, x):
        """Two 3 x 3 convolutions with batch norm of ``x``, plus its shortcut, through a ReLU."""
        out = F.relu(self.bn1(self.conv1(x)), inplace=True)
        out = self.bn2(self.conv2(out))
        return F.relu(out + (x if self.down is None else self.down(x)), inplace=True)


class ResNet34Encoder(nn.Module):
    """ResNet-34 features at strides 2, 4, 8, 16, 32 (channels 64, 64, 128, 256, 512);
    with ``output_stride`` 16 the last stage is dilated instead of strided (DeepLabV3+).
    ``depth`` < 5 stops after that many stages (PSPNet uses 3: stride 8)."""

    channels = (64, 64, 128, 256, 512)

    def __init__(self, output_stride: int = 32, depth: int = 5):
        super().__init__()
        self.depth = depth
        self.stem = nn.Sequential(
            nn.Conv2d(3, 64, 7, 2, 3, bias=False), nn.BatchNorm2d(64), nn.ReLU(inplace=True)
        )
        self.pool = nn.MaxPool2d(3, 2, 1)
        stages, cin = [], 64
        for i, (n, cout) in enumerate(zip((3, 4, 6, 3), (64, 128, 256, 512), strict=True)):
            if i + 2 > depth:
                break
            stride = 1 if i == 0 else 2
            dilation = 1
            if output_stride == 16 and i == 3:
                stride, dilation = 1, 2
            blocks = [BasicBlock(cin, cout, stride, dilation)]
            blocks += [BasicBlock(cout, cout, 1, dilation) for _ in range(n - 1)]
            stages.append(nn.Sequential(*blocks))
            cin = cout
        self.stages = nn.ModuleList(stages)

    def forward(self, x) -> list[torch.Tensor]:
        """The stem's and each stage's feature maps of ``x``, finest first."""
        x = self.stem(x)
        feats = [x]
        x = self.pool(x)
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        return feats


class UNet(nn.Module):
    """U-Net: the ResNet-34 encoder, five decoder blocks (256, 128, 64, 32, 16 channels),
    each upsampling x 2 and fusing the encoder feature of that scale."""

    def __init__(self, n_classes: int, widths=(256, 128, 64, 32, 16)):
        super().__init__()
        self.encoder = ResNet34Encoder()
        skips = (256, 128, 64, 64, 0)  # layer3, layer2, layer1, stem, none
        blocks, cin = [], 512
        for skip, cout in zip(skips, widths, strict=True):
            blocks.append(nn.Sequential(_conv_bn_relu(cin + skip, cout), _conv_bn_relu(cout, cout)))
            cin = cout
        self.blocks = nn.ModuleList(blocks)
        self.head = nn.Conv2d(widths[-1], n_classes, 3, padding=1)

    def forward(self, x):
        """Class logits (batch, classes, h, w) of images ``x`` (batch, 3, h, w)."""
        f = self.encoder(x)
        skips = [f[3], f[2], f[1], f[0], None]
        y = f[4]
        for block, skip in zip(self.blocks, skips, strict=True):
            y = F.interpolate(y, scale_factor=2, mode="nearest")
            if skip is not None:
                y = torch.cat([y, skip], dim=1)
            y = block(y)
        return self.head(y)


class _SeparableConv(nn.Sequential):
    def __init__(self, cin: int, cout: int, dilation: int = 1):
        super().__init__(
            nn.Conv2d(cin, cin, 3, padding=dilation, dilation=dilation, groups=cin, bias=False),
            nn.Conv2d(cin, cout, 1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
        )


class ASPP(nn.Module):
    """Atrous spatial pyramid pooling: a 1 x 1 branch, three dilated separable 3 x 3
    branches and an image-pooling branch, projected to ``cout``."""

    def __init__(self, cin: int, cout: int = 256, rates=(12, 24, 36)):
        super().__init__()
        self.branches = nn.ModuleList(
            [_conv_bn_relu(cin, cout, 1)] + [_SeparableConv(cin, cout, r) for r in rates]
        )
        self.pool = nn.Sequential(
            nn.AdaptiveAvgPool2d(1),
            nn.Conv2d(cin, cout, 1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
        )
        self.project = nn.Sequential(
            _conv_bn_relu(cout * (len(rates) + 2), cout, 1), nn.Dropout(0.5)
        )

    def forward(self, x):
        """The atrous branches and the image pooling of ``x``, concatenated and projected."""
        pooled = F.interpolate(
            self.pool(x), size=x.shape[-2:], mode="bilinear", align_corners=False
        )
        return self.project(torch.cat([b(x) for b in self.branches] + [pooled], dim=1))


class DeepLabV3Plus(nn.Module):
    """DeepLabV3+: the encoder at output stride 16, ASPP, and a decoder fusing the
    stride-4 features (reduced to 48 channels) before upsampling x 4."""

    def __init__(self, n_classes: int, width: int = 256):
        super().__init__()
        self.encoder = ResNet34Encoder(output_stride=16)
        self.aspp = nn.Sequential(ASPP(512, width), _SeparableConv(width, width))
        self.low = _conv_bn_relu(64, 48, 1)
        self.fuse = _SeparableConv(width + 48, width)
        self.head = nn.Conv2d(width, n_classes, 1)

    def forward(self, x):
        """Class logits (batch, classes, h, w) of images ``x`` (batch, 3, h, w)."""
        f = self.encoder(x)
        y = F.interpolate(
            self.aspp(f[4]), size=f[1].shape[-2:], mode="bilinear", align_corners=False
        )
        y = self.fuse(torch.cat([y, self.low(f[1])], dim=1))
        return F.interpolate(self.head(y), scale_factor=4, mode="bilinear", align_corners=False)


class PSPNet(nn.Module):
    """PSPNet: the encoder's first three stages (stride 8), pyramid pooling over 1, 2, 3
    and 6 bins, a 512-channel fusion, and upsampling x 8."""

    def __init__(self, n_classes: int, bins=(1, 2, 3, 6), width: int = 512):
        super().__init__()
        self.encoder = ResNet34Encoder(depth=3)
        cin = 128
        self.bins = bins
        # The 1 x 1 bin without batch norm (one value per channel and image), as smp's.
        self.stages = nn.ModuleList(
            [
                nn.Sequential(
                    nn.AdaptiveAvgPool2d(b),
                    _conv_bn_relu(cin, cin // len(bins), 1)
                    if b > 1
                    else nn.Sequential(nn.Conv2d(cin, cin // len(bins), 1), nn.ReLU(inplace=True)),
                )
                for b in bins
            ]
        )
        self.fuse = nn.Sequential(_conv_bn_relu(cin * 2, width, 1), nn.Dropout2d(0.2))
        self.head = nn.Conv2d(width, n_classes, 3, padding=1)

    def forward(self, x):
        """Class logits (batch, classes, h, w) of images ``x`` (batch, 3, h, w)."""
        f = self.encoder(x)[-1]
        pyramid = [
            F.interpolate(s(f), size=f.shape[-2:], mode="bilinear", align_corners=False)
            for s in self.stages
        ]
        y = self.head(self.fuse(torch.cat([f, *pyramid], dim=1)))
        return F.interpolate(y, scale_factor=8, mode="bilinear", align_corners=False)


class SegFormer(nn.Module):
    """SegFormer-B2 (``transformers``), its stride-4 logits upsampled to the input."""

    def __init__(self, n_classes: int):
        super().__init__()
        from transformers import SegformerConfig, SegformerForSemanticSegmentation

        cfg = SegformerConfig(
            depths=[3, 4, 6, 3],
            hidden_sizes=[64, 128, 320, 512],
            decoder_hidden_size=768,
            num_labels=n_classes,
        )
        self.net = SegformerForSemanticSegmentation(cfg)

    def forward(self, x):
        """Class logits (batch, classes, h, w) of images ``x`` (batch, 3, h, w), upsampled."""
        logits = self.net(pixel_values=x).logits
        return F.interpolate(logits, size=x.shape[-2:], mode="bilinear", align_corners=False)


class Padded(nn.Module):
    """``model`` on inputs reflect-padded to a multiple of ``multiple`` px, its logits
    cropped back to the input size."""

    def __init__(self, model: nn.Module, multiple: int = 32):
        super().__init__()
        self.model, self.multiple = model, multiple

    def forward(self, x):
        """The model's logits of ``x`` (batch, 3, h, w), padded and cropped back to (h, w)."""
        h, w = x.shape[-2:]
        ph, pw = -h % self.multiple, -w % self.multiple
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph), mode="reflect" if min(h, w) > max(ph, pw) else "replicate")
        return self.model(x)[..., :h, :w]


def build(name: str, n_classes: int) -> nn.Module:
    """Model ``name`` (one of :data:`MODELS`) for ``n_classes``, randomly initialised from
    torch's current seed, behind :class:`Padded`."""
    makers = {
        "unet": UNet,
        "deeplabv3plus": DeepLabV3Plus,
        "pspnet": PSPNet,
        "segformer-b2": SegFormer,
    }
    if name not in makers:
        raise ValueError(f"unknown model {name!r}: one of {', '.join(MODELS)}")
    return Padded(makers[name](n_classes))
