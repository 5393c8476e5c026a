"""`uds export onnx`: DroNet and CovNet checkpoints → ONNX files for onnxruntime (models/runtime/perception.py).

Each file carries metadata: uds_arch, uds_version, uds_source_sha256 (the .pt it came from), and for DroNet
the pose normalisation (uds_norm), for CovNet uds_dronet_sha256 and uds_loss, so the runtime needs neither
torch nor the checkpoints. DroNet's one output is its 5 numbers followed by its first stage's channel means
(uds_features), which the novelty signal reads. After writing, both are run against torch on random inputs
(parity ≤ 1e-4).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import torch

from models.nets.covnet import ARCH_COVNET, load_covnet
from models.nets.dronet import ARCH_DRONET, MODEL_VERSION, DronetWithFeatures, ModelLoadError, load_dronet
from models.runtime.version import file_sha256
from models.training.results import ExportResult

OPSET = 17
PARITY_TOL = 1e-4


def _set_meta(path: Path, props: dict[str, str]) -> None:
    import onnx

    model = onnx.load(str(path))
    for k, v in props.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    tmp = path.with_suffix(".tmp.onnx")
    onnx.save(model, str(tmp))
    tmp.replace(path)


def _export(module: torch.nn.Module, example: torch.Tensor, path: Path, in_name: str, out_name: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation and shape-check trace warnings
        torch.onnx.export(module, (example,), str(path), dynamo=False, opset_version=OPSET,
                          input_names=[in_name], output_names=[out_name],
                          dynamic_axes={in_name: {0: "batch"}, out_name: {0: "batch"}})


def export_onnx(dronet_pt: str | Path, covnet_pt: str | Path, out_dir: str | Path, seed: int = 0) -> ExportResult:
    import onnxruntime as ort

    out = Path(out_dir)
    dronet, norm, _ = load_dronet(dronet_pt)
    covnet, cck = load_covnet(covnet_pt)
    d_sha, c_sha = file_sha256(dronet_pt), file_sha256(covnet_pt)
    if cck.get("dronet_sha256") != d_sha:
        raise ModelLoadError(f"{covnet_pt}: trained on another DroNet than {dronet_pt}")
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(3, 3, 200, 200, generator=g) * 255.0
    seqs = torch.randn(3, 12, 4, generator=g)
    d_path, c_path = out / "dronet.onnx", out / "covnet.onnx"
    with_features = DronetWithFeatures(dronet).eval()
    _export(with_features, images[:1], d_path, "images", "out")
    _export(covnet, seqs[:1], c_path, "seq", "var")
    common = {"uds_version": str(MODEL_VERSION), "uds_opset": str(OPSET)}
    _set_meta(d_path, {**common, "uds_arch": ARCH_DRONET, "uds_source_sha256": d_sha,
                       "uds_features": str(dronet.config.width),
                       "uds_norm": json.dumps({"mean": list(norm.mean), "std": list(norm.std)})})
    _set_meta(c_path, {**common, "uds_arch": ARCH_COVNET, "uds_source_sha256": c_sha, "uds_dronet_sha256": d_sha,
                       "uds_loss": str(cck.get("loss"))})
    so = ort.SessionOptions()
    so.log_severity_level = 3
    sd = ort.InferenceSession(str(d_path), so, providers=["CPUExecutionProvider"])
    sc = ort.InferenceSession(str(c_path), so, providers=["CPUExecutionProvider"])
    with torch.no_grad():
        d_ref, c_ref = with_features(images).numpy(), covnet(seqs).numpy()
    d_diff = float(np.abs(sd.run(None, {"images": images.numpy()})[0] - d_ref).max())
    c_diff = float(np.abs(sc.run(None, {"seq": seqs.numpy()})[0] - c_ref).max())
    if max(d_diff, c_diff) > PARITY_TOL:
        raise ModelLoadError(f"ONNX export differs from torch by {max(d_diff, c_diff):.2e} (> {PARITY_TOL})")
    return ExportResult(str(d_path), str(c_path), d_diff, c_diff, d_sha, c_sha,
                        {"dronet": d_path.stat().st_size, "covnet": c_path.stat().st_size})
