"""The next gate's world position from DroNet's body-frame pose, filtered with CovNet's variances.

Paper §II-A: the predicted (r, θ, ψ) is converted to Cartesian body
coordinates, rotated into NED with the drone's attitude and added to its
position. Beyond the paper, CovNet's spherical variances become the
measurement noise: Σ_body = J diag(σ²_r, σ²_θ, σ²_ψ) Jᵀ with J = ∂(x,y,z)/∂(r,θ,ψ),
and R = R_b2n Σ_body R_b2nᵀ. A static-gate Kalman filter (x = gate position,
F = I, small Q for survey error and drift) fuses the measurements; the gate
yaw is filtered the same way as a scalar on the wrapped innovation.

`measurement` and `kf_update` are the pure core; `GateEstimator` is the thin
stateful class over filterpy's KalmanFilter, and a test checks both agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.core.frames import FloatArray, body_to_ned, rot_to_euler, spherical_jacobian, spherical_to_cart, wrap_pi

CHI2_3DOF_99 = 11.345  # innovation gate: reject measurements beyond the 99 % ellipsoid


@dataclass(frozen=True)
class GateMeasurement:
    pos_ned_m: FloatArray
    cov_ned_m2: FloatArray  # 3×3
    yaw_rad: float
    var_yaw_rad2: float


@dataclass(frozen=True)
class FilterConfig:
    process_noise_m2_s: float = 0.01   # Q = q·dt·I: gates do not move, but the drone's own estimate drifts
    yaw_process_noise_rad2_s: float = 0.001
    initial_var_m2: float = 4.0        # prior from the track's approximate gate position (σ 2 m)
    gate_chi2: float = CHI2_3DOF_99
    min_var: float = 1e-6              # floor on CovNet's variances, so R stays positive definite
    reacquire_after: int = 4           # this many rejections in a row: the estimate is wrong, restart from z


def measurement(pose: tuple[float, float, float, float], variances: tuple[float, float, float, float],
                drone_pos_ned_m: FloatArray, drone_rot_b2n: FloatArray, min_var: float = 1e-6) -> GateMeasurement:
    """World-frame gate measurement and its covariance from (r, θ, ψ, φ) and (σ²_r, σ²_θ, σ²_ψ, σ²_φ)."""
    r, theta, psi, phi = pose
    var = np.maximum(np.asarray(variances, dtype=float), min_var)
    p_body = spherical_to_cart(r, theta, psi)
    jac = spherical_jacobian(r, theta, psi)
    cov_body = jac @ np.diag(var[:3]) @ jac.T  # Σ_body = J Σ_sph Jᵀ
    pos = np.asarray(drone_pos_ned_m, dtype=float) + body_to_ned(p_body, drone_rot_b2n)
    cov = drone_rot_b2n @ cov_body @ drone_rot_b2n.T
    yaw = float(wrap_pi(rot_to_euler(drone_rot_b2n)[2] + phi))
    return GateMeasurement(pos, 0.5 * (cov + cov.T), yaw, float(var[3]))


def kf_update(x: FloatArray, p: FloatArray, z: FloatArray, r: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """Kalman update with H = I: returns (x⁺, P⁺, Mahalanobis² of the innovation)."""
    y = z - x                       # innovation
    s = p + r                       # S = H P Hᵀ + R
    s_inv = np.linalg.inv(s)
    k = p @ s_inv                   # K = P Hᵀ S⁻¹
    x_new = x + k @ y
    i_k = np.eye(len(x)) - k
    p_new = i_k @ p @ i_k.T + k @ r @ k.T  # Joseph form, as filterpy uses
    return x_new, p_new, float(y @ s_inv @ y)


class GateEstimator:
    """Filters the current target gate; `reset` when the target gate changes."""

    def __init__(self, config: FilterConfig = FilterConfig()) -> None:
        # Imported here: filterpy's package pulls in scipy.stats (1.5 s), which only a flight needs, not
        # every command that imports the pipeline.
        from filterpy.kalman import KalmanFilter

        self.config = config
        self.kf = KalmanFilter(dim_x=3, dim_z=3)
        self.kf.F = np.eye(3)
        self.kf.H = np.eye(3)
        self.yaw_rad = 0.0
        self.var_yaw = math.inf
        self.rejected = 0
        self.reacquired = 0
        self._in_a_row = 0
        self.initialised = False

    def reset(self, prior_pos_ned_m: FloatArray | None = None, prior_yaw_rad: float | None = None) -> None:
        """Start over for a new gate, optionally from the track's approximate position (a prior only)."""
        self.initialised = prior_pos_ned_m is not None
        self.kf.x = np.zeros(3) if prior_pos_ned_m is None else np.asarray(prior_pos_ned_m, float).copy()
        self.kf.P = np.eye(3) * self.config.initial_var_m2
        self.yaw_rad = 0.0 if prior_yaw_rad is None else float(prior_yaw_rad)
        self.var_yaw = math.pi**2 if prior_yaw_rad is not None else math.inf
        self.rejected = 0
        self._in_a_row = 0

    def predict(self, dt_s: float) -> None:
        self.kf.Q = np.eye(3) * self.config.process_noise_m2_s * dt_s
        self.kf.predict()
        self.var_yaw += self.config.yaw_process_noise_rad2_s * dt_s

    def update(self, m: GateMeasurement) -> bool:
        """Fuse one measurement; returns False when it was rejected as an outlier."""
        if not self.initialised:
            return self._start_from(m)
        y = m.pos_ned_m - self.kf.x
        s = self.kf.P + m.cov_ned_m2
        if float(y @ np.linalg.solve(s, y)) > self.config.gate_chi2:
            self.rejected += 1
            self._in_a_row += 1
            if self._in_a_row < self.config.reacquire_after:
                return False
            # Consistent measurements keep disagreeing: an overconfident estimate (e.g. from blurred frames)
            # would otherwise reject the truth for ever. Start over from the newest measurement.
            self.reacquired += 1
            return self._start_from(m)
        self._in_a_row = 0
        self.kf.update(m.pos_ned_m, R=m.cov_ned_m2)
        # Scalar yaw filter on the wrapped innovation.
        innov = float(wrap_pi(m.yaw_rad - self.yaw_rad))
        gain = self.var_yaw / (self.var_yaw + m.var_yaw_rad2) if math.isfinite(self.var_yaw) else 1.0
        self.yaw_rad = float(wrap_pi(self.yaw_rad + gain * innov))
        self.var_yaw = (1.0 - gain) * self.var_yaw if math.isfinite(self.var_yaw) else m.var_yaw_rad2
        return True

    def _start_from(self, m: GateMeasurement) -> bool:
        self.kf.x = m.pos_ned_m.copy()
        self.kf.P = m.cov_ned_m2.copy()
        self.yaw_rad, self.var_yaw = m.yaw_rad, m.var_yaw_rad2
        self.initialised = True
        self._in_a_row = 0
        return True

    @property
    def pos_ned_m(self) -> FloatArray:
        return np.asarray(self.kf.x, dtype=float).reshape(3).copy()

    @property
    def cov_ned_m2(self) -> FloatArray:
        return np.asarray(self.kf.P, dtype=float).copy()
