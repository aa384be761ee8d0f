"""Prometheus metrics of one app, in its own :class:`~prometheus_client.CollectorRegistry`.

A registry per app keeps several apps in one process (tests) from colliding. Exposed at ``/metrics``:

==================================  =========  ===================================================
metric                              type       labels
==================================  =========  ===================================================
``mtpgo_requests_total``            counter    ``route``, ``method``, ``status``
``mtpgo_request_duration_seconds``  histogram  ``route``
``mtpgo_queue_wait_seconds``        histogram  ``model``: enqueue -> start of its batch
``mtpgo_inference_seconds``         histogram  ``model``: one graph batch
``mtpgo_batch_agents``              histogram  ``model``: agents per graph batch
``mtpgo_batch_scenes``              histogram  ``model``: scenes per graph batch
``mtpgo_queue_depth``               gauge      ``model``: work items waiting
``mtpgo_models_loaded``             gauge      ``backend``
``mtpgo_errors_total``              counter    ``code``: 5xx answers by error code (``queue_full``, ...)
==================================  =========  ===================================================
"""

from __future__ import annotations

from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    generate_latest,
)

__all__ = ["CONTENT_TYPE_LATEST", "ServiceMetrics"]

_LATENCY_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)
_SIZE_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024, 2048)


class ServiceMetrics:
    """The metric families of one app."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.requests = Counter(
            "mtpgo_requests", "HTTP requests by route and status.", ["route", "method", "status"], registry=r
        )
        self.request_seconds = Histogram(
            "mtpgo_request_duration_seconds",
            "HTTP request latency.",
            ["route"],
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.queue_seconds = Histogram(
            "mtpgo_queue_wait_seconds",
            "Wait from enqueue to batch start.",
            ["model"],
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.inference_seconds = Histogram(
            "mtpgo_inference_seconds",
            "Time of one graph batch.",
            ["model"],
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.batch_agents = Histogram(
            "mtpgo_batch_agents", "Agents per graph batch.", ["model"], buckets=_SIZE_BUCKETS, registry=r
        )
        self.batch_scenes = Histogram(
            "mtpgo_batch_scenes", "Scenes per graph batch.", ["model"], buckets=_SIZE_BUCKETS, registry=r
        )
        self.queue_depth = Gauge("mtpgo_queue_depth", "Work items waiting per model.", ["model"], registry=r)
        self.models_loaded = Gauge(
            "mtpgo_models_loaded", "Models loaded per backend.", ["backend"], registry=r
        )
        self.errors = Counter("mtpgo_errors", "Server-side error answers by code.", ["code"], registry=r)

    def render(self) -> bytes:
        """The text exposition format of every metric."""
        return generate_latest(self.registry)
