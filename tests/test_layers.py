"""The architecture's layers, checked where they matter: what importing a flight-path module loads at run time
(function-local imports included, which import-linter's static contracts allow by name), and the import-linter
contracts in pyproject.toml (layers by package, the torch rules, no import cycles at any depth)."""

from __future__ import annotations

import json
import pkgutil
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _modules(*packages: str) -> list[str]:
    """Every module in the given packages, found by folder: a new module is checked without being listed."""
    out: list[str] = []
    for pkg in packages:
        out.append(pkg)
        for info in pkgutil.walk_packages([str(ROOT / pkg.replace(".", "/"))], prefix=pkg + "."):
            out.append(info.name)
    return sorted(out)


def _loaded_after_import(modules: list[str]) -> list[str]:
    code = f"import importlib, json, sys; [importlib.import_module(m) for m in {modules!r}]; " \
           "print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _under(name: str, *packages: str) -> bool:
    return any(name == p or name.startswith(p + ".") for p in packages)


FLIGHT_PATH = ("app.core", "app.flight", "app.field", "firmware_interface", "models.runtime")
OFFLINE = ("torch", "sim_bridge", "models.training", "models.nets", "app.cli")


@pytest.mark.slow
@pytest.mark.parametrize("package", FLIGHT_PATH)
def test_flight_path_loads_no_torch_simulator_or_training(package: str) -> None:
    modules = _modules(package)
    assert len(modules) > 1, f"no modules found under {package}"
    bad = [m for m in _loaded_after_import(modules) if _under(m, *OFFLINE)]
    assert not bad, f"importing {package} loads {bad[:8]}"


@pytest.mark.slow
@pytest.mark.parametrize("package", ["app.core", "firmware_interface"])
def test_core_and_edges_load_no_model_code(package: str) -> None:
    bad = [m for m in _loaded_after_import(_modules(package)) if _under(m, "models", "app.flight", *OFFLINE)]
    assert not bad, f"importing {package} loads {bad[:8]}"


def test_import_contracts_hold() -> None:
    exe = Path(sys.executable).with_name("lint-imports")
    lint = str(exe) if exe.is_file() else shutil.which("lint-imports")
    # import-linter is a dev dependency: a missing one must fail, never hide the contracts.
    assert lint is not None, "lint-imports (import-linter) is not installed: pip install -e '.[dev]'"
    out = subprocess.run([lint, "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
