"""The real PX4 SITL flying the plant: plant as its simulator, PX4, and a ground station.

:class:`Px4Rig` runs the plant's simulator server (:mod:`sitl_plant.backends.px4_simulator`)
in a thread on ``4560 + instance``, PX4 instance ``instance`` against it, and a pymavlink
ground station (system 255) on PX4's offboard link (PX4 sends to ``14540 + instance``),
with a reader thread recording what arrives and when each kind of message first came.
From :meth:`Px4Rig.start` to :meth:`Px4Rig.stop` the process's garbage collector sees
only the objects made since the start (``gc.freeze``), so that a full collection cannot
stand the lockstep simulation still (:mod:`tests.utils.collector`); :class:`GcPauses`
records the collections.
"""

from __future__ import annotations

import collections
import os
import queue
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

from sitl_plant.backends.px4_simulator import Px4SimulatorConfig, Px4SimulatorServer
from sitl_plant.plant import PlantConfig
from tests.utils.collector import GcPauses, freeze_collector, unfreeze_collector
from tests.utils.px4_sih import Px4Process

#: The rigs' PX4 instance: 1, or ``FFB_PX4_INSTANCE`` (a run beside a suite's PX4s).
INSTANCE = int(os.environ.get("FFB_PX4_INSTANCE", "1"))


class Px4Rig:
    """PX4 + plant + ground station, with what each saw.

    ``truth`` holds, per plant step: wall time, PX4's clock (us), the plant's pose in NED
    (x, y, z m; roll, pitch, yaw rad) and the normalised setpoints applied.
    """

    def __init__(
        self,
        plant: PlantConfig,
        autostart: int = 10016,
        airframes: dict[str, str] | None = None,
        instance: int = INSTANCE,
        zenoh_port: int = 7447,
        sessions: int | None = 1,
        speed: float | None = 1.0,
    ) -> None:
        self.instance = instance
        self.px4_system = instance + 1
        self.truth: list[tuple[float, int, tuple[float, ...], tuple[float, ...]]] = []
        #: per plant step: the CPU time (s) the rig's thread had used by then
        self.step_cpu: list[float] = []
        self.gc = GcPauses()
        self.server = Px4SimulatorServer(
            plant,
            Px4SimulatorConfig(port=4560 + instance, sessions=sessions, speed=speed),
            on_step=self._on_step,
        )
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.gcs = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{14540 + instance}", source_system=255, source_component=190
        )
        self.px4 = Px4Process(
            instance,
            env={"PX4_SYS_AUTOSTART": str(autostart), "PX4_SIM_HOST_ADDR": "127.0.0.1"},
            airframes=airframes,
            zenoh_port=zenoh_port,
        )
        self.connected_at: float | None = None
        self.messages: queue.Queue = queue.Queue()
        self.first_seen: dict[str, float] = {}
        #: PX4's HEARTBEATs: (monotonic time, base_mode, custom_mode)
        self.heartbeats: collections.deque[tuple[float, int, int]] = collections.deque(maxlen=5000)
        self._closing = threading.Event()
        self.reader = threading.Thread(target=self._read, daemon=True)

    def _on_step(self, t_us, readings, setpoints) -> None:
        if self.connected_at is None:
            self.connected_at = time.monotonic()
        plant = self.server.plant
        y = plant.spec.outputs(plant.x)
        pose_ned = (y[6], -y[7], -y[8], y[0], -y[1], -y[2])
        self.truth.append((time.monotonic(), t_us, pose_ned, tuple(setpoints)))
        self.step_cpu.append(time.thread_time())

    def latest_truth(self) -> tuple[float, ...]:
        """The plant's latest pose, NED: x, y, z (m), roll, pitch, yaw (rad)."""
        return self.truth[-1][2]

    def _read(self) -> None:
        """Every message into the queue; the first time each kind arrives (the first
        GLOBAL_POSITION_INT only once it holds a position). Sends the ground station's
        HEARTBEAT at 2 Hz once PX4 was heard (without it PX4 declares the link lost)."""
        last_hb = 0.0
        while not self._closing.is_set():
            now = time.monotonic()
            if now - last_hb >= 0.5 and self.first_seen:  # a ground station's heartbeat (2 Hz)
                last_hb = now
                self.gcs.mav.heartbeat_send(6, 8, 0, 0, 4)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
            m = self.gcs.recv_match(blocking=True, timeout=0.1)
            if m is None:
                continue
            kind = m.get_type()
            if kind == "GLOBAL_POSITION_INT" and m.lat == 0:
                kind = "GLOBAL_POSITION_INT (no position)"
            self.first_seen.setdefault(kind, time.monotonic())
            if kind == "HEARTBEAT" and m.get_srcSystem() == self.px4_system:
                self.heartbeats.append((time.monotonic(), int(m.base_mode), int(m.custom_mode)))
            self.messages.put(m)

    def recv(self, kinds: list[str], timeout: float):
        """The next message of one of ``kinds`` (others dropped), or None."""
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            try:
                m = self.messages.get(timeout=left)
            except queue.Empty:
                return None
            if m.get_type() in kinds:
                return m
        return None

    def command(self, command: int, *params: float, timeout: float = 1.0):
        """COMMAND_LONG to PX4; its COMMAND_ACK for that command, or None."""
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.gcs.mav.command_long_send(self.px4_system, 1, command, 0, *p)
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            ack = self.recv(["COMMAND_ACK"], left)
            if ack is not None and ack.command == command:
                return ack
        return None

    def arm(self, tries: int = 20):
        """Ask PX4 to arm until it accepts (its checks may still settle); the last ACK."""
        ack = None
        for _ in range(tries):
            ack = self.command(400, 1.0)
            if ack is not None and ack.result == 0:
                return ack
            time.sleep(0.5)
        return ack

    def armed(self, timeout: float = 3.0) -> bool | None:
        """Whether PX4's next HEARTBEAT says armed (None: no HEARTBEAT)."""
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            hb = self.recv(["HEARTBEAT"], left)
            if hb is not None and hb.get_srcSystem() == self.px4_system:
                return bool(hb.base_mode & 128)
        return None

    def start(self) -> Px4Rig:
        self.gc.install()
        freeze_collector()  # before PX4 starts: the one collection stalls nothing
        self.thread.start()
        self.reader.start()
        self.px4.start()
        return self

    def stop(self) -> None:
        self.server.stop.set()
        self.px4.stop()
        self.thread.join(5)
        self._closing.set()
        self.reader.join(5)
        self.gcs.close()
        self.gc.remove()
        unfreeze_collector()
