"""The ROS 2 bridge's settings (rakcd/daemon/config/settings.py): off by default, commands off by
default, the domain from ROS_DOMAIN_ID as ROS 2 reads it, names checked."""

from __future__ import annotations

import pytest

from rakcd.daemon.config.load import load_config
from rakcd.daemon.config.settings import ConfigError


def _cfg(monkeypatch: pytest.MonkeyPatch, *argv: str, env: str | None = None):
    if env is None:
        monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    else:
        monkeypatch.setenv("ROS_DOMAIN_ID", env)
    return load_config(["--port", "/dev/null", *argv])[0]


def test_off_by_default_and_commands_off(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = _cfg(monkeypatch)
    assert cfg.ros2 is False and cfg.ros2_commands is False
    assert cfg.ros2_domain_id == 0 and cfg.ros2_namespace == "/servo_node"
    assert cfg.ros2_rate_hz == 100.0
    cfg = _cfg(monkeypatch, "--ros2", "--ros2-namespace", "/arm1/servo")
    assert cfg.ros2 is True and cfg.ros2_commands is False and cfg.ros2_namespace == "/arm1/servo"


def test_the_domain_comes_from_ros_domain_id(monkeypatch: pytest.MonkeyPatch) -> None:
    assert _cfg(monkeypatch, env="42").ros2_domain_id == 42
    assert _cfg(monkeypatch, "--ros2-domain-id", "7", env="42").ros2_domain_id == 7
    with pytest.raises(ConfigError, match="ROS_DOMAIN_ID='x1' is not an integer"):
        _cfg(monkeypatch, env="x1")
    with pytest.raises(ConfigError, match="ros2_domain_id.*between 0 and 232"):
        _cfg(monkeypatch, "--ros2-domain-id", "233")


@pytest.mark.parametrize("ns", ["servo_node", "/1arm", "/a//b", "/a/", "/a b"])
def test_a_namespace_is_an_absolute_ros_name(monkeypatch: pytest.MonkeyPatch, ns: str) -> None:
    with pytest.raises(ConfigError, match="ros2_namespace"):
        _cfg(monkeypatch, "--ros2-namespace", ns)


def test_the_rate_has_a_range(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ConfigError, match="ros2_rate_hz"):
        _cfg(monkeypatch, "--ros2-rate-hz", "1000")


def test_without_the_extra_the_bridge_is_off_and_says_why(monkeypatch: pytest.MonkeyPatch,
                                                          caplog: pytest.LogCaptureFixture) -> None:
    import sys
    from types import SimpleNamespace

    monkeypatch.setitem(sys.modules, "cyclonedds", None)       # import cyclonedds fails
    for name in [m for m in sys.modules if m.startswith(("cyclonedds.", "rakcd.daemon.service.ros2"))]:
        monkeypatch.delitem(sys.modules, name)
    from rakcd.daemon.service.ros2 import bridge
    from rakcd.io.robots import load_robot

    cfg = SimpleNamespace(ros2=True, robot="puma562")
    assert bridge.create(cfg, load_robot("puma562"), 6, lambda: None, {}) is None
    assert "cyclonedds is not installed (pip install 'rakcd[ros2]')" in caplog.text
    assert bridge.create(SimpleNamespace(ros2=False), None, 6, lambda: None, {}) is None
