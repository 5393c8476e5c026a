"""DroNet (Loquercio et al. 2018) ResNet-8 for gate pose, and the checkpoint format shared by the networks.

Architecture (paper §II-B): input 200×200×3 RGB (float, 0–255; the first op scales to [−1, 1]) →
conv 5×5/32 stride 2 → max-pool 3×3 stride 2 → three residual blocks (32, 64, 128 channels, stride 2;
pre-activation BN-ReLU-conv 3×3 twice, a 1×1 stride-2 projection on the shortcut, as DroNet) → ReLU →
flatten (7×7×128) → dropout 0.5 → linear → 5 outputs:

- 0–3: the normalised gate pose (r, θ, ψ, φ): y_n = (y − mean) / std, with mean/std from the training
  set's gate-visible frames, stored in the checkpoint (`PoseNorm`);
- 4: the visibility logit. "No gate" is reported by this fifth output: P(gate usable) = sigmoid(logit),
  trained with BCE against visibility ∈ {visible, partial}; the pose regression (paper Eq. 6, MSE) is
  masked to frames where some of the gate is seen (not `not_visible`, ≥ MIN_PIXELS unoccluded pixels).
  On frames without a gate the pose outputs are unconstrained and must not be used.

Horizontal flip is an exact symmetry of the centred pinhole camera: (r, θ, ψ, φ) → (r, θ, −ψ, −φ).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from app.core.files import excerpt
from models.runtime.version import (  # noqa: F401 - ModelLoadError re-exported
    CHECKPOINT_FORMAT,
    MODEL_VERSION,
    ModelLoadError,
    check_weights_file,
)

ARCH_DRONET = "dronet-resnet8"
MIN_PIXELS = 20  # regression mask: at least this many unoccluded gate pixels
POSE_NAMES = ("r", "theta", "psi", "phi")


@dataclass(frozen=True)
class PoseNorm:
    mean: tuple[float, float, float, float]
    std: tuple[float, float, float, float]

    @classmethod
    def default(cls) -> PoseNorm:
        return cls((4.0, math.pi / 2, 0.0, 0.0), (2.0, 0.2, 0.4, 0.4))

    def normalise(self, pose: torch.Tensor) -> torch.Tensor:
        return (pose - pose.new_tensor(self.mean)) / pose.new_tensor(self.std)

    def denormalise(self, pose_n: torch.Tensor) -> torch.Tensor:
        return pose_n * pose_n.new_tensor(self.std) + pose_n.new_tensor(self.mean)


@dataclass(frozen=True)
class DronetConfig:
    width: int = 32  # channels of the first conv and block; blocks are width, 2·width, 4·width
    dropout: float = 0.5
    image_size: int = 200
    outputs: int = 5


class _ResBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.bn1 = nn.BatchNorm2d(c_in)
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride=2, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, stride=1, padding=1, bias=False)
        self.proj = nn.Conv2d(c_in, c_out, 1, stride=2, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.conv1(torch.relu(self.bn1(x)))
        h = self.conv2(torch.relu(self.bn2(h)))
        return h + self.proj(x)


class DroNet(nn.Module):
    def __init__(self, config: DronetConfig = DronetConfig()) -> None:
        super().__init__()
        self.config = config
        w = config.width
        self.conv0 = nn.Conv2d(3, w, 5, stride=2, padding=2)
        self.pool = nn.MaxPool2d(3, stride=2, padding=1)
        self.blocks = nn.Sequential(_ResBlock(w, w), _ResBlock(w, 2 * w), _ResBlock(2 * w, 4 * w))
        self.bn = nn.BatchNorm2d(4 * w)
        self.dropout = nn.Dropout(config.dropout)
        side = config.image_size
        for _ in range(5):  # conv0, pool, three blocks: each halves (rounding up) 200 → 100 → 50 → 25 → 13 → 7
            side = (side + 1) // 2
        self.head = nn.Linear(4 * w * side * side, config.outputs)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images: (N, 3, H, W) float RGB in 0–255 → (N, 5): normalised (r, θ, ψ, φ) and the visibility logit."""
        return self.forward_features(images)[0]

    def forward_features(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(the 5 outputs, the first stage's channel means (N, width)): the latter are what
        `models.runtime.novelty` measures a frame's unfamiliarity on."""
        out, means = self.forward_stages(images)
        return out, means[0]

    def forward_stages(self, images: torch.Tensor, every_stage: bool = False) -> tuple[torch.Tensor,
                                                                                       list[torch.Tensor]]:
        """(the 5 outputs, the channel means of the first stage (conv + pool) and, with `every_stage`, of
        each residual block and of the final BN-ReLU: what `uds train novelty` compares)."""
        if images.ndim != 4 or images.shape[1] != 3 or images.shape[2:] != (self.config.image_size,) * 2:
            raise ValueError(f"DroNet expects (N, 3, {self.config.image_size}, {self.config.image_size}) images, "
                             f"got {tuple(images.shape)}")
        x = images * (2.0 / 255.0) - 1.0
        x = self.pool(self.conv0(x))
        means = [x.mean((2, 3)).float()]
        for block in self.blocks:
            x = block(x)
            if every_stage:
                means.append(x.mean((2, 3)).float())
        x = torch.relu(self.bn(x))
        if every_stage:
            means.append(x.mean((2, 3)).float())
        # The head runs in float32 even under bf16 autocast (training): the pose outputs keep full precision.
        with torch.autocast(x.device.type, enabled=False):
            return self.head(self.dropout(torch.flatten(x, 1).float())), means


class DronetWithFeatures(nn.Module):
    """DroNet's 5 outputs followed by its first-stage features, as one (N, 5 + width) output (the export)."""

    def __init__(self, dronet: DroNet) -> None:
        super().__init__()
        self.dronet = dronet

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        out, first = self.dronet.forward_features(images)
        return torch.cat([out, first], 1)


def count_params(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


# ------------------------------------------------------------------------ checkpoints


def save_checkpoint(path: Path, arch: str, config: Any, state_dict: dict[str, torch.Tensor],
                    extra: dict[str, Any]) -> None:
    """Atomic write of {format, arch, version, config, state_dict, **extra} (torch.save, weights-only loadable)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": CHECKPOINT_FORMAT, "arch": arch, "version": MODEL_VERSION,
               "config": asdict(config), "state_dict": state_dict, **extra}
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def read_checkpoint(path: str | Path, arch: str) -> dict[str, Any]:
    """The checkpoint dict after checking format, architecture and version; ModelLoadError otherwise."""
    p = Path(path)
    check_weights_file(p)  # missing, a FIFO or a device, over 64 MiB: before torch opens it
    try:
        ckpt = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a damaged file
        raise ModelLoadError(f"{p}: corrupt or not a torch checkpoint ({type(exc).__name__})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ModelLoadError(f"{p}: not a UDS model checkpoint")
    if ckpt.get("arch") != arch:
        raise ModelLoadError(f"{p}: architecture {excerpt(ckpt.get('arch'))}, expected {arch!r}")
    if ckpt.get("version") != MODEL_VERSION:
        raise ModelLoadError(f"{p}: model version {excerpt(ckpt.get('version'))}, expected {MODEL_VERSION}")
    return ckpt


def load_dronet(path: str | Path) -> tuple[DroNet, PoseNorm, dict[str, Any]]:
    """(model in eval mode, pose normalisation, checkpoint dict)."""
    ckpt = read_checkpoint(path, ARCH_DRONET)
    try:
        model = DroNet(DronetConfig(**ckpt["config"]))
        model.load_state_dict(ckpt["state_dict"])
        norm = PoseNorm(tuple(ckpt["norm"]["mean"]), tuple(ckpt["norm"]["std"]))  # type: ignore[arg-type]
    except (KeyError, TypeError, RuntimeError, ValueError) as exc:
        raise ModelLoadError(f"{path}: weights do not match {ARCH_DRONET} ({str(exc).splitlines()[0]})") from None
    model.eval()
    return model, norm, ckpt
