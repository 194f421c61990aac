"""The real-time trainer loop under a 10x flood of foreign and junk MAVLink into the companion's port.

The lighter version of ``bench/bench_load.py`` (which prints the deadline and
latency figures for both vehicles over 30 s): 5 s, trainer, flood at
10 x 750 = 7,500 datagrams/s from a separate process (``bench/bench_flood.py``),
loopback only, bounded in time (4 s) and count. Timing is not asserted beyond
a loose deadline-miss bound (see the test's docstring).
"""

from __future__ import annotations

import pytest

from bench.bench_flood import FloodConfig, stream_parse_counts
from bench.bench_load import run_loaded

pytestmark = pytest.mark.timeout(90)


def test_flood_at_ten_times_the_state_rate_is_counted_and_the_loop_keeps_its_deadlines():
    """Bounds, with the flood's own report (``sent``, ``by_kind``) and the kernel's drop counter:

    * The link counted at least 90 % of the foreign frames that can have been
      parsed: ``rx_foreign >= 0.9 * f * (foreign sent - socket drops)``, where
      ``f`` (about 0.74) is the fraction of foreign frames that pymavlink's own
      parser gets out of the flood's datagram sequence fed back to back
      (``stream_parse_counts``): pymavlink keeps one parse buffer across UDP
      datagrams, so a truncated or over-long junk frame swallows the start of
      the next datagram. The plant's datagrams interleaved with the flood and
      the drops move this by a few per cent (measured: 1.01 f); all drops are
      charged to the foreign frames (conservative).
    * The flood really ran: >= 90 % of its 7,500/s target over its 4 s.
    * Deadline misses < 5 % of the plant's frames, not < 1 %: the target
      (< 1 %, met in bench/bench_load.py: 0.05 % on this host) is a timing
      figure, and this test runs three busy processes (plant, companion,
      flooder) on a shared 2-core machine, where an unloaded real-time run
      has been seen at 5 % while other test suites ran. A flood that starved
      the loop (e.g. an unbounded receive drain) would miss most deadlines.
    * The loop kept stepping: >= 70 % of the plant's frames were answered
      (frames lost to swallowed datagrams are at most 1 - f = 26 %; measured
      8.5 %).
    """
    seconds, multiple, seed = 5.0, 10.0, 0
    run = run_loaded("quadrotor", seconds, multiple, seed)
    flood = run.flood
    assert flood is not None and flood["send_errors"] == 0, flood
    assert flood["achieved_rate_hz"] >= 0.9 * multiple * 750 and flood["elapsed_s"] >= 3.9, flood
    ref = stream_parse_counts(FloodConfig(port=run.local_port, multiple=multiple, seed=seed))
    f = ref["parsed_foreign"] / ref["sent_foreign"]
    assert 0.5 < f <= 1.0  # the reference itself is sane (independent of the link under test)
    drops = run.socket_drops or 0
    foreign_arrived = flood["by_kind"]["foreign"] - drops
    counted = run.counters.get("rx_foreign", run.counters["rx_rejected"])
    assert counted >= 0.9 * f * foreign_arrived, (counted, f, flood["by_kind"], drops)
    assert counted <= flood["by_kind"]["foreign"]  # nothing else is foreign on this loopback link
    assert run.miss_pct < 5.0, (run.deadline_misses, run.frames_expected)
    assert run.steps >= 0.7 * run.frames_expected, (run.steps, run.frames_expected)
