"""`uds data|train|eval` subcommands of the model pipeline (parsing only; work happens in run functions).

Heavy imports (torch) happen inside the handlers, so `uds --help` and the simulator commands stay fast.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

Outputs = Callable[[argparse.ArgumentParser], None]


def _stub(what: str, issue: str) -> Callable[[argparse.Namespace], int]:
    from app.cli import not_yet  # app.cli is loaded already: it is what calls add_model_commands

    return not_yet(what, issue)


# ------------------------------------------------------------------------ handlers


def _cmd_data(args: argparse.Namespace) -> int:
    if args.what == "planner":
        return _stub("data planner", "issue 4")(args)
    from models.dataset import SPLITS, gen_config, generate

    products = ("dronet", "covnet") if args.product == "all" else (args.product,)
    splits = SPLITS if args.split == "all" else (args.split,)
    result: dict[str, Any] = {}
    for product in products:
        for split in splits:
            size = args.frames if product == "dronet" else args.sequences
            cfg = gen_config(product, split, size, workers=args.workers)
            meta = generate(cfg, Path(args.out) / f"{product}_{split}", progress=not args.quiet)
            result[f"{product}_{split}"] = meta
            print(f"uds data perception: {product} {split}: {meta['frames']} frames from {meta['flights']} flights "
                  f"in {meta['wall_time_s']} s ({meta['frames_per_s']} frames/s) -> {Path(args.out)}/"
                  f"{product}_{split}", flush=True)
    if args.json:
        print(json.dumps(result))
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    if args.what == "switcher":
        return _stub("train switcher", "issue 4")(args)
    if args.what == "perception":
        return _stub("train perception", "issue 3 phase 2; use `uds train dronet` then `uds train covnet`")(args)
    if args.what == "dronet":
        from models.train_dronet import DronetTrainConfig, train_dronet

        cfg = DronetTrainConfig(epochs=args.epochs or 15, seed=args.seed, batch_size=args.batch_size, lr=args.lr,
                                weight_decay=args.weight_decay, threads=args.threads, flip=not args.no_flip,
                                max_steps=args.max_steps, max_train_frames=args.max_train_frames,
                                bf16=not args.fp32)
        result = train_dronet(Path(args.data), Path(args.out), cfg, resume=args.resume, progress=not args.quiet)
    else:
        from models.train_covnet import CovnetTrainConfig, train_covnet

        ccfg = CovnetTrainConfig(epochs=args.epochs or 20, seed=args.seed, loss=args.loss,
                                 batch_size=args.batch_size or 64, lr=args.lr or 1e-3,
                                 weight_decay=args.weight_decay, threads=args.threads,
                                 max_steps=args.max_steps)
        result = train_covnet(Path(args.data), Path(args.out), ccfg, dronet_path=args.dronet,
                              progress=not args.quiet)
    if args.json:
        print(json.dumps(result))
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    if args.what == "switcher":
        return _stub("eval switcher", "issue 4")(args)
    return _stub("eval perception", "issue 3 phase 2")(args)


# ------------------------------------------------------------------------ parsers


def add_model_commands(sub: Any, outputs: Outputs) -> None:
    d = sub.add_parser("data", help="generate training data (perception; planner: issue 4)")
    d.add_argument("what", choices=("perception", "planner"))
    d.add_argument("--out", default="data/perception", help="output folder (one subfolder per product/split)")
    d.add_argument("--split", choices=("train", "val", "test", "all"), default="all")
    d.add_argument("--product", choices=("dronet", "covnet", "all"), default="dronet",
                   help="dronet: single frames with images; covnet: 12-frame sequences (ground truth only)")
    d.add_argument("--frames", type=int, default=None, help="DroNet frames (default 60000 train, 6000 val/test)")
    d.add_argument("--sequences", type=int, default=None, help="CovNet sequences (default 20000 train, 2000 val/test)")
    d.add_argument("--workers", type=int, default=2)
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.add_argument("--json", action="store_true", help="print the data summaries as the last line")
    d.set_defaults(func=_cmd_data)

    t = sub.add_parser("train", help="train a network: dronet, covnet (switcher: issue 4)")
    t.add_argument("what", choices=("dronet", "covnet", "perception", "switcher"))
    t.add_argument("--data", default="data/perception", help="the folder `uds data perception` wrote")
    t.add_argument("--out", default="models/weights", help="checkpoint folder")
    t.add_argument("--epochs", type=int, default=None, help="default: dronet 15, covnet 20")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--batch-size", type=int, default=None, help="default 64")
    t.add_argument("--lr", type=float, default=None, help="peak learning rate (default 1e-3)")
    t.add_argument("--weight-decay", type=float, default=1e-2)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--max-steps", type=int, default=None, help="stop after this many steps (smoke tests)")
    t.add_argument("--max-train-frames", type=int, default=None, help="use only the first N training frames")
    t.add_argument("--fp32", action="store_true", help="dronet: train in float32 (no bf16 autocast; slower)")
    t.add_argument("--no-flip", action="store_true", help="dronet: no horizontal-flip augmentation")
    t.add_argument("--resume", action="store_true", help="dronet: continue from OUT/dronet_last.pt")
    t.add_argument("--loss", choices=("nll", "mse"), default="nll",
                   help="covnet: Gaussian NLL on the error, or the paper's MSE on the squared error (Eq. 7)")
    t.add_argument("--dronet", default=None, help="covnet: DroNet checkpoint that labels the sequences")
    t.add_argument("--quiet", action="store_true")
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=_cmd_train)

    e = sub.add_parser("eval", help="evaluate networks on held-out data (issue 3 phase 2; switcher: issue 4)")
    e.add_argument("what", choices=("perception", "switcher"))
    outputs(e)
    e.set_defaults(func=_cmd_eval)
