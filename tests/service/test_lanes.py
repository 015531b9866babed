"""The small-mesh lane: heavy calls hold at most FLATTEN_WORKERS processes, so a small
call is served while they run; the worker hands a mesh over the lane's bound back."""

from __future__ import annotations

import asyncio
import os
import time
from pathlib import Path

import orjson
import pytest

from service import work
from service.executor import LocalProcessExecutor
from service.settings import Settings
from tests.service.conftest import make_client
from tests.service.meshes import sheet

JSON = {"Content-Type": "application/json"}


def wait_for_file(path: str, limit: float = 120.0) -> int:
    """A stand-in for heavy work: holds its worker until ``path`` exists (the test's
    release), then answers its pid."""
    deadline = time.monotonic() + limit
    while not os.path.exists(path):
        if time.monotonic() > deadline:
            raise TimeoutError(path)
        time.sleep(0.01)
    return os.getpid()


async def _until(condition, limit: float = 60.0) -> None:
    deadline = time.monotonic() + limit
    while not condition():
        assert time.monotonic() < deadline, "condition not reached"
        await asyncio.sleep(0.01)


def test_small_call_is_served_while_the_heavy_lane_is_full(tmp_path: Path):
    release = str(tmp_path / "release")

    async def main():
        pool = LocalProcessExecutor(1, 8, small_workers=1)
        await pool.start()
        try:
            assert (pool.stats().workers, pool.capacity()) == (2, 1)
            # small calls may take any process: two run at once
            both = await asyncio.wait_for(asyncio.gather(
                pool.run(wait_for_file, release + "-small", 60, timeout=60, small=True),
                pool.run(wait_for_file, release + "-small", 60, timeout=60, small=True),
                _release_when(lambda: pool.stats().running == 2, release + "-small")), 60)
            assert len(set(both[:2])) == 2
            heavy = [asyncio.ensure_future(pool.run(wait_for_file, release, timeout=120))
                     for _ in range(2)]
            await _until(lambda: (pool.stats().running, pool.stats().queued) == (1, 1))
            # the second heavy call waits although a process is idle: it is the lane's
            small = await asyncio.wait_for(pool.run(os.getpid, timeout=60, small=True), 60)
            assert (pool.stats().running, pool.stats().queued) == (1, 1)
            assert not any(h.done() for h in heavy)
            Path(release).touch()
            first, _ = await asyncio.wait_for(asyncio.gather(*heavy), 60)
            assert small != first  # the lane's process was not the running heavy one's
        finally:
            await pool.close()

    asyncio.run(main())


async def _release_when(condition, path: str) -> None:
    await _until(condition)
    Path(path).touch()


def test_without_a_lane_a_small_call_waits_like_any(tmp_path: Path):
    release = str(tmp_path / "release")

    async def main():
        pool = LocalProcessExecutor(1, 8, small_workers=0)
        await pool.start()
        try:
            heavy = asyncio.ensure_future(pool.run(wait_for_file, release, timeout=120))
            await _until(lambda: pool.stats().running == 1)
            small = asyncio.ensure_future(pool.run(os.getpid, timeout=60, small=True))
            await _until(lambda: pool.stats().queued == 1)
            assert not small.done()
            Path(release).touch()
            await asyncio.wait_for(asyncio.gather(heavy, small), 60)
        finally:
            await pool.close()

    asyncio.run(main())


def _json(k: int) -> bytes:
    vertices, faces = sheet(k)
    return orjson.dumps({"vertices": vertices, "faces": faces},
                        option=orjson.OPT_SERIALIZE_NUMPY)


def test_flatten_json_hands_a_mesh_over_the_lane_bound_back():
    limits = work.limits_of(Settings(_env_file=None))
    body = _json(6)  # 2 (6 - 1)^2 = 50 faces
    assert work.flatten_json(body, "json", limits, None, 49) is None
    answer = orjson.loads(work.flatten_json(body, "json", limits, None, 50))
    whole = orjson.loads(work.flatten_json(body, "json", limits))
    assert answer["planar_mesh"]["faces"] == whole["planar_mesh"]["faces"]
    assert len(answer["uv"]) == len(whole["uv"]) == 36


def test_flatten_file_hands_a_mesh_over_the_lane_bound_back():
    limits = work.limits_of(Settings(_env_file=None))
    params = work.parse_params({}, upload=True)
    off = b"OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0.2\n3 0 1 3\n3 0 3 2\n"
    assert work.flatten_file(off, "off", params, "json", limits, None, 1) is None
    assert orjson.loads(work.flatten_file(off, "off", params, "json", limits, None, 2))


class _Recording:
    """A stand-in executor that records the lane of each call and runs it in-process."""

    def __init__(self) -> None:
        self.calls: list[bool] = []

    async def run(self, fn, *args, timeout, small=False):
        self.calls.append(small)
        return fn(*args)


@pytest.mark.parametrize(("k", "lanes"), [(4, [True]), (12, [True, False]),
                                          (40, [False])])
def test_flatten_route_tries_the_lane_by_size(k, lanes):
    from service.deps import get_executor

    # 2 (k - 1)^2 faces: 18 fit the lane; 242 are sent there by their size (11 kB) and
    # handed back; 3042 are too many bytes (141 kB) to try it
    with make_client(small_lane_faces=100) as c:
        recording = _Recording()
        c.app.dependency_overrides[get_executor] = lambda: recording
        r = c.post("/v1/flatten", content=_json(k), headers=JSON)
        assert r.status_code == 200 and len(r.json()["planar_mesh"]["faces"]) == 2 * (k - 1) ** 2
        assert recording.calls == lanes
