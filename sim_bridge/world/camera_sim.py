"""The simulated camera: renderer + the flight's disturbance schedule, one frame per capture.

Both transports use this: the lock-step link hands its frames over in-process,
the fake PX4 publishes them on the MJPEG stream (`camera_stream.py`). Each frame
carries the ground truth a dataset or a benchmark needs; a flight app never
sees it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_bridge.world.disturbances import Levels, apply_disturbances, draw_schedule
from sim_bridge.world.render import CameraConfig, GateVisibility, Renderer
from sim_bridge.world.vehicle import SimVehicle


@dataclass(frozen=True)
class SimFrame:
    image_rgb: NDArray[np.uint8]  # H×W×3 RGB, disturbed
    t_s: float  # simulator time of exposure
    seq: int
    next_gate_index: int | None
    gate_pose: tuple[float, float, float, float] | None  # truth (r, θ, ψ, φ) of the next gate
    visibility: GateVisibility | None
    levels: Levels  # the disturbance levels applied to this frame
    any_gate_px: int | None = None  # pixels of any gate (with_visibility only)


class SimCamera:
    """Renders what the drone's camera sees, with the flight's disturbance episodes.

    Deterministic: frame k of seed s is the same whatever else the process did,
    because every frame draws from its own rng (seed, k).
    """

    def __init__(self, vehicle: SimVehicle, seed: int, noise: str = "paper",
                 camera: CameraConfig | None = None, distractors: int = 6,
                 with_visibility: bool = False, duration_s: float | None = None, family: str = "classic") -> None:
        self.vehicle = vehicle
        self.camera = camera or CameraConfig()
        self.seed = seed
        self.renderer = Renderer(vehicle.track, self.camera, seed, distractors, family=family)
        self.schedule = draw_schedule(noise, seed, duration_s or vehicle.referee.time_limit_s + 30.0)
        self.with_visibility = with_visibility
        self._seq = 0

    def capture(self) -> SimFrame:
        v = self.vehicle
        st = v.state
        rot = v.rot_b2n
        out = self.renderer.render(st.pos_ned_m, rot, v.next_gate_index, self.with_visibility)
        levels = self.schedule.levels_at(v.t_s)
        rng = np.random.default_rng((self.seed, self._seq))
        vel_body = rot.T @ st.vel_ned_m_s
        img = apply_disturbances(out.image_rgb, levels, st.omega_body_rad_s, vel_body, self.camera, rng)
        frame = SimFrame(img, v.t_s, self._seq, out.next_gate_index, out.gate_pose, out.gate_visibility, levels,
                         out.any_gate_px)
        self._seq += 1
        return frame
