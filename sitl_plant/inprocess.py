"""The bundled plant hosted in the caller's process, behind an in-memory MAVLink pipe.

A lockstep plant only ever answers: a command arrives, the plant advances one
control period and publishes the next state frame. Hosted on a memory pipe
(:mod:`mavlink_defs.memory`, ``--mavlink memin:NAME``) it does exactly that
inside the companion's own send, so the closed loop runs in one thread of one
process: the same MAVLink bytes, the same receive checks
(:func:`sitl_plant.protocol.receive`), the same physics and link impairment as
``ffb-sitl --lockstep`` over UDP, without sockets, system calls or a second
process. Plant time, every frame and every command are identical to the UDP
run (tested).

The companion never imports this module: it finds it by the ``memory`` entry of
the ``ffb.plant_hosts`` entry-point group, as it finds ``ffb-sitl`` by name.

    plant = InProcessPlant(["--vehicle", "trirotor", "--lockstep",
                            "--mavlink", "memin:run-1", ...])   # ffb-sitl options
    # the companion connects with "memout:run-1" and flies; then
    plant.close()
"""

from __future__ import annotations

import contextlib
import io
import time
from collections.abc import Sequence

from mavlink_defs import memory
from sitl_plant.cli import build_parser, configs_from_args
from sitl_plant.server import PlantServer


class InProcessPlant:
    """One lockstep plant on the listening end of a memory pipe; :meth:`close` ends it.

    Args:
        argv: ``ffb-sitl`` options; ``--lockstep`` and ``--mavlink memin:NAME`` are required.

    Raises:
        ValueError: options ``ffb-sitl`` refuses (the message is its own), a plant
            that is not lockstep, or a connection that is not ``memin:NAME``.
    """

    def __init__(self, argv: Sequence[str]) -> None:
        parser = build_parser()
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err):
                args = parser.parse_args(list(argv))
        except SystemExit:
            lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
            why = lines[-1] if lines else "see ffb-sitl --help"  # argparse's "ffb-sitl: error: ..."
            raise ValueError(f"ffb-sitl options refused: {why}") from None
        plant_cfg, server_cfg = configs_from_args(args)
        if not server_cfg.lockstep:
            raise ValueError("an in-process plant runs in lockstep only: add --lockstep")
        if not server_cfg.connection.startswith(memory.LISTEN_PREFIX):
            raise ValueError(
                f"an in-process plant listens on a memory pipe ({memory.LISTEN_PREFIX}NAME), "
                f"not {server_cfg.connection!r}"
            )
        self.server = PlantServer(plant_cfg, server_cfg)
        conn = self.server.link.conn
        assert isinstance(conn, memory.MemoryConnection)
        conn.on_receive = self._on_receive
        conn.on_idle = self._on_idle
        self.connection = memory.CONNECT_PREFIX + server_cfg.connection[len(memory.LISTEN_PREFIX) :]
        self.busy_s = 0.0  # time (s) spent answering, in the caller's thread
        self._started = False
        self._closed = False

    def _on_receive(self) -> None:
        """A datagram arrived: check it; the first one starts the run, a command is answered."""
        if self._closed:
            return
        t0 = time.perf_counter()  # not process_time: a system call on some machines
        server = self.server
        if self._started:  # the run is on: answer the awaited command
            server.lockstep_step()
        else:
            server.receive_waiting()
            server.housekeeping()
            if not server.done():  # the companion was heard: the run begins (as wait_for_companion)
                self._started = True
                server.lockstep_begin()
        self.busy_s += time.perf_counter() - t0

    def _on_idle(self, timeout_s: float) -> None:
        """The companion waits and nothing came: re-send the frame every ``resend_s`` (wall s)."""
        server = self.server
        if self._closed or not self._started or server.done():
            return
        server.housekeeping()
        server.lockstep_resend_if_due()

    @property
    def frames(self) -> int:
        """State frames published so far."""
        return self.server.counters.frames

    def close(self) -> None:
        """Log the counters and close the pipe end (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.server.finish(self.busy_s)


__all__ = ["InProcessPlant"]
