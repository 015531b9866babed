"""Settings come from FLATTEN_* variables when the app is built, never at import."""

from __future__ import annotations

import pytest

from service.settings import Settings, available_cores


def test_settings_read_prefixed_environment(monkeypatch):
    monkeypatch.setenv("FLATTEN_API_KEYS", "alpha, beta,,")
    monkeypatch.setenv("FLATTEN_CORS_ORIGINS", "https://a.example")
    monkeypatch.setenv("FLATTEN_WORKERS", "3")
    monkeypatch.setenv("FLATTEN_COMPUTE_TIMEOUT_S", "2.5")
    monkeypatch.setenv("WORKERS", "99")  # unprefixed: not ours
    s = Settings(_env_file=None)
    assert s.api_keys == ["alpha", "beta"]
    assert s.cors_origins == ["https://a.example"]
    assert (s.resolved_workers, s.resolved_max_jobs) == (3, 48)
    assert s.compute_timeout_s == 2.5


def test_settings_defaults_follow_the_machine(monkeypatch):
    for name in ("FLATTEN_WORKERS", "FLATTEN_MAX_JOBS", "FLATTEN_API_KEYS"):
        monkeypatch.delenv(name, raising=False)
    s = Settings(_env_file=None)
    assert s.resolved_workers == available_cores() >= 1
    assert s.resolved_max_jobs == 16 * available_cores()
    assert s.api_keys == []


def test_settings_reject_nonsense(monkeypatch):
    monkeypatch.setenv("FLATTEN_WORKERS", "0")
    with pytest.raises(ValueError):
        Settings(_env_file=None)


def test_no_settings_instance_at_import():
    import service.deps
    import service.executor
    import service.routes.flatten

    for module in (service.settings, service.app, service.deps, service.executor,
                   service.routes.flatten):
        assert not any(isinstance(v, Settings) for v in vars(module).values()), module


def test_settings_data_dir_defaults_to_user_data_folder(monkeypatch, tmp_path):
    monkeypatch.delenv("FLATTEN_DATA_DIR", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    assert Settings(_env_file=None).data_dir == tmp_path / "flatten-service"
    monkeypatch.setenv("FLATTEN_DATA_DIR", str(tmp_path / "jobs"))
    assert Settings(_env_file=None).data_dir == tmp_path / "jobs"


def test_settings_dask_scheduler_picks_the_dask_executor(monkeypatch):
    from service.executor import DaskExecutor, LocalProcessExecutor, make_executor

    monkeypatch.delenv("FLATTEN_DASK_SCHEDULER", raising=False)
    assert isinstance(make_executor(Settings(_env_file=None)), LocalProcessExecutor)
    monkeypatch.setenv("FLATTEN_DASK_SCHEDULER", "tcp://127.0.0.1:8786")
    executor = make_executor(Settings(_env_file=None, max_jobs=5))
    assert isinstance(executor, DaskExecutor)
    assert (executor.address, executor.max_jobs) == ("tcp://127.0.0.1:8786", 5)
