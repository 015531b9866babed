"""Fixtures: the app in-process (Starlette's TestClient handed to the client as its
httpx.Client) and a real uvicorn service on a loopback port."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from tests.service.procs import Service


@pytest.fixture
def app_client(client) -> TestClient:
    """The default app with a real worker pool, in this process (the session's
    ``client``, tests.conftest)."""
    return client


@pytest.fixture(scope="module")
def service(tmp_path_factory) -> Iterator[Service]:
    """``uvicorn --factory service.app:create_app`` on 127.0.0.1, two workers."""
    server = Service(workers=2, data_dir=tmp_path_factory.mktemp("client-data"))
    yield server
    server.kill()
