"""One module per ``rspu`` command: each has ``add_arguments(parser)`` and ``main(args) -> int``
and calls the libraries (rspu.pipeline, rspu.sim, rspu.eval, rspu.service, ...); no command
imports another."""
