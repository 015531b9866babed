"""Schemathesis (an OpenAPI fuzzer) against the ASGI app: every phase.

Each operation runs its schema's examples, the coverage phase (boundary and invalid values
derived from each keyword) and fuzzing (a bounded number of generated cases); the jobs run
as a state machine over the OpenAPI links of ``POST /v1/jobs`` (status, result, delete).
Every answer must be no server error and conform to the schema: a documented status,
content type, headers and body. The number of cases is bounded so the whole module runs
in about a minute or two. The app is started, and its worker warmed by one request, before
the first case, so no case pays for starting it.
"""

from __future__ import annotations

import hypothesis
import pytest
import schemathesis
from hypothesis import HealthCheck
from schemathesis.checks import not_a_server_error
from schemathesis.python import asgi
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    ensure_resource_availability,
    ignored_auth,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from service.app import build_openapi, create_app
from service.schemas import SURF1_EXAMPLE
from service.settings import Settings
from tests.service.conftest import _data_dir

CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance,
          response_headers_conformance, response_schema_conformance, negative_data_rejection,
          ignored_auth]
STATEFUL_CHECKS = [*CHECKS, ensure_resource_availability]
# Not run: positive_data_acceptance, which expects every schema-valid request to succeed;
# a mesh file's content (and whether a mesh is a disk) is beyond what a schema says. And
# use_after_free, which takes every 2xx DELETE for a removal: a DELETE of a queued job
# cancels it (200) and of a running one stops it (202), and the job stays to be read as
# `cancelled` (docs/api.md); only a finished job's DELETE (204) removes it, which
# JobsMachine checks itself.

def checks_for(case, checks: list) -> list:
    """``checks`` for ``case``; ``POST /v1/jobs`` without negative_data_rejection: it
    stores the body as sent and validates it when the job runs (a body the schema refuses
    becomes a failed job whose error is the 4xx problem /v1/flatten answers; tested in
    test_jobs.py), so the event loop never parses the arrays."""
    if case.operation.label == "POST /v1/jobs":
        return [c for c in checks if c is not negative_data_rejection]
    return checks


#: With an API key, so the security the schema declares holds (requests without it are
#: 401); small enough that no generated case takes long: a few seconds of compute at most.
API_KEY = "schemathesis-key"
SETTINGS = Settings(_env_file=None, workers=1, compute_timeout_s=10.0, job_timeout_s=10.0,
                    max_vertices=5000, max_faces=10000, data_dir=_data_dir(),
                    api_keys=[API_KEY])
#: A request's timeout is a guard against a hang, not a measure: the compute time limit
#: answers 504 long before it.
CONFIG = schemathesis.Config.from_dict(
    {"auth": {"openapi": {"APIKeyHeader": {"api_key": API_KEY}}}, "request-timeout": 600})


def _schema() -> schemathesis.schemas.BaseSchema:
    """The committed document's source (build_openapi), run in-process against the app;
    building the app starts nothing (its pool starts with the first request)."""
    app = create_app(SETTINGS)
    loaded = schemathesis.openapi.from_dict(build_openapi(app), config=CONFIG)
    loaded.app = app
    return loaded


schema = _schema()


@pytest.fixture(scope="module", autouse=True)
def _app():
    """Start the app and warm its worker with the Surf1 example (a worker's first request
    loads the compiled kernels); stop the app (its pool and job runner) after the module,
    not at interpreter exit."""
    with asgi.get_client(schema.app) as client:
        warm = client.post("/v1/flatten", json=SURF1_EXAMPLE, headers={"X-API-Key": API_KEY},
                           timeout=600)
        assert warm.status_code == 200, warm.text
    yield
    asgi.shutdown_lifespans()


@schema.parametrize()
@hypothesis.settings(max_examples=15, deadline=None, derandomize=True,
                     suppress_health_check=list(HealthCheck))
def test_operations_conform(case):
    case.call_and_validate(checks=checks_for(case, CHECKS))


class JobsMachine(schema.as_state_machine()):
    """Submit, poll, fetch, delete, following the links of the 202 answers; a job whose
    DELETE answered 204 (removed) is gone for every later request (404)."""

    def setup(self) -> None:
        self.removed: set[str] = set()

    def validate_response(self, response, case, additional_checks=None, **kwargs):
        case.validate_response(response, checks=checks_for(case, STATEFUL_CHECKS),
                               transport_kwargs=kwargs or None,
                               recorder=getattr(self, "recorder", None))
        job_id = (case.path_parameters or {}).get("job_id")
        if job_id in self.removed:  # gone; unless the request itself is refused first (a
            # bad query parameter is 422 before any job is looked up)
            refused = response.status_code == 422 and response.json().get("code") in (
                "invalid_request", "invalid_option")
            assert response.status_code in (401, 404) or refused, (
                case.method, case.path, job_id, response.status_code, response.text[:200])
        if case.method.upper() == "DELETE" and response.status_code == 204:
            self.removed.add(job_id)


def test_jobs_state_machine():
    JobsMachine.run(settings=hypothesis.settings(
        max_examples=8, stateful_step_count=5, deadline=None, derandomize=True,
        suppress_health_check=list(HealthCheck),
        # no shrinking: a step's answer depends on how far a job has got (queued, running,
        # done), so a replay draws differently and would hide the failure behind
        # FlakyStrategyDefinition; the first failing sequence is reported as it is
        phases=[hypothesis.Phase.explicit, hypothesis.Phase.reuse, hypothesis.Phase.generate]))
