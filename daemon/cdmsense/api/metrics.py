"""Prometheus metrics, read from the services' own counters at scrape time (no globals)."""

from __future__ import annotations

from collections.abc import Callable, Iterator

from prometheus_client import CollectorRegistry
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from cdmsense.rig.link import LinkCounters
from cdmsense.service import ClientCounts, Services

_COUNTER_HELP = {
    "lines_good": "protocol lines received and understood",
    "samples": "samples received",
    "bad_crc": "lines dropped for a CRC mismatch",
    "unparseable": "lines dropped as unparseable",
    "seq_gaps": "gaps in the sample sequence",
    "samples_missed": "samples missing in sequence gaps",
    "reconnects": "reconnections after a lost link",
    "connects": "successful connections",
    "commands_sent": "commands sent to the firmware",
    "command_errors": "commands the firmware refused",
    "command_timeouts": "commands with no ACK or DONE in time",
    "device_events": "EVT lines from the firmware",
    "firmware_resets": "firmware restarts seen while connected",
    "resets_counts_kept": "EVT RESET whose detail ends in _KEPT: the actuator counts kept",
    "resets_counts_restarted": "EVT RESET without _KEPT: the actuator counts restarted at 0",
}


class ServicesCollector(Collector):
    def __init__(self, services: Services, clients: Callable[[], ClientCounts]) -> None:
        self._services = services
        self._clients = clients

    def collect(self) -> Iterator[Metric]:
        rig = self._services.rig
        for name in LinkCounters.__slots__:
            family = CounterMetricFamily(f"cdmsense_rig_{name}", _COUNTER_HELP.get(name, name))
            family.add_metric([], float(getattr(rig.counters, name)))
            yield family
        connected = GaugeMetricFamily("cdmsense_rig_connected", "1 when the rig link is up")
        connected.add_metric([], 1.0 if rig.connected else 0.0)
        yield connected
        yield from _estop_metrics(self._services)
        clients = GaugeMetricFamily("cdmsense_event_clients", "connected /ws/events clients")
        clients.add_metric([], float(self._clients().events))
        yield clients
        if self._services.camera is not None:
            yield from self._services.camera.collect_metrics()
        yield from self._services.estimator.collect_metrics()


def _estop_metrics(services: Services) -> Iterator[Metric]:
    latch = services.estop
    engagement = latch.engagement
    latched = GaugeMetricFamily("cdmsense_estop_latched",
                                "1 while the e-stop is latched (the daemon is estopped)")
    latched.add_metric([], 1.0 if engagement is not None else 0.0)
    yield latched
    since = GaugeMetricFamily("cdmsense_estop_latched_since_seconds",
                              "unix time the e-stop latched (0 when not latched)",
                              labels=["source"])
    if engagement is not None:
        since.add_metric([engagement.source], engagement.at)
    yield since
    engaged = CounterMetricFamily("cdmsense_estop_engaged", "times the e-stop latched, by source",
                                  labels=["source"])
    for source, count in latch.engaged_total.items():
        engaged.add_metric([source], float(count))
    yield engaged
    resets = CounterMetricFamily("cdmsense_estop_resets", "e-stop resets")
    resets.add_metric([], float(latch.resets_total))
    yield resets
    stops = CounterMetricFamily("cdmsense_estop_stop_requests",
                                "POST /api/rig/stop requests, by what became of them",
                                labels=["outcome"])
    for outcome, count in latch.stop_requests.items():
        stops.add_metric([outcome], float(count))
    yield stops


def build_registry(services: Services, clients: Callable[[], ClientCounts]) -> CollectorRegistry:
    registry = CollectorRegistry(auto_describe=False)
    registry.register(ServicesCollector(services, clients))
    return registry
