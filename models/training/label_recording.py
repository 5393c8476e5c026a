"""`uds label recording DIR --course SURVEYED`: a recorded flight turned into a DroNet training set.

A recording (`uds fly --record`, `uds sim --record`) holds every frame perception used (the network's
200×200 camera, lossless), each frame's capture time, and the telemetry at 50 Hz. With the gates' surveyed
positions, each frame is labelled as the simulator labels its own:

- the vehicle's pose at the frame's capture time: position interpolated linearly and attitude normalised
  linearly (nlerp) between the two telemetry samples around it (50 Hz: 20 ms apart);
- the next gate: the first gate not yet passed, a pass being a crossing of the gate's plane, forward,
  within `PASS_RADIUS_M` of its centre, along the telemetry track; after the last gate, none;
- the pose of that gate in the body frame (`app.core.frames.gate_pose_body`);
- its visibility, from the simulator's renderer drawing the surveyed gates (bars and posts) with the
  network's camera: the share of the gate in view, the share not hidden by nearer gates or posts, the
  pixels it covers, and the same four classes (visible, partial, occluded, not visible). What the survey
  does not hold (people, trees, nets) is not an occluder.

The disturbance levels are unknown and stored as zero, as are the body rates and velocity (DroNet does not
read them). The frames are split by time: the last
`val_fraction` of the flight is the validation split (OUT/dronet_val), the rest OUT/dronet_train, in the
layout `uds data perception` writes, so `uds train dronet --data OUT` reads it.

Label errors come from the telemetry (the estimator's error and its latency) and the survey: about
1 cm per cm of survey error, and at 4 m/s 4 cm per 10 ms of unmodelled latency.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.core.frames import FloatArray, quat_to_rot
from app.core.pipeline import passage_dir
from app.field.replay import ReplayError, load_recording, telemetry_from_record
from app.flight.course import Track, load_course
from app.flight.recorder import read_frame
from models.training.dataset import DATA_VERSION, DISTANCE_BANDS_M, FRAME_FIELDS, IMAGE_SHAPE, distance_band
from models.training.flights import VIS_CODES
from models.training.results import PerceptionData

PASS_RADIUS_M = 1.5
LABEL_SEED = 0  # the renderer's seed: its style does not matter, only its geometry


def _telemetry_table(folder: Path) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(t_s, pos_ned_m (N, 3), quat_wxyz (N, 4)) of every finite, connected telemetry sample, time-sorted."""
    ts, pos, quat = [], [], []
    try:
        with (folder / "telemetry.jsonl").open() as fh:
            for line in fh:
                if not line.strip():
                    continue
                tel = telemetry_from_record(json.loads(line)["telemetry"])
                if not (tel.connected and math.isfinite(tel.t_s) and np.all(np.isfinite(tel.pos_ned_m))
                        and np.all(np.isfinite(tel.quat_wxyz))):
                    continue
                ts.append(tel.t_s)
                pos.append(tel.pos_ned_m)
                quat.append(tel.quat_wxyz)
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ReplayError(f"{folder}/telemetry.jsonl: unreadable ({exc})") from None
    if len(ts) < 2:
        raise ReplayError(f"{folder}: fewer than two telemetry samples; nothing to label")
    order = np.argsort(np.asarray(ts), kind="stable")
    t_arr = np.asarray(ts)[order]
    keep = np.concatenate([[True], np.diff(t_arr) > 0])  # one sample per time
    return t_arr[keep], np.asarray(pos)[order][keep], np.asarray(quat)[order][keep]


def pose_at(t_s: float, table: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
            ) -> tuple[FloatArray, FloatArray] | None:
    """(pos_ned_m, quat_wxyz) at t_s, interpolated; None outside the telemetry's span."""
    ts, pos, quat = table
    if not ts[0] <= t_s <= ts[-1]:
        return None
    k = int(np.clip(np.searchsorted(ts, t_s, side="right") - 1, 0, len(ts) - 2))
    a = (t_s - ts[k]) / (ts[k + 1] - ts[k])
    p = (1.0 - a) * pos[k] + a * pos[k + 1]
    q1 = quat[k + 1] if float(quat[k] @ quat[k + 1]) >= 0.0 else -quat[k + 1]  # the short way round
    q = (1.0 - a) * quat[k] + a * q1
    return p, q / np.linalg.norm(q)


def passed(track: Track, gate: int, prev_ned_m: FloatArray, pos_ned_m: FloatArray) -> bool:
    """Whether the segment prev → pos crosses gate's plane forward within PASS_RADIUS_M of its centre."""
    g = track.gates[gate]
    d = passage_dir(g.yaw_rad)
    s0, s1 = float((prev_ned_m - g.pos) @ d), float((pos_ned_m - g.pos) @ d)
    if not s0 < 0.0 <= s1:
        return False
    x = prev_ned_m + (pos_ned_m - prev_ned_m) * (-s0 / (s1 - s0))
    return float(np.linalg.norm(x - g.pos)) <= PASS_RADIUS_M


def label_recording(folder: str | Path, course: str | Path, out_dir: str | Path, val_fraction: float = 0.2,
                    progress: bool = True) -> dict[str, PerceptionData]:
    """Write OUT/dronet_train and OUT/dronet_val from the recording in `folder`; their meta.json each."""
    from tqdm import tqdm

    from sim_bridge.world.render import CameraConfig, Renderer
    from sim_bridge.world.scene import SceneStyle

    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    t0 = time.perf_counter()
    src = Path(folder)
    _, ticks = load_recording(src)
    track = load_course(course)
    table = _telemetry_table(src)
    frames: dict[int, float] = {}
    for tick in ticks:  # each frame once, at its capture time
        seq, t = tick.get("frame_seq"), tick.get("frame_t_s")
        if seq is not None and t is not None:
            frames.setdefault(int(seq), float(t))
    order = sorted(frames.items(), key=lambda kv: (kv[1], kv[0]))
    renderer = Renderer(track, CameraConfig(), LABEL_SEED, style=SceneStyle.plain())
    images: list[NDArray[np.uint8]] = []
    rows: dict[str, list[Any]] = {k: [] for k in FRAME_FIELDS if k != "band"}  # band: from the pose, at the end
    nxt: int | None = 0
    last: tuple[float, FloatArray] | None = None  # the previous labelled frame's time and position
    skipped = {"no_frame": 0, "no_telemetry": 0}
    for seq, t_s in tqdm(order, desc="label", unit="frame", disable=not progress):
        pose = pose_at(t_s, table)
        if pose is None:
            skipped["no_telemetry"] += 1
            continue
        pos, quat = pose
        rot = quat_to_rot(quat)
        if last is not None:  # along the telemetry since the previous frame: every gate passed on the way
            between = table[1][(table[0] > last[0]) & (table[0] < t_s)]
            prev = last[1]
            for p in [*between, pos]:
                if nxt is not None and passed(track, nxt, prev, p):
                    nxt = nxt + 1 if nxt + 1 < len(track.gates) else None
                prev = p
        last = (t_s, pos)
        image = read_frame(src, seq)
        if image is None or image.shape != IMAGE_SHAPE:
            skipped["no_frame"] += 1
            continue
        out = renderer.render(pos, rot, nxt, with_visibility=True)
        vis = out.gate_visibility
        has_gate = out.gate_pose is not None and nxt is not None
        images.append(image)
        rows["seed"].append(0)
        rows["index"].append(seq)
        rows["t_s"].append(t_s)
        rows["gate_index"].append(nxt if has_gate else -1)
        rows["pose"].append(out.gate_pose if has_gate else (0.0, 0.0, 0.0, 0.0))
        rows["vis"].append(VIS_CODES.index(vis.visibility) if has_gate and vis is not None else 3)
        rows["frac_in_view"].append(vis.frac_in_view if vis is not None else 0.0)
        rows["frac_unoccluded"].append(vis.frac_unoccluded if vis is not None else 0.0)
        rows["pixels"].append(vis.pixels if vis is not None else 0)
        rows["gate_pixels_any"].append(out.any_gate_px or 0)
        rows["levels"].append(np.zeros(6))
        rows["preset"].append(0)
        rows["speed_m_s"].append(0.0)
        rows["pos_ned_m"].append(pos)
        rows["quat_wxyz"].append(quat)
        rows["omega_body_rad_s"].append(np.zeros(3))
        rows["vel_body_m_s"].append(np.zeros(3))
    n = len(images)
    if n < 2:
        raise ReplayError(f"{src}: {n} frames could be labelled (skipped {skipped}); nothing to train on")
    labels = _arrays(rows)
    split = n - max(1, round(n * val_fraction)) if val_fraction > 0 else n
    wall = time.perf_counter() - t0
    out = Path(out_dir)
    metas = {"train": _write(out / "dronet_train", np.stack(images[:split]), labels, slice(0, split), src, course,
                             "train", wall, skipped)}
    if split < n:
        metas["val"] = _write(out / "dronet_val", np.stack(images[split:]), labels, slice(split, n), src, course,
                              "val", wall, skipped)
    return metas


def _arrays(rows: dict[str, list[Any]]) -> dict[str, NDArray[Any]]:
    dtypes = {"seed": np.int32, "index": np.int32, "t_s": np.float32, "gate_index": np.int16, "pose": np.float32,
              "vis": np.int8, "frac_in_view": np.float32, "frac_unoccluded": np.float32, "pixels": np.int32,
              "gate_pixels_any": np.int32,
              "levels": np.float32, "preset": np.int8, "speed_m_s": np.float32,
              "pos_ned_m": np.float32, "quat_wxyz": np.float32, "omega_body_rad_s": np.float32,
              "vel_body_m_s": np.float32}
    arrays = {k: np.asarray(v, dtypes[k]) for k, v in rows.items()}
    arrays["band"] = distance_band(arrays["pose"][:, 0].astype(np.float64))
    return arrays


def _write(folder: Path, images: NDArray[np.uint8], labels: dict[str, NDArray[Any]], part: slice, src: Path,
           course: str | Path, split: str, wall_s: float, skipped: dict[str, int]) -> PerceptionData:
    folder.mkdir(parents=True, exist_ok=True)
    np.save(folder / "images.npy", images)
    sub = {k: v[part] for k, v in labels.items()}
    np.savez(folder / "labels.npz", **sub, flight_start=np.array([0], np.int64))
    n = len(images)
    meta = PerceptionData(
        format="uds-perception-data", version=DATA_VERSION,
        config={"product": "dronet", "split": split, "source": "recording", "recording": str(src),
                "course": str(course), "skipped": skipped},
        frames=n, sequences=None, seq_len=12, images_stored=True, image_shape=tuple(IMAGE_SHAPE), flights=1,
        seeds=(0, 0), tick_hz=15.0,
        visibility_counts={name: int(np.sum(sub["vis"] == i)) for i, name in enumerate(VIS_CODES)},
        band_counts={f"{DISTANCE_BANDS_M[i]:g}-{DISTANCE_BANDS_M[i + 1]:g}m": int(np.sum(sub["band"] == i))
                     for i in range(len(DISTANCE_BANDS_M) - 1)},
        clean_frames=n, wall_time_s=round(wall_s, 1), frames_per_s=round(n / max(wall_s, 1e-9), 1))
    (folder / "meta.json").write_text(json.dumps(meta.to_json(), indent=2) + "\n")
    return meta

