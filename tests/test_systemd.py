"""The systemd unit and the drone's config agree, and systemd accepts the unit."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

from app.flight.config import load_config
from app.flight.signals import StartKind, StartTrigger

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "systemd" / "uds.service"


def _unit() -> dict[str, list[str]]:
    keys: dict[str, list[str]] = {}
    for line in UNIT.read_text().splitlines():
        if line and not line.startswith(("#", "[")) and "=" in line:
            k, v = line.split("=", 1)
            keys.setdefault(k, []).append(v)
    return keys


def _systemd_analyze() -> str:
    exe = shutil.which("systemd-analyze")
    assert exe is not None, "systemd-analyze is needed to check the unit (it comes with systemd)"
    return exe


def test_systemd_verifies_the_unit() -> None:
    out = subprocess.run([_systemd_analyze(), "verify", str(UNIT)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and not out.stderr.strip(), out.stderr


def test_the_unit_is_hardened_to_an_ok_exposure() -> None:
    out = subprocess.run([_systemd_analyze(), "security", "--offline=yes", str(UNIT)], capture_output=True,
                         text=True, timeout=60)
    m = re.search(r"Overall exposure level for uds\.service: ([0-9.]+) (\w+)", out.stdout)
    assert m is not None, out.stdout[-500:] + out.stderr
    assert float(m.group(1)) <= 4.9 and m.group(2) == "OK"  # systemd's own scale: ≤ 4.9 is "OK"


def test_the_unit_notifies_restarts_and_runs_as_its_own_user() -> None:
    u = _unit()
    assert u["Type"] == ["notify"] and u["Restart"] == ["on-failure"] and float(u["WatchdogSec"][0]) > 0
    assert u["User"] == ["uds"] and set(u["SupplementaryGroups"][0].split()) == {"dialout", "video"}
    assert "PrivateDevices" not in u and u["DevicePolicy"] == ["closed"]  # hiding the devices hides the UART
    assert u["NoNewPrivileges"] == ["yes"] and u["ProtectSystem"] == ["strict"] and u["PrivateTmp"] == ["yes"]
    assert u["ExecStart"][0].split()[-2:] == ["--config", "/etc/uds/uds.toml"]


def test_the_drones_config_fits_the_unit() -> None:
    """What /etc/uds/uds.toml (installed from systemd/uds.toml) names is what the unit lets it reach."""
    cfg = load_config(ROOT / "systemd" / "uds.toml")
    u = _unit()
    assert u["ReadWritePaths"] == [cfg.log.dir]
    uart = cfg.link.url.removeprefix("serial://").rsplit(":", 1)[0]
    allowed = [a.split()[0] for a in u["DeviceAllow"]]
    assert uart in allowed and "char-video4linux" in allowed
    trigger = StartTrigger.parse(cfg.mission.start)
    assert trigger.kind is StartKind.FILE and trigger.path is not None
    assert trigger.path.parent == Path("/run") / u["RuntimeDirectory"][0]  # a file the uds user may create
    assert cfg.link.connect_timeout_s >= 3600 and cfg.camera.wait_s >= 3600  # waits at boot, no restart loop
