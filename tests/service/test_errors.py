"""The code-to-status table and the problem+json shape."""

from __future__ import annotations

import logging

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from flatten_core.errors import ERROR_CLASSES, MeshError
from service.errors import (
    SERVICE_ERROR_CLASSES,
    STATUS_BY_CODE,
    code_for_field_errors,
    error_from_parts,
    install_handlers,
    problem_body,
    status_of,
)
from service.settings import Settings


def test_status_table_covers_every_core_and_service_code():
    assert set(ERROR_CLASSES) <= set(STATUS_BY_CODE)
    assert set(SERVICE_ERROR_CLASSES) <= set(STATUS_BY_CODE)


def test_status_table_matches_the_contract():
    for code, cls in ERROR_CLASSES.items():
        if issubclass(cls, MeshError):
            assert STATUS_BY_CODE[code] == 422, code
    expected = {"unsupported_format": 415, "unreadable_file": 400, "external_reference": 400,
                "invalid_option": 422, "body_too_large": 413, "mesh_too_large": 413,
                "unauthorized": 401, "overloaded": 503, "compute_timeout": 504,
                "worker_crashed": 500, "internal_error": 500}
    assert {c: STATUS_BY_CODE[c] for c in expected} == expected
    assert status_of("never_heard_of_it") == 500


def test_error_from_parts_rebuilds_class_and_details():
    exc = error_from_parts("mesh_closed", "no boundary", {"patch": 2})
    assert type(exc) is ERROR_CLASSES["mesh_closed"]
    assert (exc.code, exc.message, exc.details) == ("mesh_closed", "no boundary",
                                                    {"patch": 2})
    assert type(error_from_parts("overloaded", "full", {})) is SERVICE_ERROR_CLASSES[
        "overloaded"]
    unknown = error_from_parts("a_new_core_code", "new", {})
    assert unknown.code == "a_new_core_code"


def test_code_for_field_errors_names_the_core_code():
    assert code_for_field_errors([{"loc": ["body", "n_v", "int"]}]) == "invalid_option"
    assert code_for_field_errors([{"loc": ["body", "index_base"]}]) == "invalid_index_base"
    assert code_for_field_errors([{"loc": ["body", "faces", 3]}]) == "invalid_array_shape"
    assert code_for_field_errors([{"loc": ["query", "format"]}]) == "invalid_request"
    assert code_for_field_errors([]) == "invalid_request"
    # the first error naming a field decides; the first name in its loc is the field
    assert code_for_field_errors([{"loc": ["body"]}, {"loc": ["body", "index_base"]}]) \
        == "invalid_index_base"
    assert code_for_field_errors([{"loc": ["body", "index_base", "int"]}]) \
        == "invalid_index_base"
    assert code_for_field_errors([{"loc": ["body", "faces", 3, "int"]}]) \
        == "invalid_array_shape"


def test_problem_body_has_rfc9457_members_and_code():
    body = problem_body("mesh_not_disk", "has a handle", "/v1/flatten", "urn:x:",
                        details={"handles": 1})
    assert body == {"type": "urn:x:mesh_not_disk", "title": "Mesh is not a disk",
                    "status": 422, "detail": "has a handle", "instance": "/v1/flatten",
                    "code": "mesh_not_disk", "details": {"handles": 1}}


def _raising_app(settings: Settings | None) -> TestClient:
    """An app with the problem handlers whose GET /raise/{code} raises that code's error."""
    app = FastAPI()
    if settings is not None:
        app.state.settings = settings
    install_handlers(app)

    @app.get("/raise/{code}")
    def raise_code(code: str) -> None:
        raise error_from_parts(code, f"{code} happened", {})

    return TestClient(app, raise_server_exceptions=False)


def test_problem_answers_take_the_settings_type_base_and_retry_after():
    client = _raising_app(Settings(_env_file=None, problem_type_base="urn:test:",
                                   retry_after_s=7))
    for code in ("overloaded", "store_busy", "no_workers"):  # every 503 says when
        r = client.get(f"/raise/{code}")
        assert (r.status_code, r.headers.get("retry-after")) == (503, "7")
        assert r.json()["type"] == f"urn:test:{code}"
    for code, status in (("mesh_not_disk", 422), ("internal_error", 500),
                         ("compute_timeout", 504)):
        r = client.get(f"/raise/{code}")
        assert (r.status_code, r.headers.get("retry-after")) == (status, None)


def test_problem_answers_without_settings_use_the_defaults():
    r = _raising_app(None).get("/raise/overloaded")
    assert (r.status_code, r.headers.get("retry-after")) == (503, "1")
    assert r.json()["type"] == "urn:flatten-service:problem:overloaded"


@pytest.mark.parametrize("code, logged", [
    ("internal_error", True), ("worker_crashed", True), ("compute_timeout", True),
    ("insufficient_storage", True), ("overloaded", False),  # 503 is load, not a fault
    ("mesh_not_disk", False), ("unreadable_file", False), ("job_not_found", False),
])
def test_server_faults_are_logged_and_nothing_else(caplog, code, logged):
    client = _raising_app(Settings(_env_file=None))
    with caplog.at_level(logging.ERROR, logger="service"):
        client.get(f"/raise/{code}")
    assert any(code in r.getMessage() for r in caplog.records) == logged
