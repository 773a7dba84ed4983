"""The smallest ONNX files, written by hand (protobuf wire format; no onnx package): one Conv of
a chosen number of input/output channels and stride, for testing how a model that is not the
described one is refused."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _key(field: int, wire: int) -> bytes:
    return _varint(field << 3 | wire)


def _int(field: int, v: int) -> bytes:
    return _key(field, 0) + _varint(v)


def _bytes(field: int, v: bytes) -> bytes:
    return _key(field, 2) + _varint(len(v)) + v


def _str(field: int, s: str) -> bytes:
    return _bytes(field, s.encode())


def _value_info(name: str, shape: list[int]) -> bytes:
    dims = b"".join(_bytes(1, _int(1, d)) for d in shape)  # TensorShapeProto.dim.dim_value
    tensor = _int(1, 1) + _bytes(2, dims)  # elem_type FLOAT, shape
    return _str(1, name) + _bytes(2, _bytes(1, tensor))  # ValueInfoProto.type.tensor_type


def conv_model(in_ch: int, out_ch: int, size: int, stride: int = 4) -> bytes:
    """(1, in_ch, size, size) -> Conv (kernel = stride = ``stride``) -> (1, out_ch, size/stride,
    size/stride), weights 0.01."""
    w = np.full((out_ch, in_ch, stride, stride), 0.01, np.float32)
    init = (b"".join(_int(1, d) for d in w.shape) + _int(2, 1) + _str(8, "w")
            + _bytes(9, w.tobytes()))  # TensorProto dims, data_type, name, raw_data
    ints = b"".join(_int(8, stride) for _ in range(2))
    attrs = (_bytes(5, _str(1, "strides") + ints + _int(20, 7))  # type INTS
             + _bytes(5, _str(1, "kernel_shape") + b"".join(_int(8, stride) for _ in range(2))
                      + _int(20, 7)))
    node = _str(1, "x") + _str(1, "w") + _str(2, "y") + _str(4, "Conv") + attrs
    o = size // stride
    graph = (_bytes(1, node) + _str(2, "tiny") + _bytes(5, init)
             + _bytes(11, _value_info("x", [1, in_ch, size, size]))
             + _bytes(12, _value_info("y", [1, out_ch, o, o])))
    return _int(1, 7) + _bytes(7, graph) + _bytes(8, _int(2, 13))  # ir 7, graph, opset 13


def write_model(path: Path, data: bytes, size: int, outputs: int = 11, in_ch: int = 6) -> Path:
    """``data`` as ``path`` with a .json description that matches its checksum."""
    path.write_bytes(data)
    desc = {"format": "rspu.footprint/1", "input": [1, in_ch, size, size], "cell_m": 0.375,
            "outputs": outputs, "stride": 4, "classes": ["car", "van", "truck", "bus"],
            "threshold": 0.5, "sha256": hashlib.sha256(data).hexdigest()}
    path.with_suffix(".json").write_text(json.dumps(desc))
    return path


