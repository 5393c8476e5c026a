"""The architecture's layers, checked where they matter: what importing a flight-layer module loads, the
import-linter contracts in pyproject.toml, and no import cycles anywhere in the project."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("app", "models", "firmware_interface", "sim_bridge")

# Entry modules of the flight layer: importing one must load neither torch, the simulator nor offline code.
FLIGHT_ENTRIES = ["app.pipeline", "firmware_interface.mavsdk_link", "models.perception", "models.switcher",
                  "app.fly", "app.flight", "app.flight_core", "app.assemble"]
# The pure core loads no model code at all.
CORE_ENTRIES = ["app.pipeline", "app.planners", "app.features", "app.gate_filter", "app.camera",
                "firmware_interface.protocol"]


def _loaded_after_import(module: str) -> list[str]:
    code = f"import json, sys; import {module}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _is_under(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


@pytest.mark.parametrize("module", FLIGHT_ENTRIES)
def test_flight_layer_loads_no_torch_simulator_or_training(module: str) -> None:
    loaded = _loaded_after_import(module)
    bad = [m for m in loaded if _is_under(m, "torch") or _is_under(m, "sim_bridge")
           or _is_under(m, "models.training")]
    assert not bad, f"importing {module} loads {bad[:8]}"


@pytest.mark.parametrize("module", CORE_ENTRIES)
def test_core_loads_no_model_code(module: str) -> None:
    loaded = _loaded_after_import(module)
    bad = [m for m in loaded if _is_under(m, "models") or _is_under(m, "sim_bridge") or _is_under(m, "torch")]
    assert not bad, f"importing {module} loads {bad[:8]}"


def test_import_contracts_hold() -> None:
    exe = Path(sys.executable).with_name("lint-imports")
    lint = str(exe) if exe.is_file() else shutil.which("lint-imports")
    # import-linter is a dev dependency: a missing one must fail, never hide the contracts.
    assert lint is not None, "lint-imports (import-linter) is not installed: pip install -e '.[dev]'"
    out = subprocess.run([lint, "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]


def test_no_import_cycles() -> None:
    """No module imports itself back through any chain (function-local imports included). import-linter's
    `acyclic_siblings` contract sees only cycles between siblings; this sees every module-level cycle."""
    import grimp  # import-linter's own graph builder: installed with it, never skipped
    graph = grimp.build_graph(*PACKAGES)
    modules = sorted(graph.modules)
    edges = {m: sorted(graph.find_modules_directly_imported_by(m) & graph.modules) for m in modules}
    # Tarjan's strongly connected components, iteratively.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    for root in modules:
        if root in index:
            continue
        work = [(root, 0)]
        while work:
            v, i = work.pop()
            if i == 0:
                index[v] = low[v] = len(index)
                stack.append(v)
                on_stack.add(v)
            if i < len(edges[v]):
                work.append((v, i + 1))
                w = edges[v][i]
                if w not in index:
                    work.append((w, 0))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            if low[v] == index[v]:
                component = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    component.append(w)
                    if w == v:
                        break
                if len(component) > 1:
                    cycles.append(sorted(component))
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[v])
    assert not cycles, f"import cycles: {cycles}"
