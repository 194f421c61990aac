"""The plant hosted in the companion's process, behind an in-memory MAVLink pipe.

The pipe changes where the plant runs, not what it does: the same options
fly the same frames and commands as ``ffb-sitl --lockstep`` over UDP, down to
the last bit of every sample.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from companion.commands.demo import run_scenario
from companion.runtime.config import FailsafeConfig, LoopConfig
from companion.runtime.plant_host import plant_host
from companion.runtime.plant_process import PlantOptions, PlantProcess
from mavlink_defs import connect, memory

pytestmark = pytest.mark.slow

#: Every model error and link fault the plant has, so all of its paths are crossed.
IMPAIRED = (
    "--frame-datagram",
    "--sensor-noise",
    "0.002,0.01,0.001,0.005",
    "--link-loss",
    "0.05,0.03",
    "--link-delay-frames",
    "1",
)


def _fly(vehicle: str, in_process: bool, extra: tuple[str, ...], seconds: float):
    cfg = LoopConfig(
        vehicle=vehicle,
        duration_s=seconds,
        lockstep=True,
        failsafe=FailsafeConfig(state_timeout_s=5.0),
    )
    return run_scenario(
        cfg,
        uncertainty="paper",
        disturbance="paper",
        seed=11,
        label="pipe",
        plant_extra=extra,
        in_process=in_process,
    )


def _same_flight(a, b) -> None:
    assert a.log is not None and b.log is not None
    for name in ("t", "reference", "output", "nominal", "actuators"):
        assert np.array_equal(getattr(a.log, name), getattr(b.log, name)), name
    for key in ("channels", "actuators", "failsafe_events", "link"):
        assert a.summary[key] == b.summary[key], key
    assert a.summary["loop"]["steps"] == b.summary["loop"]["steps"]


@pytest.mark.parametrize(
    "vehicle, extra, seconds",
    [("trirotor", IMPAIRED, 3.0), ("quadrotor", ("--frame-datagram",), 2.0)],
)
def test_in_process_flight_is_the_udp_flight_bit_for_bit(
    vehicle: str, extra: tuple[str, ...], seconds: float
) -> None:
    over_udp = _fly(vehicle, False, extra, seconds)
    in_memory = _fly(vehicle, True, extra, seconds)
    frames = round(seconds * 250) + 1
    assert 0.9 * frames <= in_memory.summary["loop"]["steps"] <= frames  # lost frames: fewer
    _same_flight(in_memory, over_udp)
    assert not memory._PIPES  # both ends closed with the run


#: Model errors and sensor noise on a perfect link: the short way's command goes straight
#: into the model (no link impairment to pass through).
NOISY = ("--frame-datagram", "--sensor-noise", "0.002,0.01,0.001,0.005")


@pytest.mark.parametrize("extra", [IMPAIRED, NOISY], ids=["impaired", "perfect-link"])
def test_awaited_command_short_way_flies_the_general_path_bit_for_bit(
    monkeypatch: pytest.MonkeyPatch, extra: tuple[str, ...]
) -> None:
    """The plant's lockstep short way for the awaited command changes nothing of a flight
    with every model error (and every link fault), and is taken for nearly every command."""
    from sitl_plant import protocol

    taken = []
    take = protocol.AwaitedCommand.take

    def counted(self, data, awaited_us):
        got = take(self, data, awaited_us)
        taken.append(got)
        return got

    monkeypatch.setattr(protocol.AwaitedCommand, "take", counted)
    short = _fly("trirotor", True, extra, 2.0)
    # always the general way
    monkeypatch.setattr(protocol.AwaitedCommand, "take", lambda self, data, awaited_us: False)
    general = _fly("trirotor", True, extra, 2.0)
    _same_flight(short, general)
    assert short.summary["link"] == general.summary["link"]
    assert len(taken) >= 450 and sum(taken) >= 0.95 * len(taken)


def test_in_process_host_refuses_what_it_cannot_run() -> None:
    host = plant_host("memory")
    with pytest.raises(ValueError, match="ffb-sitl options refused: .*no-such-vehicle"):
        host(["--vehicle", "no-such-vehicle", "--lockstep", "--mavlink", "memin:x"])
    with pytest.raises(ValueError, match="lockstep only"):
        host(["--mavlink", "memin:x"])
    with pytest.raises(ValueError, match="listens on a memory pipe"):
        host(["--lockstep", "--mavlink", "udpin:127.0.0.1:0"])
    with pytest.raises(ValueError, match="lockstep only"):
        PlantProcess(PlantOptions(lockstep=False), in_process=True)
    refused = PlantProcess(PlantOptions(lockstep=True, extra=["--link-loss", "2"]), in_process=True)
    with pytest.raises(
        RuntimeError, match="in-process plant did not start: loss_command must be a probability"
    ):
        refused.start()
    with pytest.raises(LookupError, match="no in-process plant host 'nope'"):
        plant_host("nope")
    assert not memory._PIPES


def test_in_process_plant_resends_when_a_command_is_refused() -> None:
    """A refused command gets no answer; the waiting companion gets the frame again."""
    name = memory.new_pipe_name()
    plant = plant_host("memory")(["--lockstep", "--mavlink", f"memin:{name}", "--frame-datagram"])
    companion = connect(f"memout:{name}", 255, 191)
    try:
        companion.mav.heartbeat_send(18, 8, 0, 0, 0)  # heard: the first frame comes at once
        sent = list(companion.inbox)
        companion.inbox.clear()
        frame = max(sent, key=len)  # HEARTBEAT, FFB_PLANT_STATUS and the state frame
        assert plant.frames == 1
        bad = plant.server.counters.problems()
        companion.write(b"\xfd\x09junk")  # not a command: counted, not answered
        assert plant.server.counters.problems() != bad and plant.frames == 1
        received = list(companion.inbox)
        companion.inbox.clear()
        assert all(len(d) != len(frame) for d in received)  # no frame: a STATUSTEXT
        deadline = time.monotonic() + 5.0
        while plant.frames == 1 and time.monotonic() < deadline:
            if companion.select(0.05):  # the companion waits: the plant re-sends every 0.5 s
                received.append(companion.recv())
        assert plant.frames == 2 and plant.server.k == 0  # sent again; plant time has not moved
        again = [d for d in received if len(d) == len(frame)]
        # the same three messages (only their MAVLink sequence numbers move on)
        assert len(again) == 1 and _without_seq(again[0]) == _without_seq(frame)
    finally:
        companion.close()
        plant.close()
    assert not memory._PIPES


def _without_seq(datagram: bytes) -> bytes:
    """A datagram of unsigned MAVLink 2 messages with each message's sequence byte and
    checksum (which covers it) zeroed."""
    out, i = bytearray(datagram), 0
    while i < len(out):
        assert out[i] == 0xFD
        end = i + 12 + out[i + 1]  # 10 header bytes, the payload, 2 checksum bytes
        out[i + 4] = out[end - 2] = out[end - 1] = 0
        i = end
    return bytes(out)


def test_runs_one_after_another_leave_no_objects_behind() -> None:
    """A campaign worker flies run after run in one process: each run's loop freezes the
    collector at its start and unfreezes it at its end, so nothing a run leaves behind is
    kept frozen (uncollectable) for the rest of the process (before: about 23 objects a run)."""
    import gc

    def objects_after_a_run(seed: int) -> int:
        cfg = LoopConfig(
            vehicle="quadrotor",
            duration_s=0.5,
            lockstep=True,
            record=False,
            failsafe=FailsafeConfig(state_timeout_s=5.0),
        )
        run_scenario(
            cfg, uncertainty="none", disturbance="none", seed=seed, label="again", in_process=True
        )
        assert gc.get_freeze_count() == 0, "the run left the collector frozen"
        gc.collect()
        return len(gc.get_objects())

    counts = [objects_after_a_run(seed) for seed in range(10)]
    assert counts[-1] - counts[2] < 50, counts
