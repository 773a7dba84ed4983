"""One CPM stream: generation rules + encoder, fed one TrackBatch per frame."""

from __future__ import annotations

from dataclasses import dataclass

from ..messages import TrackBatch
from .cpm import CpmEncoder, CpmMessage
from .rules import CpmGenerator, GenerationRules


@dataclass
class CpmStats:
    messages: int = 0
    objects: int = 0
    bytes: int = 0
    events: int = 0


class CpmStream:
    def __init__(self, encoder: CpmEncoder, rules: GenerationRules = GenerationRules()) -> None:
        self.encoder = encoder
        self.generator = CpmGenerator(rules)
        self.stats = CpmStats()

    @classmethod
    def for_site(cls, site, station_id: int, max_message_bytes: int = 1100,
                 region_radius_m: float = 60.0, reference_confidence_m: float | None = None,
                 rules: GenerationRules = GenerationRules()) -> "CpmStream":
        enc = CpmEncoder(station_id=station_id, latitude=site.latitude, longitude=site.longitude,
                         altitude_m=site.altitude_m, max_message_bytes=max_message_bytes,
                         region_radius_m=region_radius_m,
                         reference_confidence_m=reference_confidence_m)
        return cls(enc, rules)

    @classmethod
    def from_config(cls, site, v2x) -> "CpmStream":
        """From ``[site]`` and ``[v2x]`` (rspu.config.SiteConfig, V2xConfig)."""
        stream = cls.for_site(site, v2x.station_id, max_message_bytes=v2x.max_message_bytes,
                              region_radius_m=v2x.region_radius_m,
                              reference_confidence_m=v2x.reference_confidence_m or None)
        stream.encoder.classification = v2x.classification
        return stream

    def feed(self, batch: TrackBatch) -> list[CpmMessage]:
        """The CPMs (segments of one generation event) for this frame; [] when none is due."""
        sel = self.generator.select(batch.capture_ns / 1e9, batch.objects)
        if sel is None:
            return []
        msgs = self.encoder.encode(batch.capture_ns, sel.objects, total_objects=sel.total,
                                   sensor_info=sel.sensor_info)
        if msgs:
            self.stats.events += 1
            self.stats.messages += len(msgs)
            self.stats.objects += sum(m.objects for m in msgs)
            self.stats.bytes += sum(len(m.data) for m in msgs)
        return msgs


class CpmHexWriter:
    """``rspu replay --cpm FILE``: the CPMs of a processed video, one hex line per message.

    Replay runs faster (or slower) than the camera, so the generation rules and referenceTime use
    the video's clock: the first frame's capture time + seq / fps. The bytes are what ``rspu run``
    would publish for frames arriving at that rate.
    """

    def __init__(self, path: str, stream: CpmStream, fps: float) -> None:
        self.stream, self.fps = stream, float(fps)
        from ..io.atomic import AtomicFile

        self._f = AtomicFile(path)  # renamed over ``path`` only by close(commit=True)
        self._t0: int | None = None

    def feed(self, batch: TrackBatch) -> int:
        if self._t0 is None:
            self._t0 = batch.capture_ns - int(round(batch.seq * 1e9 / self.fps))
        clocked = TrackBatch(schema=batch.schema, site=batch.site, seq=batch.seq,
                             capture_ns=self._t0 + int(round(batch.seq * 1e9 / self.fps)),
                             publish_ns=batch.publish_ns, objects=batch.objects)
        msgs = self.stream.feed(clocked)
        for m in msgs:
            self._f.write((m.data.hex() + "\n").encode())
        return len(msgs)

    def close(self, commit: bool = True) -> None:
        """Replace the file with what was written (``commit``), or leave the old one."""
        if commit:
            self._f.commit()
        else:
            self._f.discard()
