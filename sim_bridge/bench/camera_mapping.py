"""DroNet through the camera mapping: the same gates seen by the native camera and by another camera.

    python -m sim_bridge.bench.camera_mapping        # 24 poses, 640×480, 60°, tilted up 15°

Each pose stands 3.5–5.5 m before a gate of the `paper` course and below its centre, so the whole gate is
in the tilted camera's view. DroNet (the shipped ONNX) reads three frames of it: the native 200×200 90°
camera's; the other camera's mapped by `firmware_interface.camera_geometry.FrameMapper`; and the other
camera's merely resized (what a geometry-blind program would do). Printed: the mean absolute pose error
of each against the renderer's truth (r in metres, θ ψ φ in degrees).
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import cv2
import numpy as np

from app.core.frames import rot_z
from firmware_interface.camera_geometry import CameraModel, FrameMapper
from sim_bridge.world.render import CameraConfig, Renderer
from sim_bridge.world.tracks import load_track

CASES = ("native", "mapped", "resized")


def measure(poses: int = 24, seed: int = 0, width_px: int = 640, height_px: int = 480, hfov_deg: float = 60.0,
            tilt_deg: float = 15.0) -> dict[str, Any]:
    """{"native" | "mapped" | "resized": mean |error| (r m, θ rad, ψ rad, φ rad)}, and the setup."""
    from models.runtime.perception import load_perception

    track = load_track("paper")
    perception = load_perception("onnx")
    mean, std = np.array(perception.meta.norm_mean), np.array(perception.meta.norm_std)
    other = CameraConfig(width_px, height_px, math.radians(hfov_deg), math.radians(tilt_deg))
    mapper = FrameMapper(CameraModel.pinhole(width_px, height_px, other.hfov_rad, other.tilt_up_rad))
    rng = np.random.default_rng(seed)
    errs: dict[str, list[np.ndarray]] = {c: [] for c in CASES}
    for k in range(poses):
        gate = track.gates[k % len(track.gates)]
        fwd, side = rot_z(gate.yaw_rad)[:, 0], rot_z(gate.yaw_rad)[:, 1]
        pos = gate.pos - rng.uniform(3.5, 5.5) * fwd + rng.uniform(-0.8, 0.8) * side \
            + np.array([0.0, 0.0, rng.uniform(1.0, 1.3)])
        rot = rot_z(gate.yaw_rad + rng.uniform(-0.25, 0.25))
        for case, cam, prepare in (
                ("native", CameraConfig(), lambda im: im), ("mapped", other, mapper),
                ("resized", other, lambda im: cv2.resize(im, (200, 200), interpolation=cv2.INTER_AREA))):
            out = Renderer(track, cam, seed=3 + k).render(pos, rot, k % len(track.gates))
            if out.gate_pose is None:
                raise RuntimeError(f"pose {k}: no gate ahead")  # pragma: no cover - the course always has one
            o = perception.backend.dronet(np.ascontiguousarray(prepare(out.image_rgb)))
            errs[case].append(np.abs(o[:4] * std + mean - np.array(out.gate_pose)))
    return {"poses": poses, "camera": {"width_px": width_px, "height_px": height_px, "hfov_deg": hfov_deg,
                                       "tilt_deg": tilt_deg},
            **{c: np.mean(errs[c], axis=0) for c in CASES}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=24)
    args = ap.parse_args(argv)
    r = measure(args.poses)
    print(f"| frames ({r['poses']} poses) | r MAE (m) | θ MAE | ψ MAE | φ MAE |\n| --- | --- | --- | --- | --- |")
    for c in CASES:
        e = r[c]
        angles = " | ".join(f"{math.degrees(v):.2f}°" for v in e[1:])
        print(f"| {c} | {e[0]:.3f} | {angles} |")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
