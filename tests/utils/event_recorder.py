"""A telemetry stand-in for closed-loop tests: keeps every ``events`` publication."""

from __future__ import annotations


class EventRecorder:
    """Telemetry stand-in: ``events`` holds every ``events`` publication as a dict of its
    fields (kind, detail, count) plus ``t``, the plant time (s) it was published at."""

    def __init__(self) -> None:
        self.events: list[dict] = []

    def publish(self, topic: str, plant_time_s: float, **fields) -> None:
        if topic == "events":
            self.events.append(dict(fields, t=plant_time_s))

    def serve_design(self, summary: dict) -> None:
        pass

    def close(self) -> None:
        pass

    def kinds(self) -> list[str]:
        """The ``kind`` of every event, in order."""
        return [e["kind"] for e in self.events]
