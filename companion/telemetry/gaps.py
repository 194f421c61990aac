"""Exact sequence-gap accounting per (vehicle, topic). Pure: no I/O, no clocks.

Every telemetry payload carries ``seq`` = 0, 1, 2, ... per vehicle and topic
(:mod:`companion.telemetry.schema`). A missing number is a lost message; the
tracker lists each run of missing numbers as an inclusive ``(first, last)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class SeqTrack:
    """Counts and gaps of one stream of sequence numbers.

    Attributes:
        count: messages seen.
        first: first sequence number seen (messages before it were sent
            before the subscriber started; they are not counted as gaps).
        last: highest sequence number seen.
        gaps: inclusive ranges ``(a, b)`` of numbers never seen, in order.
        out_of_order: messages whose number was not above ``last``
            (duplicates or reordering; Zenoh's reliable transport gives none).
    """

    count: int = 0
    first: int | None = None
    last: int | None = None
    gaps: list[tuple[int, int]] = field(default_factory=list)
    out_of_order: int = 0

    def add(self, seq: int) -> None:
        """Account for one received sequence number."""
        self.count += 1
        if self.last is None:
            self.first = self.last = seq
            return
        if seq > self.last + 1:
            self.gaps.append((self.last + 1, seq - 1))
        elif seq <= self.last:
            self.out_of_order += 1
            return
        self.last = seq

    @property
    def missing(self) -> int:
        """Number of messages in the gaps."""
        return sum(b - a + 1 for a, b in self.gaps)

    def describe_gaps(self, limit: int = 10) -> str:
        """``"none"`` or e.g. ``"3 missing: 100-102"`` (at most ``limit`` ranges)."""
        if not self.gaps:
            return "none"
        ranges = [f"{a}" if a == b else f"{a}-{b}" for a, b in self.gaps[:limit]]
        more = f", ... ({len(self.gaps) - limit} more ranges)" if len(self.gaps) > limit else ""
        return f"{self.missing} missing: {', '.join(ranges)}{more}"


class GapTracker:
    """:class:`SeqTrack` per ``(vehicle_id, topic)``."""

    def __init__(self) -> None:
        self.tracks: dict[tuple[str, str], SeqTrack] = {}

    def add(self, vehicle_id: str, topic: str, seq: int) -> SeqTrack:
        """Account for one message; returns its stream's track."""
        tr = self.tracks.get((vehicle_id, topic))
        if tr is None:
            tr = self.tracks[(vehicle_id, topic)] = SeqTrack()
        tr.add(seq)
        return tr

    @property
    def total(self) -> int:
        """Messages seen on all streams."""
        return sum(t.count for t in self.tracks.values())

    @property
    def total_missing(self) -> int:
        """Messages missing on all streams."""
        return sum(t.missing for t in self.tracks.values())

    def vehicles(self) -> list[str]:
        """Vehicle ids seen, sorted."""
        return sorted({v for v, _ in self.tracks})

    def report(self) -> str:
        """Per-vehicle, per-topic table: count, sequence range, gaps."""
        lines = []
        for vid in self.vehicles():
            lines.append(f"vehicle {vid}:")
            for (v, topic), tr in sorted(self.tracks.items()):
                if v != vid:
                    continue
                extra = f", {tr.out_of_order} out of order" if tr.out_of_order else ""
                lines.append(
                    f"  {topic:<10} {tr.count:>8} messages  seq {tr.first}..{tr.last}  gaps: {tr.describe_gaps()}{extra}"
                )
        lines.append(f"total: {self.total} messages, {self.total_missing} missing")
        return "\n".join(lines)
