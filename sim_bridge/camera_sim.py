"""The simulated camera: renderer + the flight's disturbance schedule, one frame per capture.

Both transports use this: the lock-step link hands its frames over in-process,
the fake PX4 publishes them on the MJPEG stream (`camera_stream.py`). Each frame
carries the ground truth a dataset or a benchmark needs; a flight app never
sees it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from sim_bridge.disturbances import Levels, apply_disturbances, draw_schedule
from sim_bridge.render import CameraConfig, GateVisibility, Renderer
from sim_bridge.vehicle import SimVehicle

if TYPE_CHECKING:
    from sim_bridge.fake_px4 import FakePx4


@dataclass(frozen=True)
class SimFrame:
    image_rgb: NDArray[np.uint8]  # H×W×3 RGB, disturbed
    t_s: float  # simulator time of exposure
    seq: int
    next_gate_index: int | None
    gate_pose: tuple[float, float, float, float] | None  # truth (r, θ, ψ, φ) of the next gate
    visibility: GateVisibility | None
    levels: Levels  # the disturbance levels applied to this frame


class SimCamera:
    """Renders what the drone's camera sees, with the flight's disturbance episodes.

    Deterministic: frame k of seed s is the same whatever else the process did,
    because every frame draws from its own rng (seed, k).
    """

    def __init__(self, vehicle: SimVehicle, seed: int, noise: str = "paper",
                 camera: CameraConfig | None = None, distractors: int = 6,
                 with_visibility: bool = False, duration_s: float | None = None) -> None:
        self.vehicle = vehicle
        self.camera = camera or CameraConfig()
        self.seed = seed
        self.renderer = Renderer(vehicle.track, self.camera, seed, distractors)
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
        frame = SimFrame(img, v.t_s, self._seq, out.next_gate_index, out.gate_pose, out.gate_visibility, levels)
        self._seq += 1
        return frame


class StreamedCamera:
    """The simulated camera served as MJPEG over HTTP, driven at camera_hz from the fake PX4's loop.

    A flight app opens `url` with OpenCV (app.camera.OpenCVCamera), exactly as it opens an IP camera,
    so the flight path has no simulator-only code.
    """

    FAULTS = ("repeat", "tiny")  # from `fault_at_s`: the same frame again and again; 1×1 px frames

    def __init__(self, fake: FakePx4, port: int, noise: str, seed: int, host: str = "127.0.0.1",
                 camera_hz: float = 30.0, fault: str | None = None, fault_at_s: float = math.inf) -> None:
        from sim_bridge.camera_stream import MjpegStreamServer

        if fault is not None and fault not in self.FAULTS:
            raise ValueError(f"camera fault must be one of {', '.join(self.FAULTS)}, got {fault!r}")
        self.fault, self.fault_at_s = fault, fault_at_s
        self._held: Any = None

        if not (math.isfinite(camera_hz) and 0.0 < camera_hz <= 1000.0):
            raise ValueError(f"camera rate must be in (0, 1000] Hz, got {camera_hz!r}")
        self.camera = SimCamera(fake.vehicle, seed, noise)
        self.server = MjpegStreamServer(host=host, port=port).start()
        self._fake = fake
        fake.on_tick(self._tick, 1.0 / camera_hz)

    @property
    def url(self) -> str:
        return self.server.url

    def _tick(self, _now_s: float, vehicle: SimVehicle) -> None:
        if self.fault is not None and vehicle.t_s >= self.fault_at_s:  # a camera that lies
            if self.fault == "tiny":
                self.server.publish(np.full((1, 1, 3), 128, np.uint8), vehicle.t_s)
                return
            if self._held is None:
                self._held = self.camera.capture().image_rgb
            self.server.publish(self._held, vehicle.t_s)
            return
        frame = self.camera.capture()
        self.server.publish(frame.image_rgb, vehicle.t_s)

    def close(self) -> None:
        self._fake.remove_on_tick(self._tick)
        self.server.close()


def start_streamed_camera(fake: FakePx4, port: int, noise: str, seed: int) -> StreamedCamera:
    """`uds sitl`'s camera factory: prints the stream URL once it is bound."""
    cam = StreamedCamera(fake, port, noise, seed)
    print(f"uds sitl: camera on {cam.url}", flush=True)
    return cam
