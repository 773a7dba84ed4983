"""The live service (``rspu run``): ingest, the vision worker and its supervision, health,
publishing on Zenoh, Prometheus metrics, logs. Wiring lives in ``daemon.py``; the per-frame work
is ``rspu.pipeline``, run inside ``worker.py``'s process."""
