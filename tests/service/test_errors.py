"""The code-to-status table and the problem+json shape."""

from __future__ import annotations

from flatten_core.errors import ERROR_CLASSES, MeshError
from service.errors import (
    SERVICE_ERROR_CLASSES,
    STATUS_BY_CODE,
    code_for_field_errors,
    error_from_parts,
    problem_body,
    status_of,
)


def test_status_table_covers_every_core_and_service_code():
    assert set(ERROR_CLASSES) <= set(STATUS_BY_CODE)
    assert set(SERVICE_ERROR_CLASSES) <= set(STATUS_BY_CODE)


def test_status_table_matches_the_contract():
    for code, cls in ERROR_CLASSES.items():
        if issubclass(cls, MeshError):
            assert STATUS_BY_CODE[code] == 422, code
    expected = {"unsupported_format": 415, "unreadable_file": 400, "invalid_option": 422,
                "body_too_large": 413, "mesh_too_large": 413, "unauthorized": 401,
                "overloaded": 503, "compute_timeout": 504, "worker_crashed": 500,
                "internal_error": 500}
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


def test_problem_body_has_rfc9457_members_and_code():
    body = problem_body("mesh_not_disk", "has a handle", "/v1/flatten", "urn:x:",
                        details={"handles": 1})
    assert body == {"type": "urn:x:mesh_not_disk", "title": "Mesh is not a disk",
                    "status": 422, "detail": "has a handle", "instance": "/v1/flatten",
                    "code": "mesh_not_disk", "details": {"handles": 1}}
