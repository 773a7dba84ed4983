"""``[worker]``: the vision worker process and its supervision."""

from __future__ import annotations

from typing import Annotated

from msgspec import Meta

from .base import NonNegInt, Pos, Section, doc


class WorkerConfig(Section):
    """The vision worker process and its supervision (rspu.service.supervisor)."""

    restart_budget: Annotated[NonNegInt, Meta(le=10_000),
                              doc("restarts allowed per restart_window_s")] = 5
    restart_window_s: Annotated[Pos, Meta(le=604_800.0),
                                doc("window of the restart budget")] = 300.0
    hang_timeout_s: Annotated[Pos, Meta(le=3600.0),
                              doc("no result for an in-flight frame this long = worker "
                                  "hung")] = 5.0
    heartbeat_timeout_s: Annotated[Annotated[float, Meta(ge=0.3, le=30.0)],
                                   doc("no heartbeat (sent every 0.2 s) this long and the process "
                                       "stopped = worker hung (silent but running: after "
                                       "hang_timeout_s)")] = 0.7
    ring_slots: Annotated[int, Meta(ge=2, le=64), doc("shared-memory frame slots")] = 4
    startup_timeout_s: Annotated[Pos, Meta(le=3600.0),
                                 doc("a new worker must report ready within this")] = 60.0
    slow_retry_s: Annotated[Pos, Meta(le=86_400.0),
                            doc("restart interval once the restart budget is spent")] = 60.0
    background_save_s: Annotated[Pos, Meta(le=86_400.0),
                                 doc("how often the worker's background is saved for "
                                     "restarts")] = 30.0
