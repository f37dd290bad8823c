"""Station settings: file < environment < flags, every setting documented and checked."""

from __future__ import annotations

import argparse
import tomllib

import pytest

from gcs.settings import (
    SETTINGS,
    Settings,
    SettingsError,
    add_arguments,
    describe,
    example_toml,
    load,
    secret_warnings,
)

TOKEN = "a-long-enough-operator-token"


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(list(argv))


def test_defaults_bind_loopback_and_need_no_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no ./gcs.toml here
    settings, origin = load(_args(), environ={})
    assert settings == Settings()
    assert settings.rest_host == settings.dashboard_host == "127.0.0.1"
    assert set(origin.values()) == {"default"}


def test_file_then_environment_then_flag(tmp_path):
    path = tmp_path / "station.toml"
    path.write_text('rest_port = 8100\ndashboard_port = 8180\nframe = "x"\n')
    env = {"GCS_REST_PORT": "8200"}
    settings, origin = load(_args("--config", str(path), "--dashboard-port", "8300"), env)
    assert (settings.rest_port, settings.dashboard_port, settings.frame) == (8200, 8300, "x")
    assert origin["rest_port"] == "GCS_REST_PORT"
    assert origin["dashboard_port"] == "command line"
    assert origin["frame"] == str(path)
    assert origin["connect"] == "default"


def test_config_file_from_the_environment_and_the_working_directory(tmp_path, monkeypatch):
    (tmp_path / "other.toml").write_text('record_dir = "elsewhere"\n')
    settings, _ = load(_args(), {"GCS_CONFIG": str(tmp_path / "other.toml")})
    assert settings.record_dir == "elsewhere"
    monkeypatch.chdir(tmp_path)
    (tmp_path / "gcs.toml").write_text("action_timeout_s = 2.5\n")
    settings, origin = load(_args(), {})
    assert settings.action_timeout_s == 2.5 and origin["action_timeout_s"] == "gcs.toml"


@pytest.mark.parametrize("content, message", [
    ("rest_prot = 1\n", "unknown settings rest_prot"),
    ("rest_port = \n", "not valid TOML"),
    ('rest_port = "eighty"\n', "rest_port must be int"),
    ("rest_port = true\n", "rest_port must be int"),
    ("rest_port = 70000\n", "port number"),
    ('operator_token = "short"\n', "at least 16"),
    ('signing_key = "xyz"\n', "hexadecimal"),
    ('signing_key = "00ff"\n', "64 hex"),
    ('frame = "hexa"\n', "plus or x"),
    ("action_timeout_s = 0\n", "positive"),
    ("estimate_rate_hz = 30.0\n", "must not exceed publish_rate_hz"),
    ("motor_lag_s = -0.01\n", "motor_lag_s must be between 0 and 1 s"),
    ("dashboard_scene_rate_hz = 0.5\n", "dashboard_scene_rate_hz must be 1-30"),
])
def test_bad_files_are_one_clear_error(tmp_path, content, message):
    path = tmp_path / "bad.toml"
    path.write_text(content)
    with pytest.raises(SettingsError, match=message):
        load(_args("--config", str(path)), {})


def test_bad_environment_and_missing_file(tmp_path):
    with pytest.raises(SettingsError, match="GCS_REST_PORT: rest_port must be int"):
        load(_args(), {"GCS_REST_PORT": "http"})
    with pytest.raises(SettingsError, match="no such settings file"):
        load(_args("--config", str(tmp_path / "missing.toml")), {})


def test_signing_key_and_token(tmp_path):
    key = "ab" * 32
    settings, _ = load(_args("--signing-key", key, "--operator-token", TOKEN), {})
    assert settings.signing_key_bytes == bytes.fromhex(key)
    assert Settings().signing_key_bytes is None


def test_describe_documents_every_setting_and_hides_secrets():
    settings = Settings(operator_token=TOKEN, signing_key="cd" * 32)
    text = describe(settings, {s.name: "default" for s in SETTINGS})
    assert len(text.splitlines()) == len(SETTINGS)
    assert TOKEN not in text and "cd" * 32 not in text and "(set)" in text
    for s in SETTINGS:
        assert s.name in text and s.help in text


def test_the_example_file_is_complete_and_loads_as_the_defaults(tmp_path):
    text = example_toml()
    assert set(tomllib.loads(text)) == {s.name for s in SETTINGS}
    path = tmp_path / "gcs.toml"
    path.write_text(text)
    settings, _ = load(_args("--config", str(path)), {})
    assert settings == Settings()


# -- where the operator token comes from -------------------------------------------------------
def _token_file(tmp_path, text: str, mode: int) -> str:
    path = tmp_path / "operator.token"
    path.write_text(text)
    path.chmod(mode)
    return str(path)


def test_the_token_from_a_private_file_is_stripped_and_quiet(tmp_path):
    path = _token_file(tmp_path, f"  {TOKEN}\n\n", 0o600)
    settings, origin = load(_args("--operator-token-file", path), {})
    assert settings.read_operator_token() == TOKEN
    assert secret_warnings(settings, origin) == []
    assert path in describe(settings, origin) and TOKEN not in describe(settings, origin)


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o644])
def test_a_token_file_others_can_read_is_a_warning(tmp_path, mode):
    path = _token_file(tmp_path, TOKEN, mode)
    settings, origin = load(_args(), {"GCS_OPERATOR_TOKEN_FILE": path})
    assert settings.read_operator_token() == TOKEN
    [warning] = secret_warnings(settings, origin)
    assert "readable by other users" in warning and f"chmod 600 {path}" in warning


@pytest.mark.parametrize("text, message", [("short\n", "at least 16"), ("", "at least 16")])
def test_a_bad_token_file_is_one_clear_error(tmp_path, text, message):
    settings = Settings(operator_token_file=_token_file(tmp_path, text, 0o600))
    with pytest.raises(SettingsError, match=message):
        settings.read_operator_token()
    with pytest.raises(SettingsError, match="cannot read it"):
        Settings(operator_token_file=str(tmp_path / "missing")).read_operator_token()
    with pytest.raises(SettingsError, match="not both"):
        Settings(operator_token=TOKEN, operator_token_file=str(tmp_path / "x"))


def test_the_token_from_the_environment_is_quiet(tmp_path):
    settings, origin = load(_args(), {"GCS_OPERATOR_TOKEN": TOKEN})
    assert settings.read_operator_token() == TOKEN and origin["operator_token"] == (
        "GCS_OPERATOR_TOKEN")
    assert secret_warnings(settings, origin) == []


def test_secrets_on_the_command_line_are_a_warning(tmp_path):
    settings, origin = load(_args("--operator-token", TOKEN, "--signing-key", "ab" * 32), {})
    assert settings.read_operator_token() == TOKEN
    token, key = secret_warnings(settings, origin)
    assert token.startswith("--operator-token on the command line is visible to every user")
    assert "operator_token_file" in token and "GCS_OPERATOR_TOKEN" in token
    assert key.startswith("--signing-key") and "GCS_SIGNING_KEY" in key
    assert TOKEN not in token + key


def test_a_settings_file_holding_the_token_should_be_private(tmp_path):
    path = tmp_path / "gcs.toml"
    path.write_text(f'operator_token = "{TOKEN}"\n')
    path.chmod(0o644)
    settings, origin = load(_args("--config", str(path)), {})
    [warning] = secret_warnings(settings, origin)
    assert "settings file holding operator_token" in warning
    path.chmod(0o600)
    assert secret_warnings(settings, origin) == []
