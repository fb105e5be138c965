"""Everything that turns loop samples into estimates and alerts: the stream monitor of one run
(:mod:`.stream`: estimator + detectors, per sample), the station core that checks the bus's
messages and decides what to publish (:mod:`.station`), and the bank that advances many
stations' monitors in one compiled call (:mod:`.bank`). No zenoh here: the monitor node
(:mod:`hoid_fsim.nodes.monitor`) only moves bytes."""

from .stream import Monitor, MonitorSpec, monitor_factory, parse_nk

__all__ = ["Monitor", "MonitorSpec", "monitor_factory", "parse_nk"]
