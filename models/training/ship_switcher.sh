#!/bin/bash
# Usage: models/training/ship_switcher.sh DATA[,DATA...]  — train the switcher on `uds data planner` output (seed 0), evaluate it on the
# held-out flights (model card, confusion matrix), and fly the race preview: 10 paired flights per method on random courses
# (seeds 1,000,000–1,000,009), `paper` noise with the filter on and off, and `heavy` noise. Outputs under models/cards/.
set -e
cd "$(dirname "$0")/../.."
B=.venv/bin
DATA=$1
$B/uds train switcher --data "$DATA" --out models/weights --seed 0
mkdir -p models/cards/switcher_eval
$B/uds eval switcher --data "$DATA" --switcher models/weights/switcher.pt --json \
   --figure models/cards/switcher_confusion.png --card models/weights | tail -1 > models/cards/switcher_eval/result.json
ALL=min-vel,min-acc,min-jerk,min-jerk-stop,ruckig,uds,threshold
R=models/cards/race_preview
rm -rf $R && mkdir -p $R
$B/uds bench race --flights 10 --planners $ALL --noise paper --jobs 2 --out $R/paper
$B/uds bench race --flights 10 --planners $ALL --noise paper --no-filter --jobs 2 --out $R/paper_raw
$B/uds bench race --flights 10 --planners $ALL --noise heavy --jobs 2 --out $R/heavy
$B/uds bench planner --seconds 0.5 --out models/cards/bench_planner
# Every planner on the paper course and a random one (one line of `uds sim` result JSON each).
S=models/cards/sim_every_planner.jsonl
: > $S
for TRACK in paper random:1000001; do
  for P in min-vel min-acc min-jerk min-jerk-stop ruckig uds threshold oracle; do
    $B/uds sim --planner $P --transport lockstep --track $TRACK --noise paper --json --quiet | tail -1 \
      | $B/python -c "import json,sys; r=json.loads(sys.stdin.read()); r.update(planner='$P', track='$TRACK'); print(json.dumps(r))" >> $S
  done
done
echo FINISH_DONE
