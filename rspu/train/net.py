"""The footprint network (PyTorch; only ``rspu train`` imports it).

A small fully convolutional encoder (stride 16) with an FPN-style decoder back to stride 4 and
1x1 heads, CenterNet-style: per output cell a centre heatmap logit, class logits (car, van,
truck, bus), the centre's sub-cell offset, log length and width (metres) and the long axis
as (sin 2a, cos 2a) (a footprint's axis is 180-degree ambiguous). Plain 3x3 convolutions,
BatchNorm (folded into the convolutions on export) and ReLU, nearest upsampling and additions:
operators OpenCV's DNN module runs fast. The cost is set by the first layers' resolution, so
the stem goes to stride 4 in two strided convolutions.
"""

from __future__ import annotations

import torch
from torch import nn

from ..detector.layout import N_OUT, OUT_CLS, OUT_HEAT, OUT_HEIGHT


def _cbr(cin: int, cout: int, stride: int = 1, dil: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, padding=dil, dilation=dil, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


# extra 3x3 convolutions at stride 4, 8, 16 (after each downsampling one) and decoder
# convolutions at stride 4: the first shipped model's shape
DEPTH = (0, 1, 2, 1)


def _stage(first: nn.Module, rest: list[nn.Module]) -> nn.Module:
    """One module, or a Sequential when there is more than one (so the first shape's
    parameter names, and its checkpoints, stay as they were)."""
    return nn.Sequential(first, *rest) if rest else first


class FootprintNet(nn.Module):
    """``widths`` = (stride 2, stride 4, stride 8, stride 16) channels; ``head`` = the stride-4
    decoder width. Lateral 1x1 projections go down to the finer level's width, so the decoder's
    3x3 convolutions stay narrow where the resolution is high."""

    def __init__(self, in_ch: int = 6, widths: tuple[int, int, int, int] = (16, 32, 48, 96),
                 head: int = 32, depth: tuple[int, int, int, int] = DEPTH,
                 n_out: int = N_OUT) -> None:
        super().__init__()
        w0, w1, w2, w3 = widths
        d4, d8, d16, dec = depth
        self.config = {"in_ch": in_ch, "widths": list(widths), "head": head,
                       "depth": list(depth), "n_out": n_out}
        self.s2 = _cbr(in_ch, w0, 2)
        self.s4 = _stage(_cbr(w0, w1, 2), [_cbr(w1, w1) for _ in range(d4)])
        self.s8 = nn.Sequential(_cbr(w1, w2, 2), *[_cbr(w2, w2) for _ in range(d8)])
        # dilations 1, 2, 4, ...: the stride-16 context reaches a leaning bus' whole smear
        self.s16 = nn.Sequential(_cbr(w2, w3, 2),
                                 *[_cbr(w3, w3, dil=2 ** k) for k in range(d16)])
        self.lat16 = nn.Conv2d(w3, w2, 1)
        self.up8 = _cbr(w2, w2)
        self.lat8 = nn.Conv2d(w2, w1, 1)
        self.up4 = _stage(_cbr(w1, head), [_cbr(head, head) for _ in range(dec - 1)])
        self.out = nn.Conv2d(head, n_out, 1)
        with torch.no_grad():  # CenterNet's prior: few cells are centres
            self.out.bias.zero_()
            self.out.bias[OUT_HEAT] = -2.19
            self.out.bias[OUT_CLS] = 0.0
            if n_out > OUT_HEIGHT:  # heights start at a car's
                self.out.bias[OUT_HEIGHT] = 1.5

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f4 = self.s4(self.s2(x))
        f8 = self.s8(f4)
        f16 = self.s16(f8)
        u8 = self.up8(nn.functional.interpolate(self.lat16(f16), scale_factor=2.0,
                                                mode="nearest") + f8)
        u4 = self.up4(nn.functional.interpolate(self.lat8(u8), scale_factor=2.0,
                                                mode="nearest") + f4)
        return self.out(u4)


def build(config: dict) -> FootprintNet:
    return FootprintNet(int(config["in_ch"]), tuple(config["widths"]), int(config["head"]),
                        tuple(config.get("depth", DEPTH)), int(config.get("n_out", N_OUT)))
