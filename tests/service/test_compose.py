"""compose.yaml against the code: every service's command is one its program accepts,
every FLATTEN_ variable is a field of service.settings.Settings (and valid), and the API
replicas point at the services that are there (the scheduler, the PostgreSQL job store)."""

from __future__ import annotations

import json
import re
import subprocess
from urllib.parse import urlsplit

import pytest
import yaml

from service.settings import Settings
from tests.conftest import ROOT
from tests.service.procs import VENV_BIN

COMPOSE = yaml.safe_load((ROOT / "compose.yaml").read_text(encoding="utf-8"))
SERVICES: dict[str, dict] = COMPOSE["services"]
SETTING_NAMES = {f"FLATTEN_{name.upper()}" for name in Settings.model_fields}


def _environment(service: dict) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):  # the "KEY=value" form
        env = dict(item.split("=", 1) for item in env)
    return {key: str(value) for key, value in env.items()}


def _image_cmd() -> list[str]:
    """The Dockerfile's CMD (the exec form), what a service without a command runs."""
    lines = [line for line in (ROOT / "Dockerfile").read_text().splitlines()
             if line.startswith("CMD ")]
    return json.loads(lines[-1][4:])


def _command(service: dict) -> list[str]:
    command = service.get("command")
    if command is None and service.get("image") == "flatten-service":
        return _image_cmd()
    return command if isinstance(command, list) else (command or "").split()


def _options(program: list[str]) -> set[str]:
    """The ``--options`` a program's ``--help`` lists."""
    out = subprocess.run([str(VENV_BIN / program[0]), *program[1:], "--help"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return set(re.findall(r"--[a-z][a-z0-9-]*", out.stdout))


def _apis() -> dict[str, dict]:
    return {name: s for name, s in SERVICES.items()
            if any(k.startswith("FLATTEN_") for k in _environment(s))}


def test_compose_names_only_settings_and_valid_values(monkeypatch):
    for name, service in SERVICES.items():
        env = _environment(service)
        unknown = {k for k in env if k.startswith("FLATTEN_")} - SETTING_NAMES
        assert not unknown, f"{name}: {sorted(unknown)} are not Settings fields"
    assert _apis(), "no service runs the API"
    for name, service in _apis().items():
        with monkeypatch.context() as m:
            for key in SETTING_NAMES:
                m.delenv(key, raising=False)
            for key, value in _environment(service).items():
                m.setenv(key, value)
            settings = Settings(_env_file=None)  # raises on a value the service refuses
        assert settings.job_store and settings.dask_scheduler, name


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_compose_command_is_accepted_by_its_program(name):
    service = SERVICES[name]
    if service.get("image") != "flatten-service":
        return  # another project's image (postgres): its own entry point
    command = _command(service)
    if command[0] == "uvicorn":
        assert command[1:3] == ["--factory", "service.app:create_app"], command
        program = ["uvicorn"]
    else:
        assert command[0] == "dask" and command[1] in ("scheduler", "worker"), command
        program = command[:2]
    given = {arg.split("=")[0] for arg in command if arg.startswith("--")}
    assert given <= _options(program), given - _options(program)


def test_compose_apis_reach_the_scheduler_and_the_job_store():
    scheduler_port = SERVICES["scheduler"]["command"][
        SERVICES["scheduler"]["command"].index("--port") + 1]
    assert f"tcp://scheduler:{scheduler_port}" in SERVICES["worker"]["command"]
    pg = _environment(SERVICES["postgres"])
    for name, service in _apis().items():
        env = _environment(service)
        assert env["FLATTEN_DASK_SCHEDULER"] == f"tcp://scheduler:{scheduler_port}"
        url = urlsplit(env["FLATTEN_JOB_STORE"])
        assert url.scheme == "postgresql" and url.hostname in SERVICES, url
        assert (url.username, url.password, url.path.lstrip("/")) == (
            pg["POSTGRES_USER"], pg["POSTGRES_PASSWORD"], pg["POSTGRES_DB"]), name
        assert str(url.port or 5432) in SERVICES[url.hostname]["expose"]
        assert url.hostname in service["depends_on"] and "scheduler" in service["depends_on"]
    # the image can speak to it: psycopg comes with the postgres extra
    installs = re.findall(r'pip install "\.\[([a-z,]+)\]"', (ROOT / "Dockerfile").read_text())
    assert any("postgres" in extras.split(",") for extras in installs), installs
