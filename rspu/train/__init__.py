"""Training the footprint detector (needs the [train] extra: PyTorch, onnx)."""
