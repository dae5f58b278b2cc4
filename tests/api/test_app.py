"""Assembling the server: settings from the environment, one server per runs directory, the
backends that exist, `python server.py`."""

from __future__ import annotations

import pytest

from dexdash.api import Settings, create_app
from dexdash.api.serve import main
from dexdash.errors import DexdashError
from tests.helpers.server import start_server


def test_settings_come_from_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("DEXDASH_TOKEN", "abc")
    monkeypatch.setenv("DEXDASH_RUNS_DIR", str(tmp_path))
    monkeypatch.setenv("DEXDASH_PORT", "9001")
    settings = Settings(port=9002)
    assert settings.token.get_secret_value() == "abc"
    assert settings.runs_dir == tmp_path and settings.port == 9002
    assert settings.store_path.parent == tmp_path
    assert settings.workers >= 1 and settings.host == "127.0.0.1"
    monkeypatch.setenv("DEXDASH_TOKEN", "")
    assert Settings().token is None


def test_a_ray_address_needs_the_ray_backend(tmp_path, capsys):
    with pytest.raises(DexdashError, match="--ray_address 'auto' needs --backend ray"):
        create_app(Settings(runs_dir=tmp_path, ray_address="auto"))
    assert main(["--ray_address", "auto", "--runs_dir", str(tmp_path)]) == 2
    assert "--ray_address 'auto' needs --backend ray" in capsys.readouterr().err
    assert Settings(ray_address="").ray_address is None


def test_a_second_server_on_the_same_runs_dir_is_refused(server, capfd):
    with pytest.raises(RuntimeError, match="did not start"):
        start_server(Settings(runs_dir=server.settings.runs_dir, workers=1))
    assert "another dexdash server is using" in capfd.readouterr().err
    with server.client() as client:
        assert client.get("/api/health").json()["status"] == "ok"


def test_listening_beyond_loopback_needs_a_token_or_insecure(tmp_path, capsys):
    with pytest.raises(DexdashError, match="set DEXDASH_TOKEN, or pass --insecure"):
        create_app(Settings(runs_dir=tmp_path, host="0.0.0.0"))
    create_app(Settings(runs_dir=tmp_path, host="0.0.0.0", token="t"))
    create_app(Settings(runs_dir=tmp_path, host="0.0.0.0", insecure=True))
    create_app(Settings(runs_dir=tmp_path, host="localhost"))
    assert main(["--host", "0.0.0.0", "--runs_dir", str(tmp_path)]) == 2
    assert "--insecure" in capsys.readouterr().err
    assert main(["--robot_agents", "nohost", "--runs_dir", str(tmp_path)]) == 2
    assert "--robot_agents: Value error, a robot address is HOST:PORT" in capsys.readouterr().err
