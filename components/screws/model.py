"""An Xception-style classifier for screw / not-screw crops, in plain torch.

Chollet's Xception (CVPR 2017) in miniature: an entry flow that halves the resolution through
blocks of depthwise-separable convolutions with strided 1x1 residual links, a middle flow of
identity-residual blocks of three separable convolutions, and an exit flow that widens, pools
globally and classifies; the first convolution is strided, as in Xception. Widths and depths are
cut to what 32x32 crops of an 8 px screw head need (0.16 M parameters, ~8 MFLOP a crop) so that it
trains on two CPU cores in minutes; timm and torchvision are
not usable beside this torch build, so it is written here.
"""
from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

CLASSES = ("not_screw", "screw")
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


class SeparableConv(nn.Sequential):
    """Depthwise 3x3 then pointwise 1x1, then batch norm (Xception's building block)."""

    def __init__(self, cin: int, cout: int):
        super().__init__(nn.Conv2d(cin, cin, 3, padding=1, groups=cin, bias=False),
                         nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout))


class DownBlock(nn.Module):
    """Entry / exit flow block: ReLU-SepConv twice, max-pool by 2, plus a strided 1x1 shortcut."""

    def __init__(self, cin: int, cout: int, relu_first: bool = True):
        super().__init__()
        self.body = nn.Sequential(nn.ReLU() if relu_first else nn.Identity(), SeparableConv(cin, cout),
                                  nn.ReLU(), SeparableConv(cout, cout), nn.MaxPool2d(3, 2, padding=1))
        self.skip = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=2, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        return self.body(x) + self.skip(x)


class MiddleBlock(nn.Module):
    """Middle flow block: three ReLU-SepConv with an identity shortcut."""

    def __init__(self, width: int):
        super().__init__()
        self.body = nn.Sequential(*[m for _ in range(3) for m in (nn.ReLU(), SeparableConv(width, width))])

    def forward(self, x):
        return self.body(x) + x


class XceptionMini(nn.Module):
    def __init__(self, widths: tuple[int, int, int, int] = (16, 32, 64, 96), middle_blocks: int = 2,
                 exit_width: int = 128, classes: int = len(CLASSES)):
        super().__init__()
        w0, w1, w2, w3 = widths
        self.entry = nn.Sequential(
            nn.Conv2d(3, w0, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(w0), nn.ReLU(),  # 32 -> 16
            nn.Conv2d(w0, w1, 3, padding=1, bias=False), nn.BatchNorm2d(w1), nn.ReLU(),
            DownBlock(w1, w2, relu_first=False),  # 16 -> 8
            DownBlock(w2, w3))  # 8 -> 4
        self.middle = nn.Sequential(*[MiddleBlock(w3) for _ in range(middle_blocks)])
        self.exit = nn.Sequential(DownBlock(w3, exit_width),  # 4 -> 2
                                  SeparableConv(exit_width, exit_width), nn.ReLU(),
                                  nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Dropout(0.2),
                                  nn.Linear(exit_width, classes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(n, 3, 32, 32) standardised crops -> (n, classes) logits."""
        return self.exit(self.middle(self.entry(x)))


def load(path: Path = WEIGHTS_DIR / "screw_cnn.pt") -> XceptionMini:
    """The shipped (or a trained) classifier, in eval mode."""
    model = XceptionMini()
    model.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
    return model.eval()
