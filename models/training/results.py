"""What `uds data`, `uds train`, `uds eval` and `uds export` report, as frozen dataclasses.

Tables of figures keyed by name (per class, per split, per variable) stay mappings inside them; the JSON is
`to_json()` (the data folders' meta.json holds the same JSON).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from app.core.results import Result


@dataclass(frozen=True)
class TrainResult(Result):
    """One network's training run; `weights` is the checkpoint kept (the best validation loss)."""

    model: str  # dronet, covnet, switcher
    epochs_done: int
    steps: int
    best_val_loss: float
    train_wall_s: float
    weights: str
    val: dict[str, Any] | None = None  # the last epoch's validation metrics (none when nothing was left to train)
    images_per_s: float | None = None  # DroNet's training throughput
    threshold: dict[str, Any] | None = None  # the switcher's tuned threshold baseline


@dataclass(frozen=True)
class ExportResult(Result):
    dronet_onnx: str
    covnet_onnx: str
    max_abs_diff_dronet: float  # |ONNX − torch| on fixed random inputs
    max_abs_diff_covnet: float
    dronet_sha256: str
    covnet_sha256: str
    bytes: dict[str, int]


@dataclass(frozen=True)
class PerceptionTrainResult(Result):
    """`uds train perception`: DroNet, CovNet on it, their ONNX export and the novelty statistics' fit."""

    dronet: TrainResult
    covnet: TrainResult
    onnx: ExportResult
    novelty: dict[str, Any] | None = None


@dataclass(frozen=True)
class PerceptionData(Result):
    """One product/split of `uds data perception` (its meta.json)."""

    format: str
    version: int
    config: dict[str, Any]
    frames: int
    sequences: int | None
    seq_len: int
    images_stored: bool
    image_shape: tuple[int, ...]
    flights: int
    seeds: tuple[int, int]  # first and last flight seed
    tick_hz: float
    visibility_counts: dict[str, int]
    band_counts: dict[str, int]
    clean_frames: int
    wall_time_s: float
    frames_per_s: float


@dataclass(frozen=True)
class PerceptionDataRun(Result):
    parts: dict[str, PerceptionData]  # by "{product}_{split}"

    def to_json(self) -> dict[str, Any]:
        return {k: v.to_json() for k, v in self.parts.items()}


@dataclass(frozen=True)
class PlannerData(Result):
    """`uds data planner`'s labels (its meta.json): the class distribution and the throughput."""

    version: int
    config: dict[str, Any]
    complete: bool  # false while the run is going, or when it was stopped
    samples: int
    flights: int
    flight_seeds: tuple[int, ...]
    classes: tuple[str, ...]
    class_counts: dict[str, int]
    class_share: dict[str, float]
    classes_labelled: tuple[str, ...]
    crash_share_per_class: dict[str, float | None]
    class_share_per_preset: dict[str, dict[str, float]]
    wall_time_s: float
    samples_per_min: float
    crash_penalty: float
    horizon_s: float
    files_sha256: dict[str, str] | None = None  # the networks and the behaviour switcher the flights flew


@dataclass(frozen=True)
class SplitScore(Result):
    size: int
    accuracy: float | None
    loss: float | None


@dataclass(frozen=True)
class SwitcherEval(Result):
    """`uds eval switcher`: the switcher against its labels, the threshold baseline and the oracle."""

    train: SplitScore
    val: SplitScore
    test: SplitScore
    majority_class: str
    majority_baseline_accuracy: float | None
    test_mean_cost: dict[str, float]  # by method
    label_cost: str
    threshold: dict[str, Any]
    confusion_test: list[list[int]]
    classes: tuple[str, ...]
    test_crash_rate: dict[str, float] | None = None  # by method
    test_arrival_s: dict[str, float] | None = None
    permutation_importance_test: dict[str, dict[str, float]] | None = None
    prediction_share_by_var_sum_test: dict[str, Any] | None = None
    figure: str | None = None
    card: tuple[str, ...] | None = None
    crash_penalty_s: float | None = None  # label cost time: the seconds a crash cost in these figures


@dataclass(frozen=True)
class PerceptionEval(Result):
    """`uds eval perception`: DroNet's errors and CovNet's calibration on the test splits."""

    frames: int
    dronet: dict[str, Any]
    covnet: dict[str, Any]
    weights: dict[str, str]
    variables: tuple[str, ...]
    covnet_other: dict[str, Any] | None = None  # --compare-covnet
    figure: str | None = None
    cards: tuple[str, ...] | None = None
    goals: dict[str, Any] | None = None  # each goal: value, goal, met (None: not measured)
    dronet_other: dict[str, Any] | None = None  # --compare-dronet: another DroNet on the same frames
    goals_by_style: dict[str, Any] | None = None  # the perception goals per style family
