"""One document: the CLI's JSON, POST /v1/flatten's and a job's result are the same
``flatten_core.document`` (the API's FlattenResponse), whichever front wrote it."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import orjson

from flatten_core import FlattenOptions, document, flatten_arrays
from service.schemas import FlattenResponse
from tests.conftest import ROOT
from tests.service.procs import until

SURF1 = json.loads((ROOT / "examples" / "surf1.json").read_text())
OPTIONS = {"n_v": 64, "frame": "xy", "relax": "spring", "relax_time_limit": "none"}


def _same_but_timings(a: dict, b: dict, faces_shift: int = 0) -> None:
    assert set(a) == set(b)
    np.testing.assert_allclose(a["uv"], b["uv"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(a["planar_mesh"]["vertices"], b["planar_mesh"]["vertices"],
                               rtol=0, atol=1e-12)
    assert (np.asarray(a["planar_mesh"]["faces"]) + faces_shift
            == np.asarray(b["planar_mesh"]["faces"])).all()
    for key in ("metrics", "method", "repairs", "warnings", "auto_tried"):
        assert a[key] == b[key], key
    assert a["relax"] == b["relax"]


def test_document_has_the_api_response_fields():
    result = flatten_arrays(SURF1["vertices"], SURF1["faces"], 1, FlattenOptions(**OPTIONS))
    doc = orjson.loads(document.encode(result, index_base=1))
    assert set(doc) == set(FlattenResponse.model_fields)
    FlattenResponse.model_validate(doc)  # the shape the OpenAPI document promises
    assert doc["planar_mesh"]["index_base"] == 1
    assert np.asarray(doc["planar_mesh"]["faces"]).min() == 1
    assert np.all(np.asarray(doc["planar_mesh"]["vertices"])[:, 2] == 0)


def test_cli_api_and_job_answer_the_same_document(client, tmp_path):
    api = client.post("/v1/flatten", json={**SURF1, **OPTIONS})
    assert api.status_code == 200, api.text
    api_doc = api.json()
    args = [f"--{k.replace('_', '-')}={v}" for k, v in OPTIONS.items()]
    out = subprocess.run([sys.executable, "-m", "flatten_core.cli",
                          str(ROOT / "examples" / "surf1.json"), *args, "-o", "-"],
                         capture_output=True, check=True, cwd=ROOT).stdout
    cli_doc = json.loads(out)
    assert cli_doc["planar_mesh"]["index_base"] == 0  # the CLI's faces are 0-based
    _same_but_timings(cli_doc, api_doc, faces_shift=1)
    job = client.post("/v1/jobs", json={**SURF1, **OPTIONS})
    assert job.status_code == 202, job.text
    url = job.json()["status_url"]
    until(lambda: client.get(url).json()["status"] not in ("queued", "running"), 120,
          "job finished")
    assert client.get(url).json()["status"] == "succeeded"
    job_doc = client.get(f"{url}/result").json()
    _same_but_timings(job_doc, api_doc)
