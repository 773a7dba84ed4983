"""Traffic-engineering analytics from the tracks: presence calls per zone (like loop detector
cards), queues per approach and lane, turning-movement counts in bins.

Everything works on the road plane in metres (footprints from the tracks or the ground truth),
never on the image: ``layout`` (zones, approaches, lanes), ``presence``, ``queues``, ``counts``,
``engine`` (all three per batch: the live unit, ``rspu counts`` and ``rspu eval --analytics`` run
it), ``export`` (CSV and JSON), ``suggest`` (a draft layout from where vehicles travel and stop).
"""
