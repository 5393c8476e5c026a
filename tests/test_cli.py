"""The command line: JSON contract, stubs that say so, and one-line errors for bad input."""

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from app.cli import main


def run_cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_sim_lockstep_json_contract(tmp_path: Path) -> None:
    proc = run_cli("sim", "--transport", "lockstep", "--track", "paper", "--noise", "none", "--quiet",
                   "--json", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result == json.loads((tmp_path / "result.json").read_text())
    assert result["success"] is True and result["crash"] is None
    assert result["gates_passed"] == result["gates_total"] == 7
    assert isinstance(result["lap_time_s"], float) and result["planner_share"] == {"scripted": 1.0}


@pytest.mark.slow
def test_malformed_track_file_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"name": "x", "gates": [{"position_ned_m": [1, 2], "yaw_rad": 0}], '
                   '"start": {"position_ned_m": [0, 0, 0], "yaw_rad": 0}}')
    for cmd in (["sitl", "--mavlink", "udpin://127.0.0.1:0", "--camera-port", "-1"], ["sim"]):
        proc = run_cli(*cmd, "--track", str(bad), timeout=30)
        assert proc.returncode == 2
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "gates[0].position_ned_m" in lines[0], proc.stderr


def test_unknown_preset_is_one_line() -> None:
    proc = run_cli("sitl", "--mavlink", "udpin://127.0.0.1:0", "--noise", "fog", "--camera-port", "-1", timeout=30)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "fog" in proc.stderr


def test_port_in_use_is_one_line() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
        proc = run_cli("sitl", "--mavlink", f"udpin://127.0.0.1:{port}", "--camera-port", "-1", timeout=30)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(port) in lines[0], proc.stderr


def test_camera_port_in_use_is_one_line() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        port = sock.getsockname()[1]
        proc = run_cli("sitl", "--mavlink", "udpin://127.0.0.1:0", "--camera-port", str(port), timeout=30)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_fly_with_a_missing_config_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fly", "--config", "no-such-dir/x.toml"]) == 2
    err = capsys.readouterr().err
    assert "cannot read" in err and len(err.strip().splitlines()) == 1
