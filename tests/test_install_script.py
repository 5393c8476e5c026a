"""`systemd/install.sh` in a staging root (UDS_DESTDIR), with the commands that would change this machine
(useradd, usermod, userdel, chown, systemctl) replaced by ones that log their calls, and Python by one that
makes a venv of logging stand-ins (installing the package itself is `tests/test_install.py`'s job): it
installs, keeps an edited config on a second run, and `--uninstall` reverses it."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# A Python whose `-m venv DIR` makes DIR/bin/{python,pip,uds} that log their calls.
PYTHON = """#!/bin/sh
echo "python $*" >> "{log}"
if [ "$1" = "-m" ] && [ "$2" = "venv" ]; then
  mkdir -p "$3/bin"
  for tool in python pip uds; do
    printf '#!/bin/sh\necho "%s $*" >> "{log}"\n[ "$1" = show ] && echo "Version: 0.1.0"\nexit 0\n' "$tool" \
      > "$3/bin/$tool"
    chmod +x "$3/bin/$tool"
  done
fi
exit 0
"""
SHIM = """#!/bin/sh
echo "$(basename "$0") $*" >> "{log}"
case "$(basename "$0")" in
  id) if [ "$1" = "-u" ]; then echo 0; exit 0; fi; [ -e "{state}/user" ] ;;
  useradd) touch "{state}/user" ;;
  userdel) rm -f "{state}/user" ;;
esac
"""


def _run(root: Path, bin_dir: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "UDS_DESTDIR": str(root),
           "UDS_PYTHON": str(bin_dir / "python3")}
    return subprocess.run(["bash", str(ROOT / "systemd" / "install.sh"), *args], env=env, capture_output=True,
                          text=True, timeout=600)


@pytest.mark.slow
def test_install_is_idempotent_and_uninstall_reverses_it(tmp_path: Path) -> None:
    root, bin_dir, state = tmp_path / "root", tmp_path / "bin", tmp_path / "state"
    for d in (root, bin_dir, state):
        d.mkdir()
    log = tmp_path / "calls.log"
    for name in ("id", "useradd", "usermod", "userdel", "chown", "systemctl", "python3"):
        shim = bin_dir / name
        shim.write_text((PYTHON if name == "python3" else SHIM).format(log=log, state=state))
        shim.chmod(0o755)
    first = _run(root, bin_dir)
    assert first.returncode == 0, first.stderr[-2000:]
    unit, cfg = root / "etc/systemd/system/uds.service", root / "etc/uds/uds.toml"
    assert unit.read_text() == (ROOT / "systemd" / "uds.service").read_text()
    assert cfg.read_text() == (ROOT / "systemd" / "uds.toml").read_text()
    assert (root / "opt/uds/venv/bin/uds").is_file() and (root / "var/log/uds").is_dir()
    calls = log.read_text().splitlines()
    assert any(c.startswith("useradd --system") and c.endswith(" uds") for c in calls)
    assert "usermod -a -G dialout,video uds" in calls and "systemctl enable uds.service" in calls
    assert any(c.startswith("pip install") and c.endswith(str(ROOT)) for c in calls)  # the checkout itself
    assert not any(c.startswith("systemctl start") for c in calls)  # enabled, never started by the installer

    cfg.write_text(cfg.read_text() + "\n# edited on the drone\n")
    log.write_text("")
    second = _run(root, bin_dir)
    assert second.returncode == 0, second.stderr[-2000:]
    assert cfg.read_text().endswith("# edited on the drone\n") and "kept your" in second.stdout
    assert not any(c.startswith("useradd") for c in log.read_text().splitlines())  # the user exists already

    gone = _run(root, bin_dir, "--uninstall")
    assert gone.returncode == 0, gone.stderr[-2000:]
    assert not unit.exists() and not (root / "opt/uds").exists()
    assert cfg.is_file() and (root / "var/log/uds").is_dir()  # the config and the logs stay
    assert "userdel uds" in log.read_text().splitlines() and not (state / "user").exists()
    assert _run(root, bin_dir, "--bogus").returncode == 1
