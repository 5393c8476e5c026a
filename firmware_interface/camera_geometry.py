"""The camera's geometry, and the one function that maps its frames to the network's virtual camera.

DroNet was trained on one camera: an ideal pinhole, 200×200 px, 90° horizontal field of view, square
pixels, centred, looking along the body's x axis (no mount tilt). A real camera differs in size, focal
length, principal point, lens distortion and how it is mounted. Every frame is therefore mapped to that
virtual camera before DroNet sees it: undistorted, rotated by the mount tilt and resampled.

A pure rotation between two cameras at the same centre is a homography, x_v ~ K_v · R · K⁻¹ · x; with the
lens distortion it is no longer linear, so the map is tabulated once per camera with
`cv2.initUndistortRectifyMap(K, D, R, K_v, (200, 200))` (R = R_virtual←native, K_v the training camera
matrix as the new matrix) and applied to each frame with one `cv2.remap`.

When the native camera samples the scene much more finely than the virtual one (a 640×480 60° camera:
about 5.5 native pixels per virtual pixel), a bilinear remap alone aliases; the frame is first shrunk with
`cv2.INTER_AREA` to about one native pixel per virtual pixel, and the map is built for the shrunk camera.

Parts of the virtual view the native camera does not see repeat the nearest edge pixel
(`cv2.BORDER_REPLICATE`): DroNet never saw black borders in training, and measured on rendered frames
they cost more range accuracy than the smeared edge does.

Conventions: pixel centres at integer coordinates (cx = (W − 1)/2 for a centred camera), camera axes x
right, y down, z forward; `tilt_up_rad` pitches the camera up about the body's y axis
(`app.core.frames.body_to_camera_rot`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from app.core.frames import FloatArray, body_to_camera_rot

SHRINK_BELOW = 0.75  # shrink first when a virtual pixel spans more than 1/0.75 native pixels


@dataclass(frozen=True)
class CameraModel:
    """A camera's intrinsics (OpenCV's model: K and the distortion k1, k2, p1, p2[, k3 …]) and mount tilt."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    dist: tuple[float, ...] = ()
    tilt_up_rad: float = 0.0

    def __post_init__(self) -> None:
        if self.width_px < 8 or self.height_px < 8:
            raise ValueError(f"camera model: image must be at least 8×8 px, got {self.width_px}×{self.height_px}")
        if not (self.fx_px > 0 and self.fy_px > 0 and math.isfinite(self.fx_px) and math.isfinite(self.fy_px)):
            raise ValueError(f"camera model: fx and fy must be positive, got {self.fx_px}, {self.fy_px}")
        if not (math.isfinite(self.cx_px) and math.isfinite(self.cy_px)):
            raise ValueError("camera model: cx and cy must be finite")
        if len(self.dist) not in (0, 4, 5, 8) or not all(math.isfinite(d) for d in self.dist):
            raise ValueError(f"camera model: distortion must be 4, 5 or 8 finite numbers (k1, k2, p1, p2[, k3 …]), "
                             f"got {len(self.dist)}")
        if not abs(self.tilt_up_rad) < math.pi / 2:
            raise ValueError(f"camera model: tilt must be within ±90°, got {math.degrees(self.tilt_up_rad):g}°")

    @classmethod
    def pinhole(cls, width_px: int, height_px: int, hfov_rad: float, tilt_up_rad: float = 0.0) -> CameraModel:
        """An ideal centred pinhole with square pixels: fx = (W/2) / tan(hfov/2)."""
        if not 0.0 < hfov_rad < math.pi:
            raise ValueError(f"camera model: hfov must be in (0°, 180°), got {math.degrees(hfov_rad):g}°")
        f = (width_px / 2.0) / math.tan(hfov_rad / 2.0)
        return cls(width_px, height_px, f, f, (width_px - 1) / 2.0, (height_px - 1) / 2.0, (), tilt_up_rad)

    @property
    def k_matrix(self) -> FloatArray:
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    def scaled(self, width_px: int, height_px: int) -> CameraModel:
        """The same camera delivering another resolution (the sensor binned or scaled, not cropped)."""
        sx, sy = width_px / self.width_px, height_px / self.height_px
        # pixel centres at integers: u' + 0.5 = s·(u + 0.5)
        return replace(self, width_px=width_px, height_px=height_px, fx_px=self.fx_px * sx, fy_px=self.fy_px * sy,
                       cx_px=(self.cx_px + 0.5) * sx - 0.5, cy_px=(self.cy_px + 0.5) * sy - 0.5)


VIRTUAL_HFOV_RAD = math.radians(90.0)
VIRTUAL_CAMERA = CameraModel.pinhole(200, 200, VIRTUAL_HFOV_RAD)  # what DroNet was trained on


def virtual_from_native_rot(native_tilt_up_rad: float, virtual_tilt_up_rad: float = 0.0) -> FloatArray:
    """R with p_virtual = R · p_native for vectors in the two camera frames (same body, other mounts)."""
    return body_to_camera_rot(virtual_tilt_up_rad) @ body_to_camera_rot(native_tilt_up_rad).T


class FrameMapper:
    """Maps RGB frames of one native camera to the virtual camera; the maps are built once."""

    def __init__(self, native: CameraModel, virtual: CameraModel = VIRTUAL_CAMERA) -> None:
        self.native, self.virtual = native, virtual
        self.identity = native == virtual
        self._shrink_to: tuple[int, int] | None = None
        src = native
        # native pixels per virtual pixel, at the centre; below SHRINK_BELOW shrink the frame first
        density = min(virtual.fx_px / native.fx_px, virtual.fy_px / native.fy_px)
        if not self.identity and density < SHRINK_BELOW:
            w = max(8, round(native.width_px * density))
            h = max(8, round(native.height_px * density))
            self._shrink_to = (w, h)
            src = native.scaled(w, h)
        if self.identity:
            self._maps: tuple[NDArray[np.int16], NDArray[np.uint16]] | None = None
        else:
            r = virtual_from_native_rot(native.tilt_up_rad, virtual.tilt_up_rad)
            m1, m2 = cv2.initUndistortRectifyMap(src.k_matrix, np.asarray(src.dist, np.float64), r,
                                                 virtual.k_matrix, (virtual.width_px, virtual.height_px),
                                                 cv2.CV_16SC2)
            self._maps = (cast(NDArray[np.int16], m1), cast(NDArray[np.uint16], m2))

    def __call__(self, image_rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """(native H, W, 3) uint8 → (virtual H, W, 3) uint8."""
        if image_rgb.shape[:2] != (self.native.height_px, self.native.width_px):
            raise ValueError(f"frame is {image_rgb.shape[1]}×{image_rgb.shape[0]} px, the camera model "
                             f"{self.native.width_px}×{self.native.height_px}")
        if self._maps is None:
            return image_rgb
        src = image_rgb
        if self._shrink_to is not None:
            src = cast(NDArray[np.uint8], cv2.resize(image_rgb, self._shrink_to, interpolation=cv2.INTER_AREA))
        return cast(NDArray[np.uint8], cv2.remap(src, self._maps[0], self._maps[1], cv2.INTER_LINEAR,
                                                 borderMode=cv2.BORDER_REPLICATE))


@dataclass(frozen=True)
class CameraGeometry:
    """What the config says of the camera: intrinsics at a calibrated size, or an ideal pinhole's HFOV.

    `model_for(w, h)` gives the camera model for frames of that size: the calibration scaled to it, or the
    pinhole with the configured HFOV at that size (so a video of any size keeps its aspect).
    """

    hfov_rad: float = math.radians(90.0)
    tilt_up_rad: float = 0.0
    calibration: CameraModel | None = None  # fx, fy, cx, cy, distortion at its own size

    def model_for(self, width_px: int, height_px: int) -> CameraModel:
        if self.calibration is not None:
            cal = replace(self.calibration, tilt_up_rad=self.tilt_up_rad)
            return cal if (cal.width_px, cal.height_px) == (width_px, height_px) else cal.scaled(width_px, height_px)
        return CameraModel.pinhole(width_px, height_px, self.hfov_rad, self.tilt_up_rad)


class FramePreparer:
    """OpenCV image (BGR, BGRA or grey, any size) → the network's 200×200 RGB frame of the virtual camera.

    The one function every frame goes through: in flight, in the dry run, and for recorded frames. One
    `FrameMapper` per input size, built on first use.
    """

    def __init__(self, geometry: CameraGeometry = CameraGeometry(), virtual: CameraModel = VIRTUAL_CAMERA) -> None:
        self.geometry, self.virtual = geometry, virtual
        self._mappers: dict[tuple[int, int], FrameMapper] = {}

    def mapper(self, width_px: int, height_px: int) -> FrameMapper:
        key = (width_px, height_px)
        if key not in self._mappers:
            self._mappers[key] = FrameMapper(self.geometry.model_for(width_px, height_px), self.virtual)
        return self._mappers[key]

    def __call__(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        if image.ndim == 2:
            rgb = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
        elif image.shape[2] == 4:
            rgb = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
        else:
            rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        out = cast(NDArray[np.uint8], rgb)
        return self.mapper(out.shape[1], out.shape[0])(out)
