"""CovNet labels: replay each flight of a sequence set from its seed, run DroNet on every frame, store its predictions.

The sequence sets hold ground truth only (models/training/dataset.py explains why). Replaying `fly(seed)` reproduces
the frames bit for bit; each replayed frame's ground truth is checked against the stored one, so a replay
that drifted (e.g. a changed simulator) fails loudly instead of mislabelling. The CovNet splits are never
seen by DroNet's training, so the errors are test-time errors (the labels come from a held-back split).

Writes SEQ_DIR/predictions.npz: pred_pose (N, 4) physical units, vis_prob (N,), dronet_sha256.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from models.runtime.version import file_sha256
from models.training.dataset import DataError, SequenceSet, load_sequences
from sim_bridge.jobs import ExecConfig, bundle_files, run_jobs, save_npz

_WORKER: dict[str, Any] = {}


def _init(payload: dict[str, bytes]) -> None:
    """Once per worker: DroNet from the bytes the driver sent."""
    import cv2
    import torch

    from models.nets.dronet import load_dronet
    from sim_bridge.jobs import materialise

    cv2.setNumThreads(1)
    torch.set_num_threads(1)  # one process per core
    _WORKER["model"], _WORKER["norm"], _ = load_dronet(materialise(payload) / "dronet.pt")


def _label_flight(args: tuple[int, NDArray[np.int32], NDArray[np.float32], tuple[str, ...]]
                  ) -> tuple[int, NDArray[Any], NDArray[Any]]:
    import torch

    from models.training.flights import fly

    seed, indices, poses, styles = args
    wanted = {int(i): k for k, i in enumerate(indices)}
    images = np.zeros((len(indices), 200, 200, 3), np.uint8)
    found = 0
    for fr in fly(seed, every=1, families=styles):  # the set's style families: the same frames bit for bit
        k = wanted.get(fr.index)
        if k is None:
            continue
        if not np.allclose(np.asarray(fr.pose, np.float32), poses[k], atol=1e-4):
            raise DataError(f"flight {seed} frame {fr.index}: replay differs from the stored ground truth")
        images[k] = fr.image_rgb
        found += 1
        if found == len(indices):
            break
    if found != len(indices):
        raise DataError(f"flight {seed}: replay produced {found} of {len(indices)} frames")
    model, norm = _WORKER["model"], _WORKER["norm"]
    out_pose, out_prob = [], []
    with torch.no_grad():
        for b in range(0, len(images), 64):
            x = torch.from_numpy(images[b:b + 64]).permute(0, 3, 1, 2).float().contiguous(
                memory_format=torch.channels_last)
            out = model(x)
            out_pose.append(norm.denormalise(out[:, :4]).numpy())
            out_prob.append(torch.sigmoid(out[:, 4]).numpy())
    return seed, np.concatenate(out_pose).astype(np.float32), np.concatenate(out_prob).astype(np.float32)


def label_sequences(seq_dir: str | Path, dronet_path: str | Path, workers: int | ExecConfig = 2,
                    progress: bool = True) -> dict[str, Any]:
    """Run DroNet over every frame of a sequence set (replayed) and write predictions.npz beside it."""
    from tqdm import tqdm

    ss: SequenceSet = load_sequences(seq_dir)
    sha = file_sha256(dronet_path)
    lab = ss.labels
    starts = list(lab["flight_start"]) + [len(lab["seed"])]
    styles = tuple(ss.meta["config"].get("styles", ("classic",)))
    jobs = [(int(lab["seed"][a]), lab["index"][a:b], lab["pose"][a:b], styles)
            for a, b in zip(starts[:-1], starts[1:], strict=True)]
    pred = np.zeros((len(lab["seed"]), 4), np.float32)
    prob = np.zeros(len(lab["seed"]), np.float32)
    t0 = time.perf_counter()
    bar = tqdm(total=len(pred), unit="frame", desc=f"covnet labels {Path(seq_dir).name}", disable=not progress,
               mininterval=0.1 if sys.stderr.isatty() else 30.0)
    pos = {seed: (a, b) for (seed, _, _, _), a, b in zip(jobs, starts[:-1], starts[1:], strict=True)}
    cfg = workers if isinstance(workers, ExecConfig) else ExecConfig(jobs=max(1, workers))
    import torch

    threads = torch.get_num_threads()  # one job in this process sets one thread: the caller's comes back after
    try:
        for _, (seed, p, q) in run_jobs(_label_flight, [(f"seed-{j[0]}", j) for j in jobs], init=_init,
                                        payload=bundle_files({"dronet.pt": dronet_path}), cfg=cfg):
            a, b = pos[seed]
            pred[a:b], prob[a:b] = p, q
            bar.update(b - a)
    finally:
        torch.set_num_threads(threads)
    bar.close()
    save_npz(Path(seq_dir) / "predictions.npz", pred_pose=pred, vis_prob=prob, dronet_sha256=np.array(sha))
    wall = time.perf_counter() - t0
    return {"frames": len(pred), "wall_time_s": round(wall, 1), "frames_per_s": round(len(pred) / wall, 1),
            "dronet_sha256": sha}


def load_predictions(seq_dir: str | Path, expect_sha: str | None = None) -> tuple[NDArray[np.float32],
                                                                                   NDArray[np.float32], str]:
    p = Path(seq_dir) / "predictions.npz"
    if not p.is_file():
        raise DataError(f"{p}: missing; label the set with `uds train covnet --dronet WEIGHTS`")
    try:
        with np.load(p) as z:
            pred, prob, sha = z["pred_pose"], z["vis_prob"], str(z["dronet_sha256"])
    except (OSError, ValueError, KeyError, EOFError) as exc:
        raise DataError(f"{p}: unreadable ({exc})") from None
    if expect_sha is not None and sha != expect_sha:
        raise DataError(f"{p}: made by another DroNet (sha256 {sha[:12]}…); relabel with --dronet")
    return pred, prob, sha
