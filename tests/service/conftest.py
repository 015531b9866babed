"""Fixtures: an app with a real worker pool, driven through httpx (Starlette's TestClient)."""

from __future__ import annotations

import atexit
import shutil
import tempfile
from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.settings import Settings


def _data_dir() -> str:
    """A fresh data directory (job store), removed when the test session ends."""
    path = tempfile.mkdtemp(prefix="flatten-test-data-")
    atexit.register(shutil.rmtree, path, ignore_errors=True)
    return path


def make_client(**settings) -> TestClient:
    """A TestClient of an app with these settings (use as a context manager); its job
    store is in a fresh temporary directory unless ``data_dir`` is given."""
    base = {"workers": 2, "compute_timeout_s": 30.0, "data_dir": _data_dir()}
    return TestClient(create_app(Settings(_env_file=None, **{**base, **settings})),
                      raise_server_exceptions=False)


@pytest.fixture(scope="session")
def dask_cluster(tmp_path_factory):
    """A Dask cluster (a scheduler and two one-thread workers, tests.service.procs) for the
    session, up once both workers joined: the Dask, replica and reproducibility tests share
    it (a test that kills a worker waits until it is back)."""
    from tests.service.procs import DaskCluster, require_distributed, until

    distributed = require_distributed()
    cluster = DaskCluster(tmp_path_factory.mktemp("dask"), workers=2)
    try:
        with distributed.Client(cluster.address, timeout=60) as probe:
            until(lambda: len(probe.scheduler_info()["workers"]) == 2, 60, "two workers")
        yield cluster
    finally:
        cluster.stop()


@pytest.fixture(scope="session")
def postgres_server():
    """A PostgreSQL server for the session (tests.service.postgres); skipped without the
    binaries, failed instead under CI=true."""
    from tests.service.postgres import PostgresServer, require_postgres

    server = PostgresServer(require_postgres())
    yield server
    server.stop()


@pytest.fixture
def postgres_url(postgres_server) -> Iterator[str]:
    """The URL of a fresh, empty database on the session's server, dropped after."""
    url = postgres_server.database()
    yield url
    postgres_server.drop(url)
