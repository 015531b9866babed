"""openapi/openapi.json is the app's document; every /v1 route is fully described."""

from __future__ import annotations

import re

from service.openapi import DEFAULT_PATH, openapi_document, render

EXPECTED_OPERATIONS = {
    ("post", "/v1/flatten"): "flatten",
    ("post", "/v1/flatten/file"): "flatten_file",
    ("post", "/v1/jobs"): "submit_job",
    ("post", "/v1/jobs/file"): "submit_job_file",
    ("get", "/v1/jobs/{job_id}"): "get_job",
    ("delete", "/v1/jobs/{job_id}"): "delete_job",
    ("get", "/v1/jobs/{job_id}/result"): "get_job_result",
    ("get", "/v1/methods"): "list_methods",
    ("get", "/healthz"): "healthz",
    ("get", "/readyz"): "readyz",
    ("get", "/metrics"): "metrics",
}


def test_openapi_committed_file_is_current():
    committed = DEFAULT_PATH.read_text(encoding="utf-8")
    assert committed == render(openapi_document()), \
        "openapi/openapi.json is stale: run `make openapi` and commit it"


def test_openapi_operation_ids_are_stable():
    doc = openapi_document()
    found = {(method, path): op["operationId"]
             for path, item in doc["paths"].items() for method, op in item.items()}
    assert found == EXPECTED_OPERATIONS


def test_openapi_v1_routes_have_models_and_problem_errors():
    doc = openapi_document()
    for path, item in doc["paths"].items():
        if not path.startswith("/v1"):
            continue
        for op in item.values():
            success = min(s for s in op["responses"] if s.startswith("2"))  # 200, or 202
            ok = op["responses"][success]["content"]["application/json"]["schema"]
            assert ok["$ref"].startswith("#/components/schemas/"), path
            assert "401" in op["responses"], path
            for status, response in op["responses"].items():
                if status[0] in "45":
                    assert list(response["content"]) == ["application/problem+json"]
    request = doc["paths"]["/v1/flatten"]["post"]["requestBody"]["content"]["application/json"]
    assert request["schema"] == {"$ref": "#/components/schemas/FlattenRequest"}
    assert request["examples"]["surf1"]["value"]["index_base"] == 1
    assert "FlattenRequest" in doc["components"]["schemas"]
    assert "HTTPValidationError" not in doc["components"]["schemas"]


def test_openapi_served_by_app_and_docs_page(client):
    assert client.get("/openapi.json").json() == openapi_document()
    assert "swagger-ui" in client.get("/docs").text


def _descriptions(node, where=""):
    """Every ``description`` of the document, with where it is."""
    if isinstance(node, dict):
        for key, value in node.items():
            if key == "description" and isinstance(value, str):
                yield where, value
            else:
                yield from _descriptions(value, f"{where}/{key}")
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _descriptions(value, f"{where}[{i}]")


def test_openapi_descriptions_name_no_code():
    """Swagger and ReDoc are read by people: no module, function or constant of ours."""
    import pkgutil

    import flatten_core
    import service

    modules = {m.name.rsplit(".", 1)[-1] for pkg in (flatten_core, service)
               for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")}
    constants = {name for pkg in (flatten_core, service)
                 for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")
                 for name in dir(__import__(m.name, fromlist=["_"]))
                 if re.fullmatch(r"[A-Z][A-Z0-9_]{3,}", name)}
    # A DXF header variable ($INSUNITS) is the user's word, even where a constant shares it.
    code = re.compile(r"flatten_core|\bservice\.\w|:\w+:`|\b(?:%s)\.\w|(?<![$\w])(?:%s)\b" % (
        "|".join(sorted(modules)), "|".join(sorted(constants))))
    found = [(where, text) for where, text in _descriptions(openapi_document())
             if code.search(text)]
    assert not found, found
