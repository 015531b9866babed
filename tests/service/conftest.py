"""Fixtures: an app with a real worker pool, driven through httpx (Starlette's TestClient)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.settings import Settings


def make_client(**settings) -> TestClient:
    """A TestClient of an app with these settings (use as a context manager)."""
    base = {"workers": 2, "compute_timeout_s": 30.0}
    return TestClient(create_app(Settings(_env_file=None, **{**base, **settings})),
                      raise_server_exceptions=False)


@pytest.fixture(scope="session")
def client() -> Iterator[TestClient]:
    """The default app (open, default limits), its pool started once for the session."""
    with make_client() as c:
        yield c
