"""Scene interpreter: each region of changed pixels -> the vehicles (3D boxes and their
shadows) that best explain it, seeded by the tracker; lane field and sun direction learned
online. See :mod:`rspu.interpret.interpreter`."""
