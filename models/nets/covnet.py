"""CovNet (paper §II-B): an LSTM + fully connected head over DroNet's last 12 predictions → 4 variances.

Input (N, 12, 4): DroNet's pose predictions (r, θ, ψ, φ), oldest first, normalised with DroNet's `PoseNorm`.
Output (N, 4): variances σ² = softplus(z) + MIN_VAR of the *newest* prediction's error, in normalised
units (σ²_phys = σ² · std², see `to_physical`). Layers: LSTM(4 → 64, 2 layers) on the sequence, its last
hidden state → Linear 64→32 → ReLU → Linear 32→4 (~53k parameters).

Labels (paper Eq. 7): R_n = diag(e_n e_nᵀ) = e_n², e_n = y_n − ŷ_n (normalised; ψ, φ wrapped), on frames
where the gate is seen. Two losses, chosen by a flag:
- "mse": the paper's L = (1/N) Σ ||R_n − R̂_n||² (squared error regressed directly);
- "nll": Gaussian negative log-likelihood with R̂ as the error variance (Kendall & Gal 2017),
  L = (1/N) Σ_n Σ_k ½ (log σ̂²_k + e²_k / σ̂²_k).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from models.nets.dronet import ModelLoadError, read_checkpoint

ARCH_COVNET = "covnet-lstm"
MIN_VAR = 1e-4
LOSSES = ("nll", "mse")


@dataclass(frozen=True)
class CovnetConfig:
    inputs: int = 4
    hidden: int = 64
    layers: int = 2
    fc: int = 32
    seq_len: int = 12


class CovNet(nn.Module):
    def __init__(self, config: CovnetConfig = CovnetConfig()) -> None:
        super().__init__()
        self.config = config
        self.lstm = nn.LSTM(config.inputs, config.hidden, config.layers, batch_first=True)
        self.fc = nn.Sequential(nn.Linear(config.hidden, config.fc), nn.ReLU(), nn.Linear(config.fc, 4))

    def forward(self, seq: torch.Tensor) -> torch.Tensor:
        """seq: (N, 12, inputs) normalised predictions, oldest first → (N, 4) variances (normalised units)."""
        if seq.ndim != 3 or seq.shape[1:] != (self.config.seq_len, self.config.inputs):
            raise ValueError(f"CovNet expects (N, {self.config.seq_len}, {self.config.inputs}), got {tuple(seq.shape)}")
        h, _ = self.lstm(seq)
        return nn.functional.softplus(self.fc(h[:, -1])) + MIN_VAR


def covnet_loss(var: torch.Tensor, sq_err: torch.Tensor, kind: str) -> torch.Tensor:
    """Mean over rows of Σ_k per-variable loss; var, sq_err (N, 4) in normalised units."""
    if kind == "mse":
        return ((sq_err - var) ** 2).sum(dim=1).mean()  # paper: (1/N) Σ ||R − R̂||²
    if kind == "nll":
        return (0.5 * (torch.log(var) + sq_err / var)).sum(dim=1).mean()
    raise ValueError(f"covnet loss must be one of {', '.join(LOSSES)}, got {kind!r}")


def to_physical(var_norm: torch.Tensor, std: tuple[float, float, float, float]) -> torch.Tensor:
    """Normalised variances → m², rad², rad², rad²."""
    return var_norm * var_norm.new_tensor(std) ** 2


def load_covnet(path: str | Path) -> tuple[CovNet, dict[str, Any]]:
    ckpt = read_checkpoint(path, ARCH_COVNET)
    try:
        model = CovNet(CovnetConfig(**ckpt["config"]))
        model.load_state_dict(ckpt["state_dict"])
    except (KeyError, TypeError, RuntimeError, ValueError) as exc:
        raise ModelLoadError(f"{path}: weights do not match {ARCH_COVNET} ({str(exc).splitlines()[0]})") from None
    model.eval()
    return model, ckpt
