"""Callbacks: a job's end POSTs its status document, signed, to an allowed host, retried
with backoff; a callback_url off the allowed hosts is 422 at submission."""

from __future__ import annotations

import hashlib
import hmac
import http.server
import queue
import threading
from collections.abc import Iterator

import orjson
import pydantic
import pytest

from service.callbacks import check_callback_url, signature
from service.errors import CallbackHostNotAllowed, CallbackUrlInvalid
from service.settings import Settings
from tests.service.conftest import make_client
from tests.service.meshes import sheet

JSON = {"Content-Type": "application/json"}
SECRET = "callback-secret-0b7e"


def _body(k: int = 4) -> bytes:
    vertices, faces = sheet(k)
    return orjson.dumps({"vertices": vertices, "faces": faces},
                        option=orjson.OPT_SERIALIZE_NUMPY)


class Receiver:
    """An HTTP server on the loopback that records each POST (headers, body) and answers
    the statuses of ``answers`` in turn (then 204)."""

    def __init__(self, answers: list[int] | None = None) -> None:
        self.posts: queue.Queue[tuple[dict[str, str], bytes]] = queue.Queue()
        answers = list(answers or [])
        posts = self.posts

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802 - the stdlib's name
                body = self.rfile.read(int(self.headers["Content-Length"]))
                posts.put(({k.lower(): v for k, v in self.headers.items()}, body))
                self.send_response(answers.pop(0) if answers else 204)
                self.send_header("Content-Length", "0")
                self.end_headers()

            def log_message(self, *args) -> None:
                pass

        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def next(self, limit: float = 60.0) -> tuple[dict[str, str], bytes]:
        return self.posts.get(timeout=limit)

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    r = Receiver()
    yield r
    r.close()


def _verified(headers: dict[str, str], body: bytes) -> dict:
    """The document of a callback whose signature checks, as a receiver checks it."""
    stamp = headers["x-flatten-timestamp"]
    expected = "sha256=" + hmac.new(SECRET.encode(), stamp.encode() + b"." + body,
                                    hashlib.sha256).hexdigest()
    assert hmac.compare_digest(headers["x-flatten-signature"], expected)
    assert headers["content-type"] == "application/json"
    return orjson.loads(body)


def _client(port: int, **settings):
    return make_client(callback_hosts=f"127.0.0.1:{port}", callback_secret=SECRET,
                       callback_backoff_s=0.05, **settings)


def test_signature_is_hmac_sha256_of_timestamp_dot_body():
    assert signature(b"k", "17", b"{}") == "sha256=" + hmac.new(
        b"k", b"17.{}", hashlib.sha256).hexdigest()


@pytest.mark.parametrize("url", ["http://127.0.0.1:9000/hook", "https://hooks.example/x",
                                 "https://HOOKS.example:443/y?job=1"])
def test_check_callback_url_allows_listed_hosts(url):
    assert check_callback_url(url, ["127.0.0.1:9000", "hooks.example"]) == url


@pytest.mark.parametrize("url", ["http://127.0.0.1:9001/hook", "https://evil.example/x",
                                 "http://hooks.example@evil.example/", "http://localhost:9000/"])
def test_check_callback_url_refuses_other_hosts(url):
    with pytest.raises(CallbackHostNotAllowed):
        check_callback_url(url, ["127.0.0.1:9000", "hooks.example"])


@pytest.mark.parametrize("url", ["ftp://hooks.example/x", "/relative", "hooks.example",
                                 "http://:80/", "http://hooks.example:99999/"])
def test_check_callback_url_refuses_what_is_not_a_url(url):
    with pytest.raises(CallbackUrlInvalid):
        check_callback_url(url, ["hooks.example"])


def test_callback_hosts_need_a_secret():
    with pytest.raises(pydantic.ValidationError, match="CALLBACK_SECRET"):
        Settings(_env_file=None, callback_hosts="hooks.example")


def test_callback_url_refused_at_submission(client, receiver):
    url = f"http://127.0.0.1:{receiver.port}/hook"
    r = client.post("/v1/jobs", params={"callback_url": url}, content=_body(), headers=JSON)
    assert (r.status_code, r.json()["code"]) == (422, "callback_host_not_allowed")
    assert "FLATTEN_CALLBACK_HOSTS is empty" in r.json()["detail"]
    with _client(receiver.port) as c:
        for url, code in ((f"http://127.0.0.1:{receiver.port + 1}/", "callback_host_not_allowed"),
                          ("file:///etc/passwd", "callback_url_invalid")):
            r = c.post("/v1/jobs", params={"callback_url": url}, content=_body(), headers=JSON)
            assert (r.status_code, r.json()["code"]) == (422, code)
            r = c.post("/v1/jobs/file", params={"callback_url": url},
                       files={"file": ("m.off", b"OFF\n")})
            assert (r.status_code, r.json()["code"]) == (422, code)
        assert c.app.state.job_store.counts() == {}  # nothing was stored
    assert receiver.posts.empty()


def test_callback_posts_the_signed_status_document_when_a_job_succeeds(receiver):
    url = f"http://127.0.0.1:{receiver.port}/hook?ref=42"
    with _client(receiver.port) as c:
        job = c.post("/v1/jobs", params={"callback_url": url}, content=_body(),
                     headers=JSON).json()
        headers, body = receiver.next()
        doc = _verified(headers, body)
        assert doc["id"] == job["id"] and doc["status"] == "succeeded"
        assert doc == c.get(f"/v1/jobs/{job['id']}").json()  # the status document
    assert receiver.posts.empty()  # delivered once


def test_callback_is_retried_when_the_receiver_fails_first():
    receiver = Receiver(answers=[500])
    try:
        with _client(receiver.port) as c:
            bad = b"OFF\n3 1 0\nnot a mesh\n"  # read when the job runs: it fails
            job = c.post("/v1/jobs/file", files={"file": ("m.off", bad)},
                         params={"callback_url": f"http://127.0.0.1:{receiver.port}/h"}
                         ).json()
            first, second = receiver.next(), receiver.next()
            assert first[1] == second[1]  # the same document, signed again
            doc = _verified(*second)
            _verified(*first)
            assert doc["id"] == job["id"] and doc["status"] == "failed"
            assert doc["error"]["code"] == c.get(f"/v1/jobs/{job['id']}").json()["error"]["code"]
    finally:
        receiver.close()


def test_callback_of_a_job_cancelled_while_queued(receiver):
    from tests.service.test_quotas import _Holding

    with _client(receiver.port) as c:
        c.app.state.job_runner.executor = _Holding()
        url = f"http://127.0.0.1:{receiver.port}/hook"
        running = c.post("/v1/jobs", content=_body(), headers=JSON).json()["id"]
        queued = c.post("/v1/jobs", params={"callback_url": url}, content=_body(),
                        headers=JSON).json()["id"]
        assert c.delete(f"/v1/jobs/{queued}").json()["status"] == "cancelled"
        doc = _verified(*receiver.next())
        assert (doc["id"], doc["status"]) == (queued, "cancelled")
        assert c.delete(f"/v1/jobs/{running}").status_code == 202
