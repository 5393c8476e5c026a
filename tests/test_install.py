"""The lean install: the base package alone (no torch, no onnx) in a fresh venv flies the simulator."""

from __future__ import annotations

import shutil
import subprocess
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


# Needs the package registry: `make test-install` (CI runs it after the suite).
@pytest.mark.install
def test_the_base_install_flies_the_simulator_without_torch(tmp_path: Path) -> None:
    src = tmp_path / "src"  # a copy: pip builds in the source tree, and the checkout stays clean
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for pkg in ("app", "models", "firmware_interface", "sim_bridge"):
        shutil.copytree(ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pt", "cards"))
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    py = env_dir / "bin" / "python"
    # The base dependencies come from the package registry, as on a drone's computer.
    out = subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--no-compile",
                          str(src)],
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    check = subprocess.run([str(py), "-c", "import importlib.util as u; print(u.find_spec('torch'), "
                            "u.find_spec('onnx'))"], capture_output=True, text=True, timeout=60)
    assert check.stdout.split() == ["None", "None"], check.stdout  # the lean install has neither
    uds = env_dir / "bin" / "uds"
    fly = subprocess.run([str(uds), "sim", "--planner", "uds", "--transport", "lockstep", "--track", "paper",
                          "--perception-backend", "onnx", "--quiet", "--json"], capture_output=True, text=True,
                         timeout=600, cwd=tmp_path)
    assert fly.returncode == 0, fly.stderr[-2000:]
    assert '"success": true' in fly.stdout.splitlines()[-1]
    train = subprocess.run([str(uds), "train", "switcher", "--out", str(tmp_path / "w")], capture_output=True,
                           text=True, timeout=120, cwd=tmp_path)
    assert train.returncode == 2 and "uds[train]" in train.stderr and len(train.stderr.strip().splitlines()) == 1
