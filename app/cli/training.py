"""`uds data|train|eval|export`: the model pipeline's commands (parsing here; the work in `models.training`).

Heavy imports (torch) happen inside the handlers, so `uds --help` and the simulator commands stay fast.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from app.cli.common import (
    UserError,
    add_jobs_args,
    emit,
    exec_config,
    float_in,
    name_and_number,
    need_extra,
    outputs,
)

# ------------------------------------------------------------------------ handlers


def _styles(text: str) -> tuple[str, ...]:
    """--styles: a comma list of style families; `training` is every family but the held-out one."""
    from sim_bridge.world.scene import TRAINING_FAMILIES

    out: list[str] = []
    for name in (n for n in text.split(",") if n):
        out.extend(TRAINING_FAMILIES if name == "training" else (name,))
    return tuple(out)


def style_weight(text: str) -> tuple[str, float]:
    """FAMILY=W for --style-weight, W > 0."""
    family, weight = name_and_number(text, "FAMILY=W")
    if not weight > 0:
        raise argparse.ArgumentTypeError(f"expected FAMILY=W with W > 0, e.g. classic=3, got {text[:40]!r}")
    return family, weight


def _classes(text: str | None) -> tuple[str, ...] | None:
    return tuple(c for c in text.split(",") if c) if text else None


def _cmd_data(args: argparse.Namespace) -> int:
    if args.what == "clip":
        from sim_bridge.flights.clip import render_clip

        clip = render_clip(Path(args.out or "clip.avi"), seconds=args.seconds,
                           episode_onset_s=args.episode_onset, episode_s=args.episode_s, hover_m=args.hover)
        print(f"uds data clip: {clip.frames} frames, disturbance episode {clip.episode_onset_s:g}-"
              f"{clip.episode_end_s:g} s -> {clip.path}", flush=True)
        emit(clip, args)
        return 0
    if args.what == "planner":
        from models.training.planner_data import PlannerDataConfig, generate_planner_data

        pcfg = PlannerDataConfig(flights=args.flights, seed0=args.seed0,
                                 horizon_s=args.horizon, flight_limit_s=args.flight_limit,
                                 realizations=args.realizations, behaviour=args.behaviour, epsilon=args.epsilon,
                                 classes=_classes(args.label_classes), gates_ahead=args.gates_ahead)
        meta = generate_planner_data(pcfg, Path(args.out or "data/planner"), weights_dir=args.weights,
                                     progress=not args.quiet, jobs=exec_config(args), fresh=args.fresh)
        print(f"uds data planner: {meta.samples} samples from {meta.flights} flights in {meta.wall_time_s} s "
              f"({meta.samples_per_min} samples/min); class share {meta.class_share}", flush=True)
        emit(meta, args)
        return 0
    from models.training.dataset import SPLITS, gen_config, generate
    from models.training.results import PerceptionDataRun

    products = ("dronet", "covnet") if args.product == "all" else (args.product,)
    splits = SPLITS if args.split == "all" else (args.split,)
    parts = {}
    for product in products:
        for split in splits:
            size = args.frames if product == "dronet" else args.sequences
            cfg = gen_config(product, split, size, styles=_styles(args.styles))
            part = generate(cfg, Path(args.out or "data/perception") / f"{product}_{split}", progress=not args.quiet,
                            jobs=exec_config(args), fresh=args.fresh)
            parts[f"{product}_{split}"] = part
            print(f"uds data perception: {product} {split}: {part.frames} frames from {part.flights} flights "
                  f"in {part.wall_time_s} s ({part.frames_per_s} frames/s) -> {args.out or 'data/perception'}/"
                  f"{product}_{split}", flush=True)
    emit(PerceptionDataRun(parts), args)
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    need_extra("torch", "train", f"uds train {args.what}")
    if args.what != "switcher" and args.data is None:
        args.data = "data/perception"
    if args.what == "switcher":
        from models.training.train_switcher import SwitcherTrainConfig, train_switcher

        res = train_switcher(Path(args.data or "data/planner"), Path(args.out), SwitcherTrainConfig(
            epochs=args.epochs or 60, seed=args.seed, max_steps=args.max_steps, objective=args.objective,
            label_cost=args.label_cost, crash_penalty_s=args.crash_penalty,
            classes=_classes(args.classes)),
            progress=not args.quiet)
        print(f"uds train switcher: best val loss {res.best_val_loss:.4f} -> {res.weights}", flush=True)
        emit(res, args)
        return 0
    if args.what == "perception":
        return _train_perception(args)
    if args.what == "novelty":
        from models.training.fit_novelty import fit_and_measure

        nres = fit_and_measure(args.data, args.dronet or "models/weights/dronet.pt", args.out,
                               max_frames=args.max_train_frames or 20_000, threads=args.threads,
                               held_out=args.held_out)
        print(f"uds train novelty: fitted to {nres.fit_frames} clean frames -> {nres.weights}", flush=True)
        if args.card:
            import json

            from models.training.fit_novelty import write_card

            card = Path(args.card)
            card.with_suffix(".card.json").write_text(json.dumps(nres.to_json(), indent=4) + "\n")
            meta = json.loads((Path(args.data) / "dronet_train" / "meta.json").read_text())
            styles = meta.get("config", {}).get("styles") or ["classic"]
            from sim_bridge.world.scene import TRAINING_FAMILIES

            flag = "" if styles == ["classic"] else \
                " --styles " + ("training" if tuple(styles) == tuple(TRAINING_FAMILIES) else ",".join(styles))
            steps = [f"uds data perception --product dronet --split all{flag} --out {args.data}"]
            if args.held_out:
                steps.append(f"uds data perception --product dronet --split test --styles shapes --out {args.held_out}")
            steps.append(f"uds train novelty --data {args.data}" + (f" --held-out {args.held_out}" if args.held_out
                                                                   else "") + f" --card {args.card}")
            write_card(nres.to_json(), card, "\n".join(steps))
        emit(nres, args)
        return 0
    if args.what == "dronet":
        from models.training.train_dronet import DronetTrainConfig, train_dronet

        cfg = DronetTrainConfig(epochs=args.epochs or (3 if args.init else 15), seed=args.seed,
                                batch_size=args.batch_size, lr=args.lr or (3e-4 if args.init else None),
                                weight_decay=args.weight_decay, threads=args.threads, flip=not args.no_flip,
                                max_steps=args.max_steps, max_train_frames=args.max_train_frames,
                                bf16=not args.fp32, no_gate_weight=args.no_gate_weight,
                                style_weights=tuple(args.style_weight))
        result = train_dronet(Path(args.data), Path(args.out), cfg, resume=args.resume, progress=not args.quiet,
                              init=Path(args.init) if args.init else None)
    else:
        from models.training.train_covnet import CovnetTrainConfig, train_covnet

        ccfg = CovnetTrainConfig(epochs=args.epochs or 20, seed=args.seed, loss=args.loss,
                                 batch_size=args.batch_size or 64, lr=args.lr or 1e-3,
                                 weight_decay=args.weight_decay, threads=args.threads,
                                 max_steps=args.max_steps)
        result = train_covnet(Path(args.data), Path(args.out), ccfg, dronet_path=args.dronet,
                              progress=not args.quiet, recorded=Path(args.recorded) if args.recorded else None)
    emit(result, args)
    return 0


def _train_perception(args: argparse.Namespace) -> int:
    """DroNet, then CovNet on it (--loss), then covnet.pt = covnet_{loss}.pt and the ONNX export."""
    import shutil

    from models.training.export_onnx import export_onnx
    from models.training.train_covnet import CovnetTrainConfig, train_covnet
    from models.training.train_dronet import DronetTrainConfig, train_dronet

    out = Path(args.out)
    dres = train_dronet(Path(args.data), out, DronetTrainConfig(
        epochs=args.epochs or 15, seed=args.seed, batch_size=args.batch_size, lr=args.lr,
        weight_decay=args.weight_decay, threads=args.threads, flip=not args.no_flip, max_steps=args.max_steps,
        max_train_frames=args.max_train_frames, bf16=not args.fp32, no_gate_weight=args.no_gate_weight),
        resume=args.resume, progress=not args.quiet)
    cres = train_covnet(Path(args.data), out, CovnetTrainConfig(
        epochs=args.covnet_epochs, seed=args.seed, loss=args.loss, threads=args.threads, max_steps=args.max_steps),
        dronet_path=str(out / "dronet.pt"), progress=not args.quiet)
    shutil.copyfile(out / f"covnet_{args.loss}.pt", out / "covnet.pt")
    xres = export_onnx(out / "dronet.pt", out / "covnet.pt", out)
    from models.training.fit_novelty import fit_and_measure
    from models.training.results import PerceptionTrainResult

    try:
        novelty = fit_and_measure(args.data, out / "dronet.pt", out, threads=args.threads).to_json()
    except ValueError as exc:  # too few clean frames (a smoke test): the networks stand without it
        (out / "novelty.npz").unlink(missing_ok=True)  # statistics of an older DroNet would be refused anyway
        novelty = {"skipped": str(exc)}
        print(f"uds train perception: novelty statistics not fitted: {exc}", flush=True)
    emit(PerceptionTrainResult(dres, cres, xres, novelty), args)
    return 0


def _cmd_label(args: argparse.Namespace) -> int:
    from models.training.label_recording import label_recording
    from models.training.results import PerceptionDataRun

    parts = label_recording(args.recording, args.course, args.out, val_fraction=args.val_fraction,
                            progress=not args.quiet)
    for split, part in parts.items():
        print(f"uds label recording: {split}: {part.frames} frames ({part.visibility_counts}) -> "
              f"{args.out}/dronet_{split}", flush=True)
    emit(PerceptionDataRun({f"dronet_{k}": v for k, v in parts.items()}), args)
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    need_extra("torch", "train", f"uds eval {args.what}")
    if args.what == "switcher":
        from models.training.train_switcher import eval_switcher

        try:
            sres = eval_switcher(args.data or "data/planner", args.switcher, figure=args.figure,
                                 held_out=args.held_out_flights, crash_penalty_s=args.crash_penalty)
        except ValueError as exc:
            raise UserError(str(exc)) from None
        if args.card:
            from models.training.switcher_card import write_switcher_card

            sres = replace(sres, card=tuple(str(p) for p in write_switcher_card(
                sres.to_json(), args.switcher, args.data or "data/planner", Path(args.card))))
        print(f"uds eval switcher: test accuracy {sres.test.accuracy} (majority baseline "
              f"{sres.majority_baseline_accuracy}); test mean cost {sres.test_mean_cost}", flush=True)
        emit(sres, args)
        return 0
    from models.training.eval_perception import eval_perception

    bench = json.loads(Path(args.bench_json).read_text()) if args.bench_json else None
    result = eval_perception(args.data or "data/perception", args.dronet, args.covnet, figure=args.figure,
                             workers=exec_config(args), progress=not args.quiet, compare_covnet=args.compare_covnet,
                             held_out=args.held_out, bench=bench, compare_dronet=args.compare_dronet,
                             goal_cards=args.goal_cards)
    if args.cards:
        from models.training.cards import write_cards

        result = replace(result, cards=tuple(str(p) for p in write_cards(result.to_json(), Path(args.cards), bench)))
    d, c = result.dronet, result.covnet
    g = d["mae_clean_visible_2_10m"]
    print(f"uds eval perception: DroNet clean visible 2-10 m MAE r {g['r_m']} m, theta {g['theta_deg']} deg, "
          f"psi {g['psi_deg']} deg, phi {g['phi_deg']} deg; CovNet mean z2 {c['mean_z2']}, 1-sigma "
          f"{c['coverage_1sigma']}, disturbed/clean var ratio {c['disturbed_to_clean_var_ratio']}", flush=True)
    emit(result, args)
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    need_extra("torch", "train", "uds export onnx")
    need_extra("onnx", "train", "uds export onnx")
    from models.training.export_onnx import export_onnx

    result = export_onnx(args.dronet, args.covnet, args.out_dir)
    print(f"uds export onnx: {result.dronet_onnx}, {result.covnet_onnx} (max |onnx - torch| "
          f"{max(result.max_abs_diff_dronet, result.max_abs_diff_covnet):.1e})", flush=True)
    emit(result, args)
    return 0


# ------------------------------------------------------------------------ parsers


def add_commands(sub: Any) -> None:
    d = sub.add_parser("data", help="generate training data (perception, planner labels) or a test clip")
    d.add_argument("what", choices=("perception", "planner", "clip"))
    d.add_argument("--out", default=None, help="output folder (default data/perception, one subfolder per "
                   "product/split; planner: data/planner); clip: the video file (default clip.avi)")
    d.add_argument("--seconds", type=float_in(0.5, 600.0), default=10.0, help="clip: length")
    d.add_argument("--episode-onset", type=float_in(0.0, 600.0), default=4.0, help="clip: disturbance onset (s)")
    d.add_argument("--episode-s", type=float_in(0.1, 600.0), default=2.5, help="clip: disturbance length (s)")
    d.add_argument("--hover", type=float_in(1.0, 30.0), default=None, metavar="M",
                   help="clip: hover this far before the first gate instead of flying the course")
    d.add_argument("--split", choices=("train", "val", "test", "all"), default="all")
    d.add_argument("--styles", default="classic", metavar="A,B", help="perception: the renderer's style families "
                   "(classic, backdrop, clutter, dim, patterns, shapes; `training` = classic, backdrop, clutter, dim; "
                   "shapes is the held-out family)")
    d.add_argument("--product", choices=("dronet", "covnet", "all"), default="dronet",
                   help="dronet: single frames with images; covnet: 12-frame sequences (ground truth only)")
    d.add_argument("--frames", type=int, default=None, help="DroNet frames (default 60000 train, 6000 val/test)")
    d.add_argument("--sequences", type=int, default=None, help="CovNet sequences (default 20000 train, 2000 val/test)")
    add_jobs_args(d)
    d.add_argument("--flights", type=int, default=400, help="planner: flights to branch (seeds from --seed0)")
    d.add_argument("--seed0", type=int, default=900_000, help="planner: first flight seed (900,000-989,999)")
    d.add_argument("--horizon", type=float, default=2.0, help="planner: rollout horizon in seconds")
    d.add_argument("--gates-ahead", type=int, default=1, help="planner: a rollout ends after this many gate "
                   "passes (2: through the gate after the target too, so a pass that leaves the drone badly placed "
                   "for the next gate is charged with what follows)")
    d.add_argument("--flight-limit", type=float, default=60.0, help="planner: seconds of each behaviour flight")
    d.add_argument("--realizations", type=int, default=1, help="planner: sensor-noise draws per strategy and "
                   "snapshot; > 1 labels by the mean cost")
    d.add_argument("--behaviour", default=None, metavar="SWITCHER", help="planner: fly this switcher file while "
                   "collecting (on-policy data); default: random strategies held 1-6 decisions")
    d.add_argument("--epsilon", type=float, default=0.25, help="planner: with --behaviour, the share of decisions "
                   "flown by a random strategy instead")
    d.add_argument("--classes", dest="label_classes", default=None, metavar="A,B",
                   help="planner: roll out and label only these classes (e.g. min-acc,min-jerk: 2.5x faster); "
                   "the others are stored as NaN, so only a switcher restricted to these can train on them")
    d.add_argument("--weights", default=None, help="planner: folder with dronet.onnx and covnet.onnx "
                   "(default: the shipped models/weights)")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.add_argument("--json", action="store_true", help="print the data summaries as the last line")
    d.set_defaults(func=_cmd_data)

    t = sub.add_parser("train", help="train a network: dronet, covnet, switcher; or fit the novelty statistics "
                       "(how unfamiliar a frame looks) to a DroNet")
    t.add_argument("what", choices=("dronet", "covnet", "perception", "switcher", "novelty"))
    t.add_argument("--data", default=None, help="the folder `uds data` wrote (default data/perception; "
                   "switcher: data/planner)")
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
    t.add_argument("--no-gate-weight", type=float, default=3.0, help="dronet: the weight of frames without the "
                   "next gate in the visibility loss (default 3)")
    t.add_argument("--style-weight", type=style_weight, action="append", default=[], metavar="FAMILY=W",
                   help="dronet: draw that style family's frames W times as often as the others' (repeatable)")
    t.add_argument("--resume", action="store_true", help="dronet: continue from OUT/dronet_last.pt")
    t.add_argument("--init", default=None, metavar="DRONET.pt", help="dronet: fine-tune this checkpoint (e.g. on "
                   "`uds label recording` data; default 3 epochs at lr 3e-4); then label CovNet and fit the "
                   "novelty statistics again")
    t.add_argument("--loss", choices=("nll", "mse"), default="nll",
                   help="covnet: Gaussian NLL on the error, or the paper's MSE on the squared error (Eq. 7)")
    t.add_argument("--objective", choices=("ce", "cost", "regress", "regress-l1"), default="ce",
                   help="switcher: cross-entropy on the cheapest class (paper), the expected realised cost, or "
                   "a regression of each class's cost (the lowest expected cost flies)")
    t.add_argument("--label-cost", choices=("paper", "time"), default="paper",
                   help="switcher: the paper's L (+1000 on a crash) or time to the gate (+ --crash-penalty s)")
    t.add_argument("--classes", default=None, metavar="A,B,...", help="switcher: the classes it may choose "
                   "(default all five; e.g. min-acc,min-jerk)")
    t.add_argument("--crash-penalty", type=float, default=30.0,
                   help="switcher, --label-cost time: the seconds a crash or miss costs")
    t.add_argument("--dronet", default=None, help="covnet: DroNet checkpoint that labels the sequences; "
                   "novelty: the DroNet to fit (default models/weights/dronet.pt)")
    t.add_argument("--recorded", default=None, metavar="DATA", help="covnet: also train on this labelled "
                   "recording (uds label recording; one DroNet was not fine-tuned on)")
    t.add_argument("--quiet", action="store_true")
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=_cmd_train)

    t.add_argument("--covnet-epochs", type=int, default=20, help="perception: CovNet epochs after DroNet's")
    t.add_argument("--card", default=None, metavar="FILE.md", help="novelty: write the model card there (and "
                   "its figures beside it, FILE.card.json)")
    t.add_argument("--held-out", default=None, metavar="DATA", help="novelty: also measure on DATA/dronet_test, "
                   "frames of the held-out style family (uds data perception --styles shapes --split test)")

    e = sub.add_parser("eval", help="evaluate networks on held-out data")
    e.add_argument("what", choices=("perception", "switcher"))
    e.add_argument("--data", default=None, help="perception: the folder with dronet_test and covnet_test "
                   "(default data/perception); switcher: the `uds data planner` folder (default data/planner)")
    e.add_argument("--switcher", default="models/weights/switcher.pt")
    e.add_argument("--dronet", default="models/weights/dronet.pt")
    e.add_argument("--covnet", default="models/weights/covnet.pt")
    e.add_argument("--figure", default=None, metavar="PNG", help="write the noise-level figure here")
    add_jobs_args(e, "perception: covnet_test flights replayed", resumable=False)
    e.add_argument("--compare-covnet", default=None, metavar="PT", help="perception: also score this CovNet "
                   "(e.g. the other loss) and report it as covnet_other")
    e.add_argument("--cards", default=None, metavar="DIR", help="perception: write the model cards here")
    e.add_argument("--card", default=None, metavar="DIR", help="switcher: write switcher.md + .card.json here")
    e.add_argument("--held-out-flights", action="store_true", help="switcher: every flight of DATA is the test "
                   "split (labels from seeds or a behaviour it never trained on)")
    e.add_argument("--bench-json", default=None, metavar="FILE", help="perception: `uds bench perception` JSON "
                   "for the cards' speed and memory figures")
    e.add_argument("--compare-dronet", default=None, metavar="PT", help="perception: also score this DroNet on "
                   "the same frames (e.g. the one it was continued from) and report it as dronet_other")
    e.add_argument("--held-out", default=None, metavar="DATA", help="perception: also score DroNet on "
                   "DATA/dronet_test, frames of a style family kept out of training (uds data perception "
                   "--styles shapes --split test --out DATA)")
    e.add_argument("--goal-cards", default=None, metavar="DIR", help="perception: also report the race, "
                   "switcher and fine-tuning goals from the tables committed under DIR (race/{paper,heavy}/"
                   "result.json, switcher_eval/held_out_{own,random}.json, fine_tune/result.json)")
    e.add_argument("--crash-penalty", type=float_in(0.0, 1e6), default=None, metavar="S",
                   help="switcher: score the decisions with S seconds per crash instead of the switcher's own "
                   "(time label only), to compare switchers trained with different penalties")
    e.add_argument("--quiet", action="store_true")
    outputs(e)
    e.set_defaults(func=_cmd_eval)

    x = sub.add_parser("export", help="export the perception networks to ONNX (for onnxruntime)")
    x.add_argument("what", choices=("onnx",))
    x.add_argument("--dronet", default="models/weights/dronet.pt")
    x.add_argument("--covnet", default="models/weights/covnet.pt")
    x.add_argument("--out-dir", default="models/weights", help="writes dronet.onnx and covnet.onnx here")
    outputs(x)
    x.set_defaults(func=_cmd_export)

    lb = sub.add_parser("label", help="turn a recorded flight into a DroNet training set (with the gates' survey)")
    lb.add_argument("what", choices=("recording",))
    lb.add_argument("recording", help="the recording folder (uds fly --record / uds sim --record: flight-....rec)")
    lb.add_argument("--course", required=True, help="the surveyed gates: a .json/.toml track file (or paper)")
    lb.add_argument("--out", required=True, help="writes OUT/dronet_train and OUT/dronet_val")
    lb.add_argument("--val-fraction", type=float, default=0.2, help="the flight's last share kept for validation")
    lb.add_argument("--quiet", action="store_true")
    lb.add_argument("--json", action="store_true", help="print the sets' summaries as the last line")
    lb.set_defaults(func=_cmd_label)
