"""Checkpoint format constants, torch-free so the onnxruntime path never imports torch."""

MODEL_VERSION = 1
CHECKPOINT_FORMAT = "uds-model"


class ModelLoadError(ValueError):
    """A checkpoint that is missing, corrupt, of another architecture or version: one line for the CLI."""
