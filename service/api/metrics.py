"""Prometheus metrics of GET /metrics.

Requests are counted here, in the gateway (a pure ASGI middleware: it adds microseconds, not a task per request).
Jobs by state, queue depth, live workers and stage durations are read from the job store at scrape time, so every
gateway replica shows the whole deployment, whichever worker on whichever host ran the jobs.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator

from prometheus_client import CollectorRegistry, Counter, Histogram
from prometheus_client.core import GaugeMetricFamily, HistogramMetricFamily, Metric
from prometheus_client.registry import Collector
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.jobs import Jobs
from service.schemas import JobStatus

log = logging.getLogger(__name__)

LATENCY_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 10.0)


class JobCollector(Collector):
    def __init__(self, jobs: Jobs, heartbeat_max_age_s: float) -> None:
        self.jobs = jobs
        self.heartbeat_max_age_s = heartbeat_max_age_s

    def collect(self) -> Iterator[Metric]:
        try:
            counts = self.jobs.store.counts()
            stages = self.jobs.store.stage_stats()
            workers = self.jobs.store.live_workers(time.time(), self.heartbeat_max_age_s)
        except Exception:  # a scrape while the store is down shows only the request metrics
            log.warning("metrics: job store unavailable", exc_info=True)
            return
        active = GaugeMetricFamily("mate_jobs", "Jobs now queued or running.", labels=["state"])
        for status in (JobStatus.queued, JobStatus.running):
            active.add_metric([status.value], counts[status])
        yield active
        finished = GaugeMetricFamily(
            "mate_jobs_finished", "Jobs that ended, by final state (since the store began).", labels=["state"]
        )
        for status in (JobStatus.succeeded, JobStatus.failed, JobStatus.canceled):
            finished.add_metric([status.value], counts[status])
        yield finished
        yield GaugeMetricFamily("mate_queue_depth", "Jobs waiting for a worker.", value=counts[JobStatus.queued])
        live = GaugeMetricFamily("mate_workers", "Workers with a fresh heartbeat, by queue.", labels=["queue"])
        by_queue: dict[str, int] = {}
        for worker in workers:
            for queue in worker.queues:
                by_queue[queue] = by_queue.get(queue, 0) + 1
        for queue, n in sorted(by_queue.items()):
            live.add_metric([queue], n)
        yield live
        hist = HistogramMetricFamily(
            "mate_stage_duration_seconds", "Time jobs spent in each stage, on all workers.", labels=["stage"]
        )
        for stage, stats in stages.items():
            buckets = [(str(bound), float(n)) for bound, n in stats.buckets] + [("+Inf", float(stats.count))]
            hist.add_metric([stage], buckets, sum_value=stats.total_s)
        yield hist


class Metrics:
    """The gateway's registry: request metrics plus the job collector."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        self.requests = Counter(
            "mate_http_requests", "HTTP requests by route and status.", ["method", "route", "status"],
            registry=self.registry,
        )  # fmt: skip
        self.latency = Histogram(
            "mate_http_request_duration_seconds", "Time to answer, by route.", ["method", "route"],
            buckets=LATENCY_BUCKETS, registry=self.registry,
        )  # fmt: skip

    def watch_jobs(self, jobs: Jobs, heartbeat_max_age_s: float) -> None:
        self.registry.register(JobCollector(jobs, heartbeat_max_age_s))


class MetricsMiddleware:
    """Counts every HTTP request by its route template (never the raw path: ids would explode the label set)."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = 500

        async def send_and_watch(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, send_and_watch)
        finally:
            route = scope.get("route")
            template = getattr(route, "path", None) or "unmatched"
            method = scope.get("method", "GET")
            self.metrics.requests.labels(method, template, str(status)).inc()
            self.metrics.latency.labels(method, template).observe(time.perf_counter() - started)
