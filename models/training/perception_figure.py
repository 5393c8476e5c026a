"""The noise-level figure (like the paper's): four test frames, two clean and two disturbed, each with its
disturbance levels, DroNet's predicted distance beside the truth, and CovNet's estimated variances.

Frames are picked by a fixed rule, not by eye: among test windows whose newest frame shows the whole gate
3–6 m away, the clean frames are the first window of the first two flights that have one, and the disturbed
frames are the two most severe ones (from different flights). Their images come from replaying the flight.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from models.training.flights import fly
from models.training.severity import severity
from models.training.train_dronet import clean_mask

PANEL = 400
TEXT_H = 92


def _pick(extra: dict[str, Any]) -> list[tuple[int, bool]]:
    lab, ends = extra["labels"], extra["win"].end
    r = lab["pose"][ends, 0]
    ok = (lab["vis"][ends] == 0) & (r >= 3.0) & (r <= 6.0)
    clean = clean_mask(lab["levels"][ends])
    picks: list[tuple[int, bool]] = []
    seen: set[int] = set()
    for k in np.flatnonzero(ok & clean):
        s = int(lab["seed"][ends[k]])
        if s not in seen:
            picks.append((int(k), False))
            seen.add(s)
        if len(picks) == 2:
            break
    sev = severity(lab["levels"][ends])
    for k in np.argsort(-np.where(ok & ~clean, sev, -1.0), kind="stable"):
        if not (ok[k] and not clean[k]):
            break
        s = int(lab["seed"][ends[k]])
        if s not in seen:
            picks.append((int(k), True))
            seen.add(s)
        if len(picks) == 4:
            break
    return picks


def _image(seed: int, index: int) -> NDArray[np.uint8]:
    for fr in fly(seed, every=1):
        if fr.index == index and fr.image_rgb is not None:
            return fr.image_rgb
    raise RuntimeError(f"flight {seed}: frame {index} not reproduced")  # pragma: no cover


def _panel(img_rgb: NDArray[np.uint8], lines: list[str]) -> NDArray[np.uint8]:
    big = cv2.resize(cv2.cvtColor(img_rgb, cv2.COLOR_RGB2BGR), (PANEL, PANEL), interpolation=cv2.INTER_NEAREST)
    text = np.full((TEXT_H, PANEL, 3), 255, np.uint8)
    for i, line in enumerate(lines):
        cv2.putText(text, line, (6, 20 + 22 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([big, text])


def noise_figure(extra: dict[str, Any], path: Path) -> Path | None:
    """Write the 2×2 figure; None when no test window qualifies (tiny sets)."""
    lab, win, var, pred, std = extra["labels"], extra["win"], extra["var"], extra["pred"], extra["std"]
    panels = []
    for k, disturbed in _pick(extra):
        i = int(win.end[k])
        lv = lab["levels"][i]
        v = var[k] * std**2
        levels = ("b {:.2f} c {:.2f} s {:.3f} e {:+.1f} bl {:.1f} n {:.1f}".format(*lv) if disturbed
                  else f"clean (sensor noise {lv[5]:.1f})")
        panels.append(_panel(_image(int(lab["seed"][i]), int(lab["index"][i])), [
            ("DISTURBED  " if disturbed else "CLEAN  ") + levels,
            f"r true {lab['pose'][i, 0]:.2f} m, predicted {pred[i, 0]:.2f} m",
            f"var r {v[0]:.3f} th {v[1]:.4f} ps {v[2]:.4f} ph {v[3]:.4f}",
            f"var sum {v.sum():.3f}",
        ]))
    if not panels:
        return None
    while len(panels) < 4:
        panels.append(np.full_like(panels[0], 255))
    grid = np.vstack([np.hstack(panels[:2]), np.hstack(panels[2:4])])
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), grid):
        raise OSError(f"{path}: could not write the figure")
    return path
