"""/healthz, /readyz and the Prometheus /metrics."""

from __future__ import annotations

import gc
import re

from service.schemas import SURF1_EXAMPLE
from tests.service.conftest import make_client


def _sample(text: str, name: str, labels: str = "") -> float:
    pattern = "^" + re.escape(name) + (re.escape("{" + labels + "}") if labels else "") + r" (\S+)"
    match = re.search(pattern, text, re.MULTILINE)
    return float(match.group(1)) if match else 0.0


def test_healthz_is_ok(client):
    assert client.get("/healthz").json() == {"status": "ok"}


def test_readyz_reports_the_pool(client):
    r = client.get("/readyz")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ready"
    assert body["workers"] == body["alive"] == 3  # 2 and the small-mesh lane's one
    assert body["max_jobs"] == 32  # 16 per worker by default


def test_metrics_count_requests_and_jobs(client):
    before = client.get("/metrics").text
    assert client.post("/v1/flatten", json=SURF1_EXAMPLE).status_code == 200
    assert client.post("/v1/flatten", json={"vertices": [], "faces": []}).status_code == 422
    r = client.get("/metrics")
    assert r.headers["content-type"].startswith("text/plain")
    after = r.text
    ok = 'method="POST",route="/v1/flatten",status="200"'
    assert _sample(after, "flatten_http_requests_total", ok) == \
        _sample(before, "flatten_http_requests_total", ok) + 1
    assert _sample(after, "flatten_jobs_total", 'outcome="ok"') == \
        _sample(before, "flatten_jobs_total", 'outcome="ok"') + 1
    assert _sample(after, "flatten_jobs_total", 'outcome="empty_mesh"') == \
        _sample(before, "flatten_jobs_total", 'outcome="empty_mesh"') + 1
    assert _sample(after, "flatten_http_request_duration_seconds_count",
                   'method="POST",route="/v1/flatten"') >= 2
    assert _sample(after, "flatten_queue_depth") == 0
    assert _sample(after, "flatten_workers_alive") == 3


def test_app_freezes_its_heap_while_it_serves_and_unfreezes_at_shutdown():
    gc.unfreeze()  # whatever an app of an earlier test froze
    with make_client() as c:
        assert c.get("/healthz").status_code == 200
        assert gc.get_freeze_count() > 0
    assert gc.get_freeze_count() == 0
