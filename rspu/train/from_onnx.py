"""The shipped model's weights as a PyTorch network, read back from its ONNX file.

The package ships only ``footprint.onnx`` (the training run's ``checkpoint.pt`` stays in its
output folder). The export folds each BatchNorm into the convolution before it, so the ONNX
graph holds one weight and one bias per convolution, in the order the network runs them
(which is the order :class:`~rspu.train.net.FootprintNet` declares them). Each folded
convolution goes back into its ``Conv2d``; the BatchNorm after it becomes the identity plus
the folded bias (scale 1, running mean 0, running variance ``1 - eps``), so the network computes
exactly what the ONNX model does. Fine-tuning then keeps the BatchNorm statistics frozen
(``eval`` mode), as one does with small batches.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from .net import FootprintNet, build


def onnx_convs(path: Path) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """(weight, bias) of every Conv node of the ONNX graph, in graph order."""
    import onnx
    from onnx import numpy_helper

    m = onnx.load(str(path))
    init = {t.name: numpy_helper.to_array(t) for t in m.graph.initializer}
    for node in m.graph.node:  # constants folded into Constant nodes instead of initializers
        if node.op_type == "Constant" and node.attribute:
            init[node.output[0]] = numpy_helper.to_array(node.attribute[0].t)
    out = []
    for node in m.graph.node:
        if node.op_type != "Conv":
            continue
        w = init[node.input[1]]
        b = init[node.input[2]] if len(node.input) > 2 and node.input[2] else None
        out.append((w, b))
    return out


def load_onnx_weights(path: Path, network: dict) -> FootprintNet:
    """A :class:`FootprintNet` of the description's ``network`` shape computing what the ONNX
    model at ``path`` computes. Raises ValueError when the graph does not fit the shape."""
    model = build(network)
    convs = onnx_convs(Path(path))
    mods = list(model.modules())
    pairs: list[tuple[nn.Conv2d, nn.BatchNorm2d | None]] = []
    for i, m in enumerate(mods):
        if isinstance(m, nn.Conv2d):
            nxt = mods[i + 1] if i + 1 < len(mods) else None
            pairs.append((m, nxt if isinstance(nxt, nn.BatchNorm2d) else None))
    if len(pairs) != len(convs):
        raise ValueError(f"{path}: {len(convs)} convolutions, the network "
                         f"{network.get('widths')} has {len(pairs)}")
    with torch.no_grad():
        for (conv, bn), (w, b) in zip(pairs, convs):
            if tuple(conv.weight.shape) != w.shape:
                raise ValueError(f"{path}: a convolution of shape {w.shape} where the network "
                                 f"has {tuple(conv.weight.shape)}")
            conv.weight.copy_(torch.from_numpy(np.array(w)))
            bias = torch.from_numpy(np.array(b)) if b is not None else torch.zeros(w.shape[0])
            if bn is None:
                conv.bias.copy_(bias)
            else:
                bn.weight.fill_(1.0)
                bn.bias.copy_(bias)
                bn.running_mean.zero_()
                bn.running_var.fill_(1.0 - bn.eps)
    return model


def freeze_batchnorm(model: nn.Module) -> None:
    """BatchNorm layers in eval mode (statistics kept; their scale and shift still learn)."""
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.eval()
