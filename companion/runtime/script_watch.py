"""Whether the ArduPilot Lua script that applies the companion's commands still runs.

On the ``ardupilot_lua`` output the companion's commands reach ArduPilot's outputs only
through the exported script (``ffb export ardupilot-lua``). The script sends its counters
every second (NAMED_VALUE_FLOAT ``ffb_upd`` and others, ``REPORT_MS`` in its config block).
When the script stops (a Lua error ends it and ArduPilot says ``Lua: ...`` in a
STATUSTEXT; scripting disabled; the script removed), ArduPilot takes the outputs back once
the script's output timeout has run out: that is the vehicle's failsafe, on ArduPilot's
side (the outputs back at their ArduPilot functions: the motor library, or the centre of a
two-sided output's range), and nothing the companion sends changes it. The companion must
not fly on as if it still drove the vehicle without saying so.

While the script counts as lost the companion is in a failsafe of its own
(:meth:`ScriptWatch.withhold`): it sends the release (all controls NaN) at the loop rate
instead of its commands, so that a script that starts again (restarted scripting, a
rebooted ArduPilot) takes up no command of a controller whose outputs went nowhere; when
the script reports again the controller restarts from the state
(:meth:`ScriptWatch.take_restart`) and its commands go out again. The summary counts the
losses (``script_losses``) and the steps sent as the release (``script_withheld_steps``).

:class:`ScriptWatch` turns what the link heard into notices for the loop (which logs them,
sends them to the vehicle as STATUSTEXT, publishes them as telemetry events and counts the
losses in the run summary):

* ``script_error``: a STATUSTEXT from ArduPilot's scripting (``Lua:``) that names the
  script: the script has stopped now;
* ``script_silent``: no report for :data:`SILENT_AFTER_S` after one was heard;
* ``script_not_heard``: no report at all within :data:`SILENT_AFTER_S` of the first check
  (the script not running: ``SCR_ENABLE``, the file in ``APM/scripts``, its heap);
* ``script_back``: a report again after a loss (a restarted script or ArduPilot).

Pure: the caller gives the times (s, any one monotonic clock) and the texts.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

#: The script's counter whose reports say it runs (one a second).
REPORT_NAME = "ffb_upd"
#: Seconds without a report after which the script counts as stopped: three and a half of
#: its one-second reports, so that one or two lost on the link do not count.
SILENT_AFTER_S = 3.5
#: What names the script in ArduPilot's scripting messages (its file name's stem).
SCRIPT_STEM = "ffb_actuators"
#: What the companion does while the script is lost (said with the loss).
WITHHELD = "The companion sends the release, not its commands, until the script reports again"


@dataclass(frozen=True)
class ScriptNotice:
    """A change in what the companion knows of the script: ``kind`` (module docstring) and a
    sentence for the operator."""

    kind: str
    detail: str


class ScriptWatch:
    """The script's liveness from its reports and ArduPilot's scripting messages.

    Args:
        silent_after_s: seconds without a report that make the script count as stopped.
        script_stem: the script's file name stem, as ArduPilot's ``Lua:`` messages name it.
    """

    def __init__(
        self, silent_after_s: float = SILENT_AFTER_S, script_stem: str = SCRIPT_STEM
    ) -> None:
        if not silent_after_s > 0:
            raise ValueError(f"silent_after_s must be positive, got {silent_after_s}")
        self.silent_after_s = float(silent_after_s)
        self.script_stem = script_stem
        #: times the script was found stopped (errors and silences)
        self.losses = 0
        #: the script counts as stopped now
        self.lost = False
        #: control steps whose command was withheld (the release sent) while lost
        self.withheld = 0
        self._started_at: float | None = None
        self._lost_at = 0.0
        self._not_heard_said = False
        self._restart_due = False

    def check(
        self, now: float, last_report_at: float | None, texts: Iterable[tuple[int, str]] = ()
    ) -> list[ScriptNotice]:
        """The notices at ``now`` (s), given when the script's last report was received
        (``None``: never) and the vehicle's STATUSTEXTs ``(severity, text)`` since the last
        check."""
        notices: list[ScriptNotice] = []
        if self._started_at is None:
            self._started_at = now
        for _, text in texts:
            if text.startswith("Lua:") and self.script_stem in text and not self.lost:
                self._lose(now)
                notices.append(
                    ScriptNotice(
                        "script_error",
                        f"ArduPilot script stopped ({text}): commands no longer reach the "
                        f"outputs; ArduPilot has them after the script's output timeout. {WITHHELD}",
                    )
                )
        if self.lost:
            if last_report_at is not None and last_report_at > self._lost_at:
                self.lost = False
                self._restart_due = True
                notices.append(
                    ScriptNotice(
                        "script_back",
                        "ArduPilot script reporting again: the controller restarts from the "
                        "state and drives the outputs",
                    )
                )
            return notices
        if last_report_at is None:
            if not self._not_heard_said and now - self._started_at > self.silent_after_s:
                self._not_heard_said = True
                notices.append(
                    ScriptNotice(
                        "script_not_heard",
                        f"no report from the ArduPilot script in {self.silent_after_s:g} s: "
                        "is it running (SCR_ENABLE, the file in APM/scripts, its heap)? "
                        "Commands reach the outputs only through it",
                    )
                )
        elif now - last_report_at > self.silent_after_s:
            self._lose(now)
            notices.append(
                ScriptNotice(
                    "script_silent",
                    f"ArduPilot script silent for {now - last_report_at:.1f} s: commands no "
                    "longer reach the outputs; ArduPilot has them after the script's output "
                    f"timeout. {WITHHELD}",
                )
            )
        return notices

    def withhold(self) -> bool:
        """Whether this control step's command is withheld (the release sent instead):
        while the script counts as lost. Counts the withheld steps."""
        if self.lost:
            self.withheld += 1
        return self.lost

    def take_restart(self) -> bool:
        """True once after the script came back: the controller is to restart from the state
        (its commands went nowhere while the script was lost)."""
        due, self._restart_due = self._restart_due, False
        return due

    def _lose(self, now: float) -> None:
        self.lost = True
        self.losses += 1
        self._lost_at = now
