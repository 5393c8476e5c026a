"""Checkpoint format constants, torch-free so the onnxruntime path never imports torch."""

MODEL_VERSION = 1
CHECKPOINT_FORMAT = "uds-model"
