"""The benchmarks' process set up as a service worker: one thread, the worker's allocator."""

from __future__ import annotations

import os
import sys


def as_a_worker() -> None:
    """Restart this process with the service workers' thread limits (the numeric
    libraries read them when they load, so the process starts again with them), then
    tune its allocator as a worker does (:func:`service.executor.tune_allocator`)."""
    from service.executor import tune_allocator, worker_environ

    env = worker_environ(1)
    if any(os.environ.get(k) != v for k, v in env.items()):
        os.execve(sys.executable, [sys.executable, *sys.argv], {**os.environ, **env})
    tune_allocator()
