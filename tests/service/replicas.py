"""Two API replicas on one PostgreSQL job store, and many jobs spread over them: what the
replica test (tests/service/test_jobs_replicas.py) and benchmarks/bench_replicas.py share.
"""

from __future__ import annotations

import os
import re
import signal
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import orjson

from tests.service.meshes import sheet
from tests.service.procs import Service, until

JSON = {"Content-Type": "application/json"}
FINAL = ("succeeded", "failed", "cancelled")


def body(k: int, **options) -> bytes:
    """A JSON request of a k x k sheet (2 (k - 1)^2 faces)."""
    vertices, faces = sheet(k)
    return orjson.dumps({"vertices": vertices, "faces": faces, **options},
                        option=orjson.OPT_SERIALIZE_NUMPY)


def completions(service: Service, outcome: str = "ok") -> int:
    """Jobs this replica's runner ended with ``outcome`` (its ``/metrics`` counter): ``ok``
    run to success, ``superseded`` run to the end after another replica took it over."""
    text = service.client.get("/metrics").text
    found = re.search(r'flatten_async_jobs_finished_total\{outcome="%s"\} ([0-9.e+]+)'
                      % re.escape(outcome), text)
    return int(float(found.group(1))) if found else 0


def submit_held_by(a: Service, b: Service, payload: bytes,
                   held: Callable[[str], bool]) -> str:
    """Submit ``payload`` to ``a`` while ``b`` is paused (SIGSTOP), so that the job is
    surely ``a``'s: returns its id once ``held(job id)`` is true (``b`` continued)."""
    os.kill(b.process.pid, signal.SIGSTOP)
    try:
        r = a.client.post("/v1/jobs", content=payload, headers=JSON)
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        until(lambda: held(job_id), 60, "the job held by A")
    finally:
        os.kill(b.process.pid, signal.SIGCONT)
    return job_id


@dataclass
class Spread:
    """What became of ``jobs`` jobs submitted round-robin to the replicas."""

    jobs: int
    submitted_to: list[int]  # per replica
    completed_by: list[int]  # per replica (its runner's success counter)
    states: dict[str, dict]  # job id -> its final status document
    submit_s: float  # first submission to the last 202
    total_s: float  # first submission to the last job final

    @property
    def lost(self) -> int:
        """Accepted jobs that did not succeed."""
        return sum(s["status"] != "succeeded" for s in self.states.values())

    @property
    def run_twice(self) -> int:
        """Completions beyond one per job (a job run to the end by two replicas)."""
        return sum(self.completed_by) - self.jobs

    @property
    def claimed_twice(self) -> int:
        return sum(s["attempts"] != 1 for s in self.states.values())


def spread_jobs(services: list[Service], jobs: int, k: int = 4, clients: int = 8,
                limit_s: float = 600.0) -> Spread:
    """Submit ``jobs`` small jobs (a k x k sheet each, from ``clients`` threads, job i to
    replica i mod n), wait until every one is final (read on another replica than the one
    that took it), and count who ran what."""
    payload = body(k, n_v=8, relax_time_limit="none")
    before = [completions(s) for s in services]
    t0 = time.monotonic()

    def submit(i: int) -> tuple[int, str]:
        service = services[i % len(services)]
        r = service.client.post("/v1/jobs", content=payload, headers=JSON)
        assert r.status_code == 202, r.text
        return i % len(services), r.json()["id"]

    with ThreadPoolExecutor(clients) as pool:
        accepted = list(pool.map(submit, range(jobs)))
    submit_s = time.monotonic() - t0
    states: dict[str, dict] = {}

    def all_final() -> bool:
        for where, job_id in accepted:
            if job_id in states:
                continue
            reader = services[(where + 1) % len(services)]
            state = reader.client.get(f"/v1/jobs/{job_id}").json()
            if state["status"] not in FINAL:
                return False
            states[job_id] = state
        return True

    until(all_final, limit_s, f"{jobs} jobs final")
    total_s = time.monotonic() - t0
    return Spread(jobs=jobs,
                  submitted_to=[sum(w == n for w, _ in accepted) for n in range(len(services))],
                  completed_by=[completions(s) - b for s, b in zip(services, before, strict=True)],
                  states=states, submit_s=submit_s, total_s=total_s)
