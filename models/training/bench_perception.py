"""`uds bench perception`: per-tick perception latency (DroNet on the newest frame + CovNet on the buffer) for
each backend and thread count, the naive alternative (DroNet re-run over all 12 frames, then CovNet) beside
it, and the resident memory of a fresh process that has loaded perception and run it.

Frames are fixed-seed random 200×200 RGB images: the networks' cost does not depend on the content.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.core.results import Result
from models.runtime.perception import SEQ_LEN, Perception, default_paths, load_perception


@dataclass(frozen=True)
class TickTiming(Result):
    median_ms: float
    p99_ms: float
    mean_ms: float
    n: int


@dataclass(frozen=True)
class Fastest(Result):
    """The configuration with the lowest p99 per tick (ties: median)."""

    backend: str
    config: str  # threads_N
    median_ms: float
    p99_ms: float
    mean_ms: float
    n: int


@dataclass(frozen=True)
class PerceptionBench(Result):
    seconds_per_section: float
    providers_available: tuple[str, ...]  # what this onnxruntime offers (the CPU figures are measured)
    # by backend: "files", one {"tick", "naive_12_frames"} entry per "threads_N", and "memory"
    backends: dict[str, dict[str, Any]]
    fastest: Fastest
    novelty_us: float | None = None  # the novelty score alone (part of every tick), µs; None without it


def _stats_ms(samples: list[float]) -> TickTiming:
    a = np.asarray(samples) * 1e3
    return TickTiming(round(float(np.median(a)), 3), round(float(np.percentile(a, 99)), 3),
                      round(float(a.mean()), 3), len(a))


def _time_ticks(p: Perception, images: np.ndarray, seconds: float) -> TickTiming:
    for img in images[:SEQ_LEN + 5]:  # warm up: fill the buffer, let the backend allocate
        p.step(img)
    samples: list[float] = []
    t_end = time.perf_counter() + seconds
    k = 0
    while time.perf_counter() < t_end or len(samples) < 50:
        t0 = time.perf_counter()
        p.step(images[k % len(images)])
        samples.append(time.perf_counter() - t0)
        k += 1
    return _stats_ms(samples)


def _time_naive(p: Perception, images: np.ndarray, seconds: float) -> TickTiming:
    """DroNet over the last 12 frames every tick (what the ring buffer avoids), then CovNet."""
    b = p.backend
    samples: list[float] = []
    t_end = time.perf_counter() + seconds
    k = 0
    while time.perf_counter() < t_end or len(samples) < 10:
        t0 = time.perf_counter()
        seq = np.stack([b.dronet(images[(k + j) % len(images)])[:4] for j in range(SEQ_LEN)])
        b.covnet(seq.astype(np.float32))  # DroNet's outputs are normalised already
        samples.append(time.perf_counter() - t0)
        k += 1
    return _stats_ms(samples)


_RSS_SNIPPET = """
import json, sys, numpy as np
from models.runtime.perception import load_perception
p = load_perception(sys.argv[1], sys.argv[2], sys.argv[3], threads=1)
img = np.random.default_rng(0).integers(0, 256, (200, 200, 3), dtype=np.uint8)
for _ in range(30):
    p.step(img)
rss = peak = 0
for line in open('/proc/self/status'):
    if line.startswith('VmRSS:'):
        rss = int(line.split()[1])
    if line.startswith('VmHWM:'):
        peak = int(line.split()[1])
print(json.dumps({'rss_mb': round(rss / 1024, 1), 'peak_rss_mb': round(peak / 1024, 1),
                  'torch_imported': 'torch' in sys.modules}))
"""


def _rss(backend: str, dronet: Path, covnet: Path) -> dict[str, Any]:
    out = subprocess.run([sys.executable, "-c", _RSS_SNIPPET, backend, str(dronet), str(covnet)],
                         capture_output=True, text=True, timeout=300, check=False)
    if out.returncode != 0:
        return {"error": (out.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_bench_perception(seconds: float = 3.0, threads: tuple[int, ...] = (1, 2),
                         weights_dir: str | Path | None = None) -> PerceptionBench:
    import importlib.util

    import onnxruntime as ort

    images = np.random.default_rng(0).integers(0, 256, (32, 200, 200, 3), dtype=np.uint8)
    backends: dict[str, dict[str, Any]] = {}
    # torch is the `train` extra: on a lean install only the ONNX backend is measured
    for backend in ("onnx", "torch") if importlib.util.find_spec("torch") is not None else ("onnx",):
        d, c = default_paths(backend) if weights_dir is None else default_paths(backend, weights_dir)
        entry: dict[str, Any] = {"files": [str(d), str(c)]}
        for n in threads:
            p = load_perception(backend, d, c, threads=n)
            entry[f"threads_{n}"] = {"tick": _time_ticks(p, images, seconds),
                                     "naive_12_frames": _time_naive(p, images, seconds / 2)}
        entry["memory"] = _rss(backend, d, c)
        backends[backend] = entry
    # "Fastest" for a real-time loop: the lowest p99 (ties: median), not the lowest median alone.
    best = min(((b, k, v["tick"]) for b, e in backends.items() for k, v in e.items() if k.startswith("threads_")),
               key=lambda t: (t[2].p99_ms, t[2].median_ms))
    b, k, t = best
    onnx = load_perception("onnx", *(default_paths("onnx") if weights_dir is None
                                     else default_paths("onnx", weights_dir)), threads=1)
    novelty_us = None
    if onnx.novelty is not None:
        feats = np.asarray(onnx.backend.dronet(images[0])[5:], np.float32)
        n_calls = 20_000
        t0 = time.perf_counter()
        for _ in range(n_calls):
            onnx.novelty.score(feats)
        novelty_us = round(1e6 * (time.perf_counter() - t0) / n_calls, 2)
    return PerceptionBench(seconds, tuple(ort.get_available_providers()), backends,
                           Fastest(b, k, t.median_ms, t.p99_ms, t.mean_ms, t.n), novelty_us)


def print_bench(result: PerceptionBench) -> None:
    print(f"onnxruntime providers here: {', '.join(result.providers_available)}")
    print("perception per tick (DroNet + CovNet), and the naive 12-frame recompute:")
    for b, e in result.backends.items():
        for k, v in e.items():
            if k.startswith("threads_"):
                t, n = v["tick"], v["naive_12_frames"]
                print(f"  {b:5s} {k.replace('_', ' '):9s}: tick median {t.median_ms:.2f} ms, p99 "
                      f"{t.p99_ms:.2f} ms | naive median {n.median_ms:.1f} ms, p99 {n.p99_ms:.1f} ms")
        m = e["memory"]
        if "error" in m:
            print(f"  {b:5s} memory: {m['error']}")
        else:
            print(f"  {b:5s} memory: RSS {m['rss_mb']} MB (peak {m['peak_rss_mb']} MB), torch imported: "
                  f"{m['torch_imported']}")
    f = result.fastest
    print(f"fastest (lowest p99): {f.backend} {f.config}: median {f.median_ms} ms, p99 {f.p99_ms} ms")
    if result.novelty_us is not None:
        print(f"novelty score (inside every tick): {result.novelty_us} µs")
