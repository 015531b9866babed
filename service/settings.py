"""Service configuration from ``FLATTEN_*`` environment variables (pydantic-settings).

No instance is built at import: :func:`service.app.create_app` takes one, or builds one
from the environment when it starts.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

__all__ = ["Settings", "available_cores", "default_data_dir", "machine_memory_bytes",
           "MEMORY_SHARE"]

#: Share of the machine's memory (or the container's limit) the workers get by default,
#: split evenly among them; the rest is for the service process and the system.
MEMORY_SHARE = 0.8


def available_cores() -> int:
    """CPU cores this process may run on (its affinity, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def machine_memory_bytes() -> int:
    """Physical memory, or the cgroup's (v2 ``memory.max``, v1 ``memory.limit_in_bytes``)
    limit when that is lower: what a container may really use."""
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = Path(path).read_text().strip()
        except OSError:
            continue
        if text.isdigit():
            total = min(total, int(text))
    return total


def default_data_dir() -> Path:
    """``$XDG_DATA_HOME/flatten-service``, else ``~/.local/share/flatten-service``: the
    user's data folder, independent of where the repository is checked out."""
    base = os.environ.get("XDG_DATA_HOME") or os.path.join(os.path.expanduser("~"), ".local",
                                                          "share")
    return Path(base) / "flatten-service"


class Settings(BaseSettings):
    """Limits, pool size and access control; each field is ``FLATTEN_<NAME>`` in the env.

    Lists (``api_keys``, ``cors_origins``) are comma-separated in the environment.
    """

    model_config = SettingsConfigDict(env_prefix="FLATTEN_", extra="ignore")

    executor: Literal["local"] = Field(
        "local", description="Where flattening runs: 'local' = a pool of local processes "
        "(unless dask_scheduler is set).")
    dask_scheduler: str | None = Field(
        None, description="Address of a Dask distributed scheduler (tcp://host:port): when "
        "set, the work runs on that cluster instead of the local pool.")
    workers: int | None = Field(
        None, ge=1, description="Worker processes; unset = the cores available.")
    worker_threads: int = Field(
        1, ge=1, description="Threads each local worker process's numeric libraries may use "
        "(OpenMP, OpenBLAS, MKL). One worker per core with one thread each was the fastest "
        "measured, even for a single 1M-vertex mesh.")
    worker_memory_mb: int | None = Field(
        None, ge=64, description="Ceiling of each local worker's resident memory, MB: a "
        "request that would pass it is stopped, answered 413 mesh_too_large, and its worker "
        "replaced. Unset = 80% of the machine's memory (or the container's limit) shared "
        "among the workers.")
    max_jobs: int | None = Field(
        None, ge=1, description="Admission bound on running + queued jobs; beyond it "
        "requests get 503 at once. Unset = 16 per worker.")
    compute_timeout_s: float = Field(
        60.0, gt=0, description="Per-request compute limit, seconds: the work is stopped, "
        "its worker replaced and the client gets 504.")
    max_body_bytes: int = Field(
        128 * 1024 * 1024, ge=1, description="Largest request body, bytes (413 beyond).")
    max_file_bytes: int = Field(
        512 * 1024 * 1024, ge=1, description="Largest mesh file after decompression "
        "(a gzip upload is inflated piece by piece and refused past it), bytes (413).")
    max_vertices: int = Field(1_000_000, ge=3, description="Largest mesh, vertices (413).")
    max_faces: int = Field(2_000_000, ge=1, description="Largest mesh, faces (413).")
    retry_after_s: int = Field(
        1, ge=0, description="Retry-After of a 503 when the pool is full, seconds.")
    start_method: Literal["forkserver", "spawn"] = Field(
        "forkserver", description="How worker processes start (multiprocessing).")
    api_keys: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Accepted X-API-Key values; empty = open.")
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Origins allowed by CORS; empty = none.")
    data_dir: Path = Field(
        default_factory=default_data_dir, description="Where job records (jobs.sqlite3) "
        "and their input and result files live; default $XDG_DATA_HOME/flatten-service or "
        "~/.local/share/flatten-service. Replicas on one host may share it.")
    job_store: str | None = Field(
        None, description="Where job records and their files live when replicas run on "
        "several hosts: a PostgreSQL URL (postgresql://user:password@host:port/dbname). "
        "Unset = SQLite in data_dir.")
    result_ttl_s: float = Field(
        86400.0, gt=0, description="Seconds a finished job and its files are kept.")
    lease_s: float = Field(
        30.0, gt=0, description="Seconds a running job stays claimed without a renewal; a "
        "job whose service died goes back to the queue after this long.")
    job_timeout_s: float = Field(
        3600.0, gt=0, description="Compute limit of one asynchronous job, seconds (the "
        "synchronous routes use compute_timeout_s).")
    job_max_attempts: int = Field(
        3, ge=1, description="Tries of a job whose worker died before it is failed with "
        "worker_crashed.")
    quota_jobs: int | None = Field(
        None, ge=1, description="Queued + running jobs one API key may have (the service "
        "as a whole without API keys); past it a submission is 429 quota_jobs. Unset = "
        "no quota.")
    quota_rps: float | None = Field(
        None, gt=0, description="Requests per second one API key may make to the /v1 "
        "flatten and job routes (the service as a whole without API keys), a token bucket "
        "in each process: per replica. Past it 429 rate_limited. Unset = no limit.")
    quota_burst: int | None = Field(
        None, ge=1, description="Requests one API key may make at once before "
        "quota_rps paces it (the bucket's size); unset = quota_rps rounded up.")
    small_lane_workers: int = Field(
        1, ge=0, description="Worker processes beyond FLATTEN_WORKERS kept for small "
        "meshes: heavy requests hold at most FLATTEN_WORKERS of the pool, so a small one "
        "finds a worker while they run. 0 = no lane.")
    small_lane_faces: int = Field(
        5000, ge=1, description="Faces a synchronous request may have to use the "
        "small-mesh lane.")
    callback_hosts: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Hosts (host or host:port) a job's callback_url "
        "may name; empty = no callbacks (a callback_url is 422).")
    callback_secret: SecretStr | None = Field(
        None, description="Key of the callbacks' HMAC-SHA256 signature "
        "(X-Flatten-Signature); needed when callback_hosts is set.")
    callback_attempts: int = Field(
        5, ge=1, description="Tries of one callback before it is given up.")
    callback_backoff_s: float = Field(
        1.0, gt=0, description="Wait before a callback's second try, seconds; doubled "
        "before each next one.")
    callback_timeout_s: float = Field(
        10.0, gt=0, description="Time one callback try may take, seconds.")
    problem_type_base: str = Field(
        "urn:flatten-service:problem:", description="Prefix of problem+json 'type' URIs; "
        "the error code is appended.")

    @field_validator("api_keys", "cors_origins", "callback_hosts", mode="before")
    @classmethod
    def _split_commas(cls, value: object) -> object:
        if isinstance(value, str):
            return [part.strip() for part in value.split(",") if part.strip()]
        return value

    @model_validator(mode="after")
    def _signed_callbacks(self) -> Settings:
        if self.callback_hosts and self.callback_secret is None:
            raise ValueError("FLATTEN_CALLBACK_HOSTS needs FLATTEN_CALLBACK_SECRET: "
                             "callbacks are always signed")
        return self

    @field_validator("job_store")
    @classmethod
    def _postgres_url(cls, value: str | None) -> str | None:
        if value is not None and not value.startswith(("postgresql://", "postgres://")):
            raise ValueError("job_store is a postgresql:// URL (unset = SQLite in data_dir)")
        return value or None

    @property
    def resolved_workers(self) -> int:
        """Worker processes to start."""
        return self.workers or available_cores()

    @property
    def resolved_worker_memory_mb(self) -> int:
        """Memory ceiling of one local worker, MB."""
        if self.worker_memory_mb is not None:
            return self.worker_memory_mb
        return int(MEMORY_SHARE * machine_memory_bytes() / self.resolved_workers) >> 20

    @property
    def resolved_max_jobs(self) -> int:
        """Running + queued jobs admitted at once."""
        return self.max_jobs or 16 * self.resolved_workers

    @property
    def resolved_quota_burst(self) -> int:
        """Size of a key's token bucket (requests at once before ``quota_rps`` paces)."""
        if self.quota_burst is not None:
            return self.quota_burst
        return max(1, math.ceil(self.quota_rps or 1.0))
