"""Telemetry over Eclipse Zenoh: schema, non-blocking publisher, recorder, monitor.

* :mod:`companion.telemetry.schema` - keys, topics, fields (units, frames), encoding.
* :mod:`companion.telemetry.config` - :class:`TelemetryConfig` and the Zenoh session.
* :mod:`companion.telemetry.bus` - :class:`TelemetryBus` / :class:`NullTelemetry`.
* :mod:`companion.telemetry.gaps` - exact sequence-gap accounting.
* :mod:`companion.telemetry.recorder` - MCAP recorder and reader (truncation tolerant).
* :mod:`companion.telemetry.monitor` - live per-vehicle view.
* :mod:`companion.telemetry.runlog_mcap` - MCAP recording to :class:`companion.runlog.RunLog`.
"""
