#!/bin/bash
# Usage: models/training/ship_perception.sh [train] nll mse
#        models/training/ship_perception.sh longer
#   train: first the data and the training (~75 min on 2 vCPU): DroNet continued from the classic-style
#          DroNet (models/weights/classic/dronet.pt, 15 epochs on the classic style alone) on every training
#          style family, 3 epochs (models/weights/styles) then 5 more at a lower rate, CovNet on it with both
#          losses, the novelty statistics;
#   then:  ship CovNet (loss $1), export ONNX, bench, evaluate on the test splits and the held-out family,
#          write the model cards. The evaluation also reports the race, switcher and fine-tuning goals from
#          the tables under models/cards, so run it again after ship_switcher.sh re-flies the races.
#   longer: the DroNet continued for eight more epochs and flown on the validation courses, not shipped
#           (models/cards/dronet_longer/README.md; ~50 min on 2 vCPU, after `train`'s data)
#   patterns: the DroNet continued on a fifth style family, `patterns`, with CovNet and the novelty
#           statistics fitted to it, evaluated and flown on the validation courses, not shipped, then one label
#           round on it (models/cards/patterns/README.md; ~2 h 40 min on 2 vCPU, after `train`'s data)
#   relabel [FIRST LAST]: label rounds FIRST (2) to LAST (3) on that perception, each flown by the switcher
#           the rounds before it gave, a switcher on all of them flown on the validation courses (~1 h a round)
set -e
cd "$(dirname "$0")/../.."
B=.venv/bin
# CovNet (both losses, nll shipped) on the predictions of DroNet $1/dronet.pt, the novelty statistics fitted to
# the frames of $2, and the ONNX export, all into $1
fit_beside() {
  $B/uds train covnet --data data/perception --out "$1" --dronet "$1/dronet.pt" --loss nll
  $B/uds train covnet --data data/perception --out "$1" --dronet "$1/dronet.pt" --loss mse
  cp "$1/covnet_nll.pt" "$1/covnet.pt"
  $B/uds train novelty --data "$2" --held-out data/perception_shapes --dronet "$1/dronet.pt" --out "$1" \
     --card "$1/novelty.md"
  $B/uds export onnx --dronet "$1/dronet.pt" --covnet "$1/covnet.pt" --out-dir "$1"
}
# switcher $1 on the networks in $2, on the 200 validation courses (seeds from 990,000) at both noise levels,
# into $3_heavy and $3_paper
valrace() { for n in heavy paper; do $B/uds bench race --flights 200 --seed0 990000 --planners uds --noise $n \
  --jobs 2 --fresh --switcher "$1" --weights "$2" --out "$3_$n"; done; }
# label round $1 on the patterns perception (models/cards/patterns/weights): 250 flights from seed
# 925,000 + 1,000·$1 (~52 min), flown by switcher $2 (ε 0.25), kept in labels_r$1; then a switcher trained on
# the label folders $3 with the shipped recipe (240 s per crash, three classes), kept in relabel$1_switcher
# and flown on the validation courses into relabel$1_{heavy,paper}
pat_round() {
  local K=models/cards/patterns C3=min-acc,min-jerk,min-jerk-stop D=data/planner_pat_r$1 R=runs/sw_pat_r$1
  $B/uds data planner --flights 250 --seed0 $((925000 + 1000 * $1)) --jobs 2 --horizon 6 --gates-ahead 2 \
     --behaviour "$2" --epsilon 0.25 --classes $C3 --weights $K/weights --out $D
  mkdir -p $K/labels_r$1 $K/relabel$1_switcher && cp $D/samples.npz $D/meta.json $K/labels_r$1/
  $B/uds train switcher --data "$3" --out $R --seed 0 --objective regress --label-cost time --crash-penalty 240 \
     --classes $C3
  cp $R/switcher.npz $R/switcher.pt $K/relabel$1_switcher/
  valrace $R/switcher.npz $K/weights $K/relabel$1
}
if [ "$1" = longer ]; then
  C=runs/dronet_s3
  K=models/cards/dronet_longer
  $B/uds train dronet --data data/perception --out $C --init models/weights/dronet.pt --epochs 8 --lr 3e-4 --seed 0 --fp32
  fit_beside $C data/perception
  valrace models/cards/dagger/behaviour_r8.npz $C $K/validation
  valrace models/weights/switcher.npz $C $K/validation_p240  # the 240 s switcher shipped after it
  $B/uds eval perception --out $K/eval --dronet $C/dronet.pt --covnet $C/covnet.pt --held-out data/perception_shapes \
     --quiet
  cp $C/dronet_log.jsonl $C/novelty.card.json $K/
  exit 0
fi
if [ "$1" = patterns ]; then
  C=runs/pat
  K=models/cards/patterns
  S=classic,backdrop,clutter,dim,patterns
  $B/uds data perception --product dronet --split train --frames 75000 --styles $S --out data/perception_p
  $B/uds data perception --product dronet --split val --styles $S --out data/perception_p
  $B/uds data perception --product dronet --split test --styles $S --out data/perception_p
  $B/uds train dronet --data data/perception_p --out $C --init models/weights/dronet.pt --epochs 4 --lr 3e-4 --seed 0 \
     --fp32
  fit_beside $C data/perception_p
  $B/uds eval perception --out $C/eval --dronet $C/dronet.pt --covnet $C/covnet.pt \
     --held-out data/perception_shapes --compare-dronet models/weights/dronet.pt --quiet --json > $C/eval.json
  valrace models/weights/switcher.npz $C $K/validation
  # the novelty statistics fitted to the four families' frames instead (as the shipped ones are), flown the same way
  mkdir -p ${C}_n4 && cp $C/dronet.pt $C/dronet.onnx $C/covnet.pt $C/covnet.onnx ${C}_n4/
  $B/uds train novelty --data data/perception --held-out data/perception_shapes --dronet ${C}_n4/dronet.pt \
     --out ${C}_n4 --card ${C}_n4/novelty.md
  valrace models/weights/switcher.npz ${C}_n4 $K/validation_novelty4
  # the candidate as flown best (`--weights models/cards/patterns/weights`), the five-family novelty fit beside it
  mkdir -p $K/weights
  cp ${C}_n4/dronet.pt ${C}_n4/dronet.onnx ${C}_n4/covnet.pt ${C}_n4/covnet.onnx ${C}_n4/novelty.npz $K/weights/
  cp $C/novelty.npz $K/weights/novelty_five_families.npz
  cp $C/dronet_log.jsonl $C/covnet_nll_log.jsonl $K/
  cp $C/novelty.md $K/novelty.md && cp ${C}_n4/novelty.md $K/novelty4.md
  cp $C/eval/result.json $K/eval_result.json
  # one label round flown by the shipped switcher on it, a switcher trained on that round alone
  pat_round 1 models/weights/switcher.npz $K/labels_r1
  exit 0
fi
if [ "$1" = relabel ]; then
  # the rounds from ${2:-2} to ${3:-3}, each flown by the switcher the rounds before it gave, each switcher
  # trained on every round so far (round 1 is `patterns`' own)
  K=models/cards/patterns
  L=$K/labels_r1
  for r in $(seq 2 "${3:-3}"); do
    L=$L,$K/labels_r$r
    if [ "$r" -ge "${2:-2}" ]; then pat_round "$r" $K/relabel$((r - 1))_switcher/switcher.npz "$L"; fi
  done
  exit 0
fi
if [ "$1" = train ]; then
  shift
  $B/uds data perception --product dronet --split all --styles training --out data/perception
  $B/uds data perception --product dronet --split test --styles shapes --out data/perception_shapes
  $B/uds data perception --product covnet --split train --sequences 8000 --styles training --out data/perception
  $B/uds data perception --product covnet --split val --sequences 1000 --styles training --out data/perception
  $B/uds data perception --product covnet --split test --sequences 2000 --styles training --out data/perception
  # fp32: bf16 autocast was 6x slower on this CPU (no bf16 units)
  $B/uds train dronet --data data/perception --out models/weights/styles --init models/weights/classic/dronet.pt \
     --epochs 3 --lr 5e-4 --seed 0 --fp32
  $B/uds train dronet --data data/perception --out models/weights --init models/weights/styles/dronet.pt \
     --epochs 5 --lr 3e-4 --seed 0 --fp32
  $B/uds train covnet --data data/perception --out models/weights --dronet models/weights/dronet.pt --loss nll
  $B/uds train covnet --data data/perception --out models/weights --dronet models/weights/dronet.pt --loss mse
  $B/uds train novelty --data data/perception --held-out data/perception_shapes --card models/weights/novelty.md
fi
LOSS=$1; OTHER=$2
cp models/weights/covnet_$LOSS.pt models/weights/covnet.pt
$B/uds export onnx
mkdir -p models/cards
$B/uds bench perception --seconds 5 --out models/cards/bench
$B/python -m models.training.bench_fine_tune --out models/cards/fine_tune  # before the evaluation, which reads it
# ten epochs instead of three, beside it (models/cards/fine_tune/epochs10/result.md): not the recipe
$B/python -m models.training.bench_fine_tune --out models/cards/fine_tune/epochs10 --work data/fine_tune10 --epochs 10
$B/uds eval perception --json --out models/cards/eval --figure models/cards/noise_levels.png --cards models/weights \
   --bench-json models/cards/bench/result.json --compare-covnet models/weights/covnet_$OTHER.pt \
   --held-out data/perception_shapes --compare-dronet models/weights/classic/dronet.pt \
   --goal-cards models/cards
echo FINISH_DONE
