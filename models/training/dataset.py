"""Perception data: `uds data perception` writes DroNet frame sets and CovNet sequence sets.

Layout under OUT (one folder per product and split):

    OUT/dronet_{train,val,test}/images.npy   (N, 200, 200, 3) uint8 RGB, an .npy memmap (np.load(mmap_mode="r"))
                               /labels.npz   per-frame arrays (FRAME_FIELDS), aligned with images
                               /meta.json    version, config, sizes, seeds, throughput
    OUT/covnet_{train,val,test}/labels.npz   the same per-frame arrays for every 15 Hz frame of each flight
                               /meta.json    + flight_start offsets; sequences = windows of 12 frames

The default sizes, and why they are what they are: models/README.md.

Seeds (each flight's seed is also its course id, renderer style and disturbance schedule seed): DroNet
train from 0, val from 500,000, test from 700,000; CovNet train from 100,000, val from 600,000, test from
800,000; each range must stay below the next (checked), and all below 1,000,000 (benchmark seeds start
there, so no benchmark flight is a training flight).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from models.training.flights import MAX_SEED, VIS_CODES, FrameRecord, draw_flight, family_of, fly
from models.training.results import PerceptionData
from sim_bridge.jobs import JOBS_DIR, ExecConfig, JobStore, run_jobs, save_npz

DATA_VERSION = 2  # 2: + gate_pixels_any
IMAGE_SHAPE = (200, 200, 3)
SEQ_LEN = 12
DRONET_EVERY = 3
SPLITS = ("train", "val", "test")
SEED0 = {"dronet": {"train": 0, "val": 500_000, "test": 700_000},
         "covnet": {"train": 100_000, "val": 600_000, "test": 800_000}}
SEED_END = {"dronet": {"train": 100_000, "val": 600_000, "test": 800_000},
            "covnet": {"train": 500_000, "val": 700_000, "test": MAX_SEED}}
DEFAULT_SIZE = {"dronet": {"train": 60_000, "val": 6_000, "test": 6_000},  # frames
                "covnet": {"train": 20_000, "val": 2_000, "test": 2_000}}  # sequences
DISTANCE_BANDS_M = (0.0, 2.0, 5.0, 10.0, math.inf)  # band k: [edge k, edge k+1)
FRAME_FIELDS = ("seed", "index", "t_s", "gate_index", "pose", "vis", "frac_in_view", "frac_unoccluded", "pixels",
                "gate_pixels_any", "levels", "preset", "band", "speed_m_s", "pos_ned_m", "quat_wxyz",
                "omega_body_rad_s", "vel_body_m_s")


class DataError(ValueError):
    """A data folder that is missing, incomplete or of another version: one line for the CLI."""


@dataclass(frozen=True)
class GenConfig:
    product: str  # "dronet" | "covnet"
    split: str
    size: int  # frames (dronet) or sequences (covnet)
    seed0: int
    seed_end: int
    every: int
    styles: tuple[str, ...] = ("classic",)  # the style families flights are drawn in (`sim_bridge.world.scene`)

    def __post_init__(self) -> None:
        if self.product not in SEED0:
            raise ValueError(f"product must be dronet or covnet, got {self.product!r}")
        if self.split not in SPLITS:
            raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {self.split!r}")
        if self.size < 1 or self.every < 1:
            raise ValueError("size and every must be ≥ 1")
        from sim_bridge.world.scene import STYLE_FAMILIES

        if not self.styles or any(f not in STYLE_FAMILIES for f in self.styles):
            raise ValueError(f"styles must be some of {', '.join(STYLE_FAMILIES)}, got {','.join(self.styles)!r}")
        if not 0 <= self.seed0 < self.seed_end <= MAX_SEED:
            raise ValueError(f"seed range [{self.seed0}, {self.seed_end}) must lie in [0, {MAX_SEED})")


def gen_config(product: str, split: str, size: int | None = None,
               styles: tuple[str, ...] = ("classic",)) -> GenConfig:
    if product not in SEED0:
        raise ValueError(f"product must be dronet or covnet, got {product!r}")
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    return GenConfig(product, split, DEFAULT_SIZE[product][split] if size is None else size,
                     SEED0[product][split], SEED_END[product][split], DRONET_EVERY if product == "dronet" else 1,
                     tuple(styles))


def distance_band(r_m: NDArray[np.float64]) -> NDArray[np.int8]:
    return (np.searchsorted(np.asarray(DISTANCE_BANDS_M[1:-1]), r_m, side="right")).astype(np.int8)


def _rows(seed: int, frames: list[FrameRecord]) -> dict[str, NDArray[Any]]:
    spec = draw_flight(seed)
    from sim_bridge.world.disturbances import PRESETS

    n = len(frames)
    pose = np.array([f.pose for f in frames], np.float32).reshape(n, 4)
    return {
        "seed": np.full(n, seed, np.int32),
        "index": np.array([f.index for f in frames], np.int32),
        "t_s": np.array([f.t_s for f in frames], np.float32),
        "gate_index": np.array([f.gate_index for f in frames], np.int16),
        "pose": pose,
        "vis": np.array([f.vis_code for f in frames], np.int8),
        "frac_in_view": np.array([f.frac_in_view for f in frames], np.float32),
        "frac_unoccluded": np.array([f.frac_unoccluded for f in frames], np.float32),
        "pixels": np.array([f.pixels for f in frames], np.int32),
        "gate_pixels_any": np.array([f.gate_pixels_any for f in frames], np.int32),
        "levels": np.array([f.levels for f in frames], np.float32).reshape(n, 6),
        "preset": np.full(n, PRESETS.index(spec.preset), np.int8),
        "band": distance_band(pose[:, 0].astype(np.float64)),
        "speed_m_s": np.full(n, spec.speed_m_s, np.float32),
        "pos_ned_m": np.array([f.pos_ned_m for f in frames], np.float32).reshape(n, 3),
        "quat_wxyz": np.array([f.quat_wxyz for f in frames], np.float32).reshape(n, 4),
        "omega_body_rad_s": np.array([f.omega_body_rad_s for f in frames], np.float32).reshape(n, 3),
        "vel_body_m_s": np.array([f.vel_body_m_s for f in frames], np.float32).reshape(n, 3),
    }


def flight_job(args: tuple[int, int, bool, tuple[str, ...]]
               ) -> tuple[int, NDArray[np.uint8] | None, dict[str, NDArray[Any]]]:
    """One flight: (seed, images or None, per-frame label arrays). Runs in a worker process."""
    seed, every, images, styles = args
    frames = list(fly(seed, every=every, images=images, families=styles))
    imgs = np.stack([f.image_rgb for f in frames]) if images and frames else None  # type: ignore[misc]
    return seed, imgs, _rows(seed, frames)


def _init_worker(_payload: Any = None) -> None:
    import cv2

    cv2.setNumThreads(1)  # one process per core


def _flights(cfg: GenConfig, images: bool, jobs: ExecConfig, store: JobStore | None
             ) -> Iterator[tuple[int, NDArray[np.uint8] | None, dict[str, NDArray[Any]]]]:
    """Flights in seed order (the same whatever the worker timing), a few at a time ahead of the one the
    caller awaits, on `jobs`' workers."""
    work = [(f"seed-{s}", (s, cfg.every, images, cfg.styles)) for s in range(cfg.seed0, cfg.seed_end)]
    for _, result in run_jobs(flight_job, work, init=_init_worker, cfg=jobs, store=store, ordered=True):
        yield result


def _concat(parts: list[dict[str, NDArray[Any]]]) -> dict[str, NDArray[Any]]:
    return {k: np.concatenate([p[k] for p in parts]) for k in FRAME_FIELDS}


def generate(cfg: GenConfig, out_dir: Path, progress: bool = True, jobs: ExecConfig | None = None,
             fresh: bool = False) -> PerceptionData:
    """Write one product/split to out_dir (files appear complete or not at all); returns its meta.json.
    Each finished flight is kept in out_dir/.jobs until the set is written, so a stopped run started again
    (same settings) skips the flights it made."""
    from tqdm import tqdm

    out_dir.mkdir(parents=True, exist_ok=True)
    for name in ("meta.json", "labels.npz", "images.npy"):
        (out_dir / name).unlink(missing_ok=True)
    if fresh:
        shutil.rmtree(out_dir / JOBS_DIR, ignore_errors=True)
    store = JobStore(out_dir / JOBS_DIR, {"what": "perception data", "version": DATA_VERSION,
                                           **{k: v for k, v in asdict(cfg).items() if k != "size"}})
    t0 = time.perf_counter()
    is_frames = cfg.product == "dronet"
    target = cfg.size if is_frames else cfg.size * SEQ_LEN
    tmp_images = out_dir / "images.npy.partial"
    mm = (np.lib.format.open_memmap(tmp_images, mode="w+", dtype=np.uint8, shape=(target, *IMAGE_SHAPE))
          if is_frames else None)
    parts: list[dict[str, NDArray[Any]]] = []
    flight_start: list[int] = []
    seeds: list[int] = []
    n = 0
    last_seed = cfg.seed0
    bar = tqdm(total=target, unit="frame", desc=f"{cfg.product} {cfg.split}", disable=not progress, smoothing=0.05,
               mininterval=0.1 if sys.stderr.isatty() else 30.0)
    for seed, imgs, rows in _flights(cfg, is_frames, jobs or ExecConfig(), store):
        last_seed = seed
        k = len(rows["seed"])
        if not is_frames:
            k -= k % SEQ_LEN  # whole windows only
        k = min(k, target - n)
        if k <= 0:
            continue
        if mm is not None and imgs is not None:
            mm[n:n + k] = imgs[:k]
        parts.append({key: v[:k] for key, v in rows.items()})
        flight_start.append(n)
        seeds.append(seed)
        n += k
        bar.update(k)
        if n >= target:
            break
    bar.close()
    if n < target:
        raise DataError(f"seed range [{cfg.seed0}, {cfg.seed_end}) ran out after {n} of {target} frames")
    wall = time.perf_counter() - t0
    labels = _concat(parts)
    save_npz(out_dir / "labels.tmp.npz", **labels, flight_start=np.array(flight_start, np.int64))
    if mm is not None:
        mm.flush()
        del mm
        os.replace(tmp_images, out_dir / "images.npy")
    os.replace(out_dir / "labels.tmp.npz", out_dir / "labels.npz")
    vis_counts = {name: int(np.sum(labels["vis"] == i)) for i, name in enumerate(VIS_CODES)}
    meta = PerceptionData(
        format="uds-perception-data", version=DATA_VERSION, config=asdict(cfg),
        frames=n, sequences=n // SEQ_LEN if not is_frames else None, seq_len=SEQ_LEN,
        images_stored=is_frames, image_shape=tuple(IMAGE_SHAPE), flights=len(seeds),
        seeds=(seeds[0], last_seed), tick_hz=15.0,
        visibility_counts=vis_counts,
        band_counts={f"{DISTANCE_BANDS_M[i]:g}-{DISTANCE_BANDS_M[i + 1]:g}m": int(np.sum(labels["band"] == i))
                     for i in range(len(DISTANCE_BANDS_M) - 1)},
        clean_frames=int(np.sum(~np.any(labels["levels"][:, [0, 1, 2, 3, 4]] != 0, axis=1))),
        wall_time_s=round(wall, 1), frames_per_s=round(n / wall, 1),
    )
    (out_dir / "meta.json").write_text(json.dumps(meta.to_json(), indent=2) + "\n")
    shutil.rmtree(store.folder, ignore_errors=True)  # the set holds them now
    return meta


# ------------------------------------------------------------------------ loading


@dataclass(frozen=True)
class FrameSet:
    """A DroNet frame set: images memmapped (uint8, N×200×200×3), labels in memory."""

    path: Path
    images: NDArray[np.uint8]
    labels: dict[str, NDArray[Any]]
    meta: dict[str, Any]

    def __len__(self) -> int:
        return int(self.images.shape[0])

    def styles(self) -> NDArray[np.str_]:
        """The style family each frame was rendered in (its flight's seed picks it from the set's styles)."""
        families = tuple(self.meta.get("config", {}).get("styles") or ("classic",))
        by_seed = {int(s): family_of(int(s), families) for s in np.unique(self.labels["seed"])}
        return np.array([by_seed[int(s)] for s in self.labels["seed"]])


def _read_meta(path: Path, product: str) -> dict[str, Any]:
    meta_path = path / "meta.json"
    if not meta_path.is_file():
        raise DataError(f"{path}: not a perception data folder (no meta.json); run `uds data perception` first")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise DataError(f"{meta_path}: corrupt ({exc})") from None
    if meta.get("format") != "uds-perception-data" or meta.get("version") != DATA_VERSION:
        raise DataError(f"{path}: data version {meta.get('version')!r}, expected {DATA_VERSION}; regenerate it")
    if meta.get("config", {}).get("product") != product:
        raise DataError(f"{path}: holds {meta.get('config', {}).get('product')!r} data, expected {product!r}")
    return meta


def load_labels(path: Path, meta: dict[str, Any]) -> dict[str, NDArray[Any]]:
    try:
        with np.load(path / "labels.npz") as z:
            labels = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise DataError(f"{path / 'labels.npz'}: unreadable ({exc})") from None
    missing = [k for k in FRAME_FIELDS if k not in labels]
    if missing or len(labels["seed"]) != meta["frames"]:
        raise DataError(f"{path / 'labels.npz'}: incomplete (missing {missing} or wrong length)")
    return labels


def load_frames(path: str | Path) -> FrameSet:
    p = Path(path)
    meta = _read_meta(p, "dronet")
    try:
        images = np.load(p / "images.npy", mmap_mode="r")
    except (OSError, ValueError) as exc:
        raise DataError(f"{p / 'images.npy'}: unreadable ({exc})") from None
    if images.dtype != np.uint8 or images.shape[1:] != IMAGE_SHAPE or images.shape[0] != meta["frames"]:
        raise DataError(f"{p / 'images.npy'}: shape {images.shape} {images.dtype}, expected "
                        f"({meta['frames']}, 200, 200, 3) uint8")
    return FrameSet(p, images, load_labels(p, meta), meta)


@dataclass(frozen=True)
class SequenceSet:
    """A CovNet set: per-frame ground truth of whole flights; `windows` are (start, end) frame ranges."""

    path: Path
    labels: dict[str, NDArray[Any]]
    meta: dict[str, Any]

    @property
    def windows(self) -> NDArray[np.int64]:
        n = len(self.labels["seed"]) // SEQ_LEN
        starts = np.arange(n, dtype=np.int64) * SEQ_LEN
        return np.stack([starts, starts + SEQ_LEN], axis=1)


def load_sequences(path: str | Path) -> SequenceSet:
    p = Path(path)
    meta = _read_meta(p, "covnet")
    return SequenceSet(p, load_labels(p, meta), meta)
