"""Runtime perception: DroNet on the newest frame, a ring buffer of its 12 latest predictions, CovNet on it.

One `Perception.step(image)` per 15 Hz tick costs one DroNet call and one CovNet call (never re-run
DroNet over 12 frames: that costs ten times as much). Two interchangeable backends sit behind
`PerceptionBackend`:

- `TorchBackend`: the training checkpoints (`.pt`), eager PyTorch, channels_last;
- `OnnxBackend`: the files `uds export onnx` writes, run by onnxruntime (faster on a CPU; no torch import,
  so a process that flies with it stays small).

Output (`PerceptionEstimate`), physical units: the gate pose (r m, θ/ψ/φ rad, body frame, spherical), the
probability that the gate is in view (DroNet's fifth output; below 0.5 the pose is meaningless), and the
variances σ²_r (m²), σ²_θ, σ²_ψ, σ²_φ (rad²) of the newest prediction's error, and how unfamiliar the
frame looks (`novelty`, ν: ≤ 1 on 99 % of clean training frames; `models.runtime.novelty`). The variances
are CovNet's times max(1, ν): in distribution CovNet's own, raised on a frame unlike the training world,
which CovNet, reading only DroNet's predictions, cannot see. Without a `novelty.npz` beside the weights ν is
None and the variances are CovNet's. `contrast` is the frame's block contrast (`block_contrast`: the spread
of its 8×8-pixel block means, in grey levels); below one grey level (`BLANK_CONTRAST`) the frame is *blank*
(washed out to white, black or one flat grey: it shows nothing, gate or not) and `gate_visible` is false
whatever DroNet says, for DroNet answers such a frame with one fixed "gate ahead" pose and P(gate) ≈ 0.8.
Its prediction still enters CovNet's buffer, as such frames did in CovNet's training sequences. While fewer than 12
predictions exist `warming_up` is true and `var` is None (the switcher then uses its maximal-uncertainty
ceiling, `app.core.features.WARMUP_VARIANCE`). A non-finite network output is not pushed into the buffer; it
comes back as `fault` (one line), and the caller goes to its safe state.

`step` holds a lock: one instance may be shared by worker threads; calls are serialised.

Weight files are untrusted. `load_perception` refuses a missing, truncated or foreign file, a FIFO or a
device, a file over 64 MiB (before onnxruntime or torch opens it), pose
normalisation that is not four finite numbers (std > 0), and networks that fail a self-test on fixed
inputs: DroNet on a mid-grey 200×200 frame must return 5 finite numbers, CovNet on a 12×4 zero sequence
4 finite positive variances. Every refusal is one PerceptionLoadError (a ModelLoadError) naming the file.
The default files are the shipped ones inside the installed package (`models/weights`), wherever the
process runs; `weights_dir` picks another folder with the same file names.
"""

from __future__ import annotations

import json
import math
import threading
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from app.core.files import excerpt
from models.runtime.novelty import FEATURE_DIM, NOVELTY_FILE, NoveltyModel, load_novelty
from models.runtime.version import ModelLoadError, check_weights_file

SEQ_LEN = 12
IMAGE_SHAPE = (200, 200, 3)
ONNX_DOMAIN = "uds"
CONTRAST_BLOCK_PX = 8
# Below this spread of the block means (grey levels) the frame is blank: a frame flat to within one step of
# the camera's 8-bit quantisation shows nothing. No clean test frame comes near it (the lowest reads 4.75),
# the frames under it are washed out, and DroNet's range error on them is 1.4 m (`uds eval perception`:
# `blank_frames`).
BLANK_CONTRAST = 1.0
_LUMA = np.array([0.299, 0.587, 0.114], np.float32)  # ITU-R 601


class PerceptionLoadError(ModelLoadError):
    """Weights that are missing, corrupt, mismatched or of another version: one line for the CLI."""


@dataclass(frozen=True)
class PerceptionMeta:
    norm_mean: tuple[float, float, float, float]
    norm_std: tuple[float, float, float, float]
    dronet_sha256: str  # of the DroNet .pt the networks come from
    covnet_sha256: str
    covnet_loss: str
    features: int = 0  # DroNet's first-stage features after its 5 outputs (0: an export without them)


@dataclass(frozen=True)
class PerceptionEstimate:
    pose: tuple[float, float, float, float]  # r_m, theta_rad, psi_rad, phi_rad of the newest frame
    gate_prob: float  # P(gate in view); the pose is meaningful only above 0.5
    var: tuple[float, float, float, float] | None  # m², rad², rad², rad²; None while warming up
    warming_up: bool
    fault: str | None = None  # set when a network returned non-finite numbers; nothing else is valid then
    novelty: float | None = None  # ν = d²/d²_ref of this frame; None without novelty statistics
    unfamiliarity: float | None = None  # ν_all, the hold's statistic (≤ 1 on 99 % of all training frames)
    contrast: float | None = None  # the frame's block contrast, grey levels (`block_contrast`); None: not measured

    @property
    def blank(self) -> bool:
        """The frame shows nothing (contrast under `BLANK_CONTRAST`): no gate, whatever DroNet says."""
        return self.contrast is not None and self.contrast < BLANK_CONTRAST

    @property
    def gate_visible(self) -> bool:
        return self.fault is None and self.gate_prob >= 0.5 and not self.blank

    @property
    def var_sum(self) -> float | None:
        return None if self.var is None else float(sum(self.var))


class PerceptionBackend(Protocol):
    meta: PerceptionMeta

    def dronet(self, image_rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        """(200, 200, 3) uint8 RGB → (5 + meta.features,): normalised (r, θ, ψ, φ), the visibility logit,
        then the first stage's features."""
        ...

    def covnet(self, seq_norm: NDArray[np.float32]) -> NDArray[np.float32]:
        """(12, 4) normalised predictions, oldest first → (4,) normalised variances."""
        ...


ONNX_WHAT = "ONNX file (make it with `uds export onnx`)"


def _check_file(path: Path, what: str) -> None:
    """Missing, a directory, a FIFO, a device or over 64 MiB: PerceptionLoadError before any library opens it."""
    try:
        check_weights_file(path, what)
    except ModelLoadError as exc:
        raise PerceptionLoadError(str(exc)) from None


def check_image(image_rgb: NDArray[Any]) -> None:
    if not isinstance(image_rgb, np.ndarray) or image_rgb.shape != IMAGE_SHAPE or image_rgb.dtype != np.uint8:
        shape = getattr(image_rgb, "shape", None)
        dtype = getattr(image_rgb, "dtype", type(image_rgb).__name__)
        raise ValueError(f"perception expects a (200, 200, 3) uint8 RGB frame, got {shape} {dtype}")


def block_contrast(image_rgb: NDArray[np.uint8]) -> float:
    """The standard deviation, in grey levels, of the frame's 8×8-pixel block means of luminance.

    Averaging over a block takes the sensor's per-pixel noise down eightfold while keeping any structure a
    gate or a background would show, so a washed-out frame reads near 0 through ordinary sensor noise (σ of
    a few grey levels; on mid-grey a noise burst of σ 15 or more reads above the blank threshold, and the
    frame is used).
    """
    import cv2  # the flight path has it (the camera); imported here so that importing this module stays cheap

    h, w = image_rgb.shape[:2]
    blocks = cv2.resize(image_rgb.astype(np.float32), (w // CONTRAST_BLOCK_PX, h // CONTRAST_BLOCK_PX),
                        interpolation=cv2.INTER_AREA)
    return float((blocks @ _LUMA).std())


# ------------------------------------------------------------------------ backends


class TorchBackend:
    def __init__(self, dronet_path: str | Path, covnet_path: str | Path, threads: int | None = None) -> None:
        import torch

        from models.nets.covnet import load_covnet
        from models.nets.dronet import ModelLoadError, load_dronet
        from models.runtime.version import file_sha256

        if threads is not None:
            torch.set_num_threads(threads)
        try:
            self._dronet, norm, _ = load_dronet(dronet_path)
            self._covnet, cck = load_covnet(covnet_path)
        except ModelLoadError as exc:
            raise PerceptionLoadError(str(exc)) from None
        d_sha = file_sha256(dronet_path)
        if cck.get("dronet_sha256") != d_sha:
            raise PerceptionLoadError(f"{covnet_path}: trained on another DroNet than {dronet_path} "
                                      f"(sha256 {str(cck.get('dronet_sha256'))[:12]}… vs {d_sha[:12]}…)")
        self._dronet = self._dronet.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        self._torch = torch
        self.meta = PerceptionMeta(norm.mean, norm.std, d_sha, file_sha256(covnet_path), str(cck.get("loss")),
                                   self._dronet.config.width)

    def dronet(self, image_rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        torch = self._torch
        # HWC → NCHW as a view: its strides are already channels_last.
        x = torch.from_numpy(image_rgb).permute(2, 0, 1).unsqueeze(0).float()
        with torch.inference_mode():
            out, first = self._dronet.forward_features(x)
            return torch.cat([out, first], 1)[0].numpy().astype(np.float32, copy=False)

    def covnet(self, seq_norm: NDArray[np.float32]) -> NDArray[np.float32]:
        torch = self._torch
        with torch.inference_mode():
            return self._covnet(torch.from_numpy(seq_norm[None]))[0].numpy().astype(np.float32, copy=False)


def _onnx_meta(session: Any, path: Path, arch: str) -> dict[str, str]:
    from models.runtime.version import MODEL_VERSION

    props = dict(session.get_modelmeta().custom_metadata_map)
    if props.get("uds_arch") != arch:
        raise PerceptionLoadError(f"{path}: architecture {excerpt(props.get('uds_arch'))}, expected {arch!r}")
    if props.get("uds_version") != str(MODEL_VERSION):
        raise PerceptionLoadError(f"{path}: model version {excerpt(props.get('uds_version'))}, "
                                  f"expected {MODEL_VERSION}")
    return props


PROVIDERS = {"cpu": "CPUExecutionProvider", "cuda": "CUDAExecutionProvider",
             "tensorrt": "TensorrtExecutionProvider"}


def choose_providers(wanted: str, available: list[str], fallback: bool) -> list[str]:
    """onnxruntime's provider list for `wanted` (cpu, cuda, tensorrt): the accelerator first, the CPU behind
    it for what it cannot run. A provider this onnxruntime lacks is PerceptionLoadError, or, with `fallback`,
    the CPU alone."""
    if wanted not in PROVIDERS:
        raise PerceptionLoadError(f"perception provider must be one of {', '.join(PROVIDERS)}, got {wanted!r}")
    name = PROVIDERS[wanted]
    if name in available:
        return [name] if name == PROVIDERS["cpu"] else [name, PROVIDERS["cpu"]]
    if fallback:
        return [PROVIDERS["cpu"]]
    raise PerceptionLoadError(f"perception provider {wanted}: this onnxruntime offers {', '.join(available)} only "
                              "(on a Jetson install NVIDIA's onnxruntime-gpu wheel; or set [models] "
                              "provider_fallback = true to run on the CPU)")


class OnnxBackend:
    def __init__(self, dronet_path: str | Path, covnet_path: str | Path, threads: int = 1, provider: str = "cpu",
                 provider_fallback: bool = False) -> None:
        import onnxruntime as ort

        self.providers = choose_providers(provider, list(ort.get_available_providers()), provider_fallback)
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        so.log_severity_level = 3
        sessions = []
        for p in (Path(dronet_path), Path(covnet_path)):
            _check_file(p, ONNX_WHAT)
            try:
                sessions.append(ort.InferenceSession(str(p), so, providers=self.providers))
            except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own types for a damaged file
                raise PerceptionLoadError(f"{p}: corrupt or not an ONNX model ({type(exc).__name__})") from None
        self._d, self._c = sessions
        dm = _onnx_meta(self._d, Path(dronet_path), "dronet-resnet8")
        cm = _onnx_meta(self._c, Path(covnet_path), "covnet-lstm")
        if cm.get("uds_dronet_sha256") != dm.get("uds_source_sha256"):
            raise PerceptionLoadError(f"{covnet_path}: trained on another DroNet than {dronet_path}")
        try:
            norm = json.loads(dm["uds_norm"])
            mean, std = tuple(float(x) for x in norm["mean"]), tuple(float(x) for x in norm["std"])
            self.meta = PerceptionMeta(mean, std, dm["uds_source_sha256"],  # type: ignore[arg-type]
                                       cm["uds_source_sha256"], cm.get("uds_loss", "?"),
                                       int(dm.get("uds_features", "0")))
        except (KeyError, TypeError, ValueError, OverflowError, RecursionError):
            raise PerceptionLoadError(f"{dronet_path}: pose normalisation (uds_norm) missing or malformed") from None

    def dronet(self, image_rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        x = np.ascontiguousarray(image_rgb.transpose(2, 0, 1)[None], dtype=np.float32)
        return self._d.run(None, {"images": x})[0][0]

    def covnet(self, seq_norm: NDArray[np.float32]) -> NDArray[np.float32]:
        return self._c.run(None, {"seq": np.ascontiguousarray(seq_norm[None], dtype=np.float32)})[0][0]


# ------------------------------------------------------------------------ the component


class Perception:
    """DroNet + ring buffer + CovNet. Construct with a backend; `load_perception` picks one from files."""

    def __init__(self, backend: PerceptionBackend, novelty: NoveltyModel | None = None) -> None:
        self.backend = backend
        self.meta = backend.meta
        self.novelty = novelty
        self._mean = np.asarray(self.meta.norm_mean, np.float32)
        self._std = np.asarray(self.meta.norm_std, np.float32)
        self._buffer: deque[NDArray[np.float32]] = deque(maxlen=SEQ_LEN)
        self._lock = threading.Lock()

    def reset(self) -> None:
        """Forget the buffer (e.g. after a gap in the frames): the next 11 ticks warm up again."""
        with self._lock:
            self._buffer.clear()

    def snapshot(self) -> list[NDArray[np.float32]]:
        """The ring buffer's contents (for branching a simulated flight; the arrays are never mutated)."""
        with self._lock:
            return list(self._buffer)

    def restore(self, buffer: list[NDArray[np.float32]]) -> None:
        with self._lock:
            self._buffer.clear()
            self._buffer.extend(buffer[-SEQ_LEN:])

    @property
    def buffered(self) -> int:
        return len(self._buffer)

    def step(self, image_rgb: NDArray[np.uint8]) -> PerceptionEstimate:
        check_image(image_rgb)
        contrast = block_contrast(image_rgb)
        with self._lock:
            out = self.backend.dronet(image_rgb)
            if not np.all(np.isfinite(out)):
                return PerceptionEstimate((math.nan,) * 4, 0.0, None, len(self._buffer) < SEQ_LEN,
                                          "DroNet returned non-finite output", contrast=contrast)
            pose_n = np.asarray(out[:4], np.float32)
            nu = None if self.novelty is None or len(out) <= 5 else self.novelty.score(out[5:])
            nu_all = None if self.novelty is None or len(out) <= 5 else self.novelty.unfamiliarity(out[5:])
            self._buffer.append(pose_n)
            pose = pose_n * self._std + self._mean
            gate_prob = float(1.0 / (1.0 + math.exp(-float(np.clip(out[4], -60.0, 60.0)))))
            pose_t = (float(pose[0]), float(pose[1]), float(pose[2]), float(pose[3]))
            if len(self._buffer) < SEQ_LEN:
                return PerceptionEstimate(pose_t, gate_prob, None, True, novelty=nu, unfamiliarity=nu_all,
                                          contrast=contrast)
            var_n = self.backend.covnet(np.stack(self._buffer))
            if not np.all(np.isfinite(var_n)) or np.any(var_n <= 0):
                return PerceptionEstimate(pose_t, gate_prob, None, False, "CovNet returned non-finite output", nu,
                                          nu_all, contrast)
            var = var_n * self._std**2  # σ²_phys = σ²_norm · std²
            if nu is not None and nu > 1.0:
                var = var * np.float32(nu)  # σ² · max(1, ν): the frame is unlike the training world
            return PerceptionEstimate(pose_t, gate_prob, (float(var[0]), float(var[1]), float(var[2]),
                                                          float(var[3])), False, novelty=nu, unfamiliarity=nu_all,
                                      contrast=contrast)


BACKENDS = ("onnx", "torch")
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[1] / "weights"  # models/weights, whatever the cwd


def default_paths(backend: str, weights_dir: str | Path | None = None) -> tuple[Path, Path]:
    """DroNet's and CovNet's files for backend in weights_dir (default: the shipped weights)."""
    w = Path(DEFAULT_WEIGHTS if weights_dir is None else weights_dir)
    ext = "onnx" if backend == "onnx" else "pt"
    return w / f"dronet.{ext}", w / f"covnet.{ext}"


def perception_files(backend: str, weights_dir: str | Path | None = None) -> dict[str, Path]:
    """The files `load_perception(backend, weights_dir=…)` reads, by name: DroNet, CovNet and, when present,
    the novelty statistics; copied into another folder under these names, they load the same from there."""
    d, c = default_paths(backend, weights_dir)
    files = {d.name: d, c.name: c}
    if (d.parent / NOVELTY_FILE).is_file():
        files[NOVELTY_FILE] = d.parent / NOVELTY_FILE
    return files


def check_meta(meta: PerceptionMeta, dronet_path: str | Path) -> None:
    """The pose normalisation must be 4 finite means and 4 finite positive stds."""
    mean, std = np.asarray(meta.norm_mean, np.float64), np.asarray(meta.norm_std, np.float64)
    if mean.shape != (4,) or std.shape != (4,) or not np.all(np.isfinite(mean)) or not np.all(np.isfinite(std)) \
            or not np.all(std > 0.0):
        raise PerceptionLoadError(f"{dronet_path}: pose normalisation must be 4 finite means and 4 finite "
                                  "positive stds")


SELF_TEST_GREY = 128  # DroNet's self-test frame: mid-grey


def self_test(backend: PerceptionBackend, dronet_path: str | Path, covnet_path: str | Path) -> None:
    """DroNet on a mid-grey frame → 5 finite numbers; CovNet on a 12×4 zero sequence → 4 finite variances > 0."""
    frame = np.full(IMAGE_SHAPE, SELF_TEST_GREY, np.uint8)
    for path, net, run, shape in ((dronet_path, "DroNet", lambda: backend.dronet(frame), (5 + backend.meta.features,)),
                                  (covnet_path, "CovNet", lambda: backend.covnet(np.zeros((SEQ_LEN, 4), np.float32)),
                                   (4,))):
        try:
            with np.errstate(all="ignore"):
                out = np.asarray(run(), np.float64)
        except Exception as exc:  # noqa: BLE001 - onnxruntime/torch raise their own types for a wrong graph
            raise PerceptionLoadError(f"{path}: self-test failed: {net} does not run on its input "
                                      f"({type(exc).__name__})") from None
        if out.shape != shape:
            raise PerceptionLoadError(f"{path}: self-test failed: {net} returned shape {out.shape}, expected {shape}")
        if not np.all(np.isfinite(out)):
            raise PerceptionLoadError(f"{path}: self-test failed: {net} returned non-finite output (NaN or inf)")
        if net == "CovNet" and not np.all(out > 0.0):
            raise PerceptionLoadError(f"{path}: self-test failed: CovNet returned a variance <= 0")


def load_perception(backend: str = "onnx", dronet: str | Path | None = None, covnet: str | Path | None = None,
                    threads: int | None = None, weights_dir: str | Path | None = None, provider: str = "cpu",
                    provider_fallback: bool = False, novelty: str | Path | None = None) -> Perception:
    """DroNet + CovNet from weights_dir (default: the shipped weights) unless paths are given, and the
    novelty statistics (`novelty`, default `novelty.npz` beside DroNet, used when that file exists).

    The files are checked (format, architecture, version, DroNet/CovNet pairing, pose normalisation, the
    statistics' DroNet) and self-tested before use; PerceptionLoadError naming the file otherwise.
    """
    if backend not in BACKENDS:
        raise PerceptionLoadError(f"perception backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or not 1 <= threads <= 256):
        raise PerceptionLoadError(f"perception threads must be an integer in 1..256, got {threads!r}")
    d_def, c_def = default_paths(backend, weights_dir)
    d, c = Path(dronet or d_def), Path(covnet or c_def)
    for p in (d, c):
        _check_file(p, ONNX_WHAT if backend == "onnx" else "weights file")
    impl: PerceptionBackend = OnnxBackend(d, c, threads or 1, provider, provider_fallback) if backend == "onnx" \
        else TorchBackend(d, c, threads)
    check_meta(impl.meta, d)
    self_test(impl, d, c)
    n_path = Path(novelty) if novelty is not None else d.parent / NOVELTY_FILE
    if novelty is None and not n_path.exists():
        return Perception(impl)
    if impl.meta.features != FEATURE_DIM:
        raise PerceptionLoadError(f"{d}: exported without the features {n_path.name} needs "
                                  "(export it again with `uds export onnx`)")
    try:
        model = load_novelty(n_path, impl.meta.dronet_sha256)
    except ModelLoadError as exc:
        raise PerceptionLoadError(str(exc)) from None
    return Perception(impl, model)
