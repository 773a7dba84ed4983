"""The learned footprint detector: road-plane grid, network backends, decode, the pipeline stage."""
