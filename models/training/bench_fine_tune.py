"""How far five minutes of flight in an unfamiliar look take DroNet: fine-tune on them, score before and after.

    python -m models.training.bench_fine_tune --out models/cards/fine_tune

The unfamiliar look is the held-out style family (`shapes`: never in DroNet's training). Five minutes of it
(4,500 frames at 15 Hz, every frame of consecutive flights from seed 0, as a recording keeps them) are
flown by the data generator's scripted pilot and labelled by the renderer, as `uds label recording`
labels a real recording from telemetry and the gates' survey. DroNet is fine-tuned on them from the
shipped weights (`uds train dronet --init`, its defaults: 3 epochs at lr 3e-4; validated on 500 frames of
other flights), then both are scored on the held-out family's test frames (seeds from 700,000: other
courses, other scenes of the family) and on the in-distribution test frames. The goal: r MAE on the held-out
family (clean, fully visible, 2–10 m) within 1.5× the in-distribution figure.

Writes OUT/result.json and OUT/result.md (the frames and weights go to WORK); needs DATA/dronet_test
(`uds data perception`) and HELD_OUT/dronet_test (`uds data perception --styles shapes --split test`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from models.training.dataset import GenConfig, generate, load_frames
from models.training.eval_styles import predict_with_novelty, style_block
from sim_bridge.jobs import ExecConfig

FRAMES = 4_500  # 5 min at 15 Hz
VAL_FRAMES = 500
RATIO_GOAL = 1.5


def _score(weights: Path, folder: Path) -> dict[str, Any]:
    from models.nets.dronet import load_dronet

    model, norm, _ = load_dronet(weights)
    fs = load_frames(folder)
    p = predict_with_novelty(model, norm, fs, None)
    return style_block(fs, p.pose, p.prob, None, None, np.full(len(fs), "all"))["all"]


def run(work: Path, data: Path, held_out: Path, init: Path, seed: int = 0, epochs: int = 3) -> dict[str, Any]:
    import torch

    from models.training.train_dronet import DronetTrainConfig, train_dronet

    torch.set_num_threads(2)
    t0 = time.perf_counter()
    ft_data = work / "data"
    two = ExecConfig(jobs=2)
    generate(GenConfig("dronet", "train", FRAMES, 0, 100_000, 1, ("shapes",)), ft_data / "dronet_train", jobs=two)
    generate(GenConfig("dronet", "val", VAL_FRAMES, 500_000, 600_000, 1, ("shapes",)), ft_data / "dronet_val",
             jobs=two)
    t_data = time.perf_counter() - t0
    tuned = train_dronet(ft_data, work / "weights", DronetTrainConfig(epochs=epochs, seed=seed, lr=3e-4), init=init)
    t_train = time.perf_counter() - t0 - t_data
    res: dict[str, Any] = {"frames": FRAMES, "seconds_of_flight": FRAMES / 15.0, "init": str(init),
                           "epochs": epochs, "seed": seed, "data_wall_s": round(t_data, 1),
                           "train_wall_s": round(t_train, 1)}
    for name, w in (("before", init), ("after", Path(tuned.weights))):
        res[name] = {"held_out": _score(w, held_out / "dronet_test"),
                     "in_distribution": _score(w, data / "dronet_test")}
    r_in = res["before"]["in_distribution"]["mae_clean_visible_2_10m"]["r_m"]
    r_after = res["after"]["held_out"]["mae_clean_visible_2_10m"]["r_m"]
    res["ratio_after_to_in_distribution"] = None if not r_in or r_after is None else round(r_after / r_in, 3)
    res["goal_ratio"] = RATIO_GOAL
    res["met"] = None if res["ratio_after_to_in_distribution"] is None else \
        res["ratio_after_to_in_distribution"] <= RATIO_GOAL
    return res


def _markdown(res: dict[str, Any]) -> str:
    def r(block: dict[str, Any], key: str) -> str:
        v = block[key]["r_m"]
        return "—" if v is None else f"{v} m"

    rows = [f"| {name} | {r(res[name]['held_out'], 'mae_clean_visible_2_10m')} | "
            f"{r(res[name]['held_out'], 'mae_disturbed')} | "
            f"{r(res[name]['in_distribution'], 'mae_clean_visible_2_10m')} | "
            f"{r(res[name]['in_distribution'], 'mae_disturbed')} |" for name in ("before", "after")]
    return "\n".join([
        "# Fine-tuning DroNet on five minutes of an unfamiliar look",
        "", f"`{res['command']}`", "",
        f"{res['frames']:,} frames ({res['seconds_of_flight']:.0f} s of flight) of the held-out style family; "
        f"{res['epochs']} epochs from `{res['init']}`; data {res['data_wall_s']} s, training {res['train_wall_s']} s "
        "on 2 vCPU.", "",
        "| DroNet | held out: r clean 2–10 m | held out: r disturbed | in distribution: r clean 2–10 m "
        "| in distribution: r disturbed |",
        "| --- | --- | --- | --- | --- |", *rows, "",
        f"After / in distribution (before): **{res['ratio_after_to_in_distribution']}** (goal ≤ {res['goal_ratio']}: "
        f"{'met' if res['met'] else 'not met'}).", ""])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="models/cards/fine_tune", help="result.json and result.md")
    ap.add_argument("--work", default="data/fine_tune", help="the generated frames and the fine-tuned weights")
    ap.add_argument("--data", default="data/perception")
    ap.add_argument("--held-out", default="data/perception_shapes")
    ap.add_argument("--init", default="models/weights/dronet.pt")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--epochs", type=int, default=3, help="fine-tuning epochs (the best on the validation frames "
                    "is kept)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    for folder in (Path(args.data), Path(args.held_out)):
        if not (folder / "dronet_test" / "meta.json").is_file():
            print(f"bench fine-tune: {folder}/dronet_test: no frames (make them with uds data perception)",
                  file=sys.stderr)
            return 2
    out.mkdir(parents=True, exist_ok=True)
    res = run(Path(args.work), Path(args.data), Path(args.held_out), Path(args.init), args.seed, args.epochs)
    # the command that writes this result: --out and every option set away from its default (--work is scratch)
    moved = [(f"--{k.replace('_', '-')}", str(getattr(args, k))) for k in ("data", "held_out", "init", "seed", "epochs")
             if getattr(args, k) != ap.get_default(k)]
    res["command"] = " ".join(["python -m models.training.bench_fine_tune", "--out", str(out)]
                              + [w for pair in moved for w in pair])
    (out / "result.json").write_text(json.dumps(res, indent=2) + "\n")
    (out / "result.md").write_text(_markdown(res))
    print(_markdown(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
