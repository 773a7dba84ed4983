"""Scoring: ``inputs`` (ground truth and tracks as arrays), ``tracking`` (CLEAR-MOT, IDF1, ground
error, difficulty classes), ``pixels`` (CDnet masks), ``report`` (printed tables), ``plot`` (the
``rspu eval --plot`` figure), ``variants`` (the bench's named config variants), ``measure``
(oracles, steady state, suites: the library behind ``rspu bench``)."""
