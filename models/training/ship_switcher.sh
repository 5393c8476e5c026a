#!/bin/bash
# Usage: models/training/ship_switcher.sh [labels]
# Everything behind the shipped switcher and the race tables, in order. With `labels`, it also makes the
# labels (about 55 + 45 min on 2 cores for the five-class rounds, 6 + 36 min for the two-class ones, 30 min
# for the third round, 11 + 17 min for the fourth, 17 min for the fifth, 33 + 28 + 31 min for the
# three-class sixth to eighth); without, it expects data/planner_r0, data/planner_r1, data/planner2_r0_78,
# data/planner2_r2, data/planner4_r0, data/planner4_r1, data/planner5_h5, data/planner5_g2,
# data/planner6_g2, data/planner7_g2s, data/planner8_g2s and data/planner9_g2s.
#   1. DAgger, all five classes labelled: a random behaviour policy (500 flights), a behaviour switcher
#      trained on them, on-policy labels flown by it (300 flights); the switcher those two rounds give
#      (time to the gate + 30 s per crash, min-acc or min-jerk) flies the next round
#      (models/cards/dagger/behaviour_r2.npz: it was the shipped switcher until that round). That round labels
#      only min-acc and min-jerk (300 flights), beside the first 78 random-policy flights labelled the same
#      way (the same numbers for those two classes as the five-class run);
#   2. the switcher those give (time to the gate + 60 s per crash, each class's cost regressed, min-acc or
#      min-jerk, on the two-class sets; models/cards/dagger/behaviour_r3.npz) flies the third round, through
#      the flight loop with the search and the variance rule (250 flights), beside 100 random-policy flights;
#      the switcher trained on the third round alone (models/cards/dagger/behaviour_r4.npz) flies the fourth
#      (250 flights), labelled twice: to the target gate, and on through the gate after it; the switcher
#      the second labelling gives (behaviour_r5.npz) flies the fifth (250 flights, through two gates); the
#      switcher trained on both (behaviour_r6.npz) flies the sixth, which labels min-jerk-stop as well; the
#      three-class switcher trained on the fourth to sixth (behaviour_r7.npz) flies the seventh and, on the
#      retrained DroNet, the eighth; the switcher of the fourth to sixth and eighth rounds (behaviour_r8.npz)
#      is trained again with 240 s per crash and shipped, each step chosen on validation races (40, then
#      200); the paper's recipe beside
#      it (switcher_paper.*, five classes). The validation folders before the eighth round's were flown on
#      the DroNet before (models/weights/styles/dronet.pt with its CovNet and novelty statistics): re-run
#      on the shipped networks, they give other figures;
#   3. the variants on the validation races (seeds 990,000…), then the race benchmark (seeds 1,000,000…).
set -e
cd "$(dirname "$0")/../.."
B=.venv/bin
D=data/planner_r0,data/planner_r1
D2=data/planner2_r0_78,data/planner2_r2
C=min-acc,min-jerk
C3=min-acc,min-jerk,min-jerk-stop
# The recipe (time to the gate + $4 s per crash, default 60, each class's cost regressed), over classes $3
# (default $C)
trainrec() { $B/uds train switcher --data "$1" --out "$2" --seed 0 --objective regress --label-cost time \
  --crash-penalty "${4:-60}" --classes "${3:-$C}"; }
# A round's behaviour switcher: trained with that recipe, kept in the dagger card (the label flights name it)
behaviour() { trainrec "$2" runs/behaviour_r$1 "${3:-$C}" &&
  cp runs/behaviour_r$1/switcher.npz models/cards/dagger/behaviour_r$1.npz; }
if [ "$1" = labels ]; then
  $B/uds data planner --flights 500 --seed0 900000 --jobs 2 --out data/planner_r0
  $B/uds train switcher --data data/planner_r0 --out runs/dagger_b0 --seed 0 --objective regress-l1 \
     --label-cost time --crash-penalty 30
  mkdir -p models/cards/dagger && cp runs/dagger_b0/switcher.npz models/cards/dagger/behaviour_r1.npz
  $B/uds data planner --flights 300 --seed0 900500 --jobs 2 --behaviour models/cards/dagger/behaviour_r1.npz \
     --epsilon 0.25 --out data/planner_r1
  $B/uds train switcher --data $D --out runs/dagger_b1 --seed 0 --objective regress --label-cost time \
     --crash-penalty 30 --classes $C
  cp runs/dagger_b1/switcher.npz models/cards/dagger/behaviour_r2.npz
  $B/uds data planner --flights 300 --seed0 900800 --jobs 2 --behaviour models/cards/dagger/behaviour_r2.npz \
     --epsilon 0.25 --classes $C --out data/planner2_r2
  $B/uds data planner --flights 78 --seed0 900000 --jobs 2 --classes $C --out data/planner2_r0_78
  # round 2 again, two classes (the same numbers for them as data/planner_r1): tried beside, not shipped
  $B/uds data planner --flights 300 --seed0 900500 --jobs 2 --behaviour models/cards/dagger/behaviour_r1.npz \
     --epsilon 0.25 --classes $C --out data/planner2_r1
  # the third round: the flight as it now flies (searching sweeps and creeps; hopeless measurements unused)
  behaviour 3 $D2
  $B/uds data planner --flights 250 --seed0 920000 --jobs 2 --behaviour models/cards/dagger/behaviour_r3.npz \
     --epsilon 0.25 --classes $C --out data/planner4_r1
  $B/uds data planner --flights 100 --seed0 920500 --jobs 2 --classes $C --out data/planner4_r0
  # the fourth round, flown by the switcher the third gave: rollouts to the target gate over 5 s, and
  # through the gate after it over 6 s (the same flights: the same seeds and behaviour)
  behaviour 4 data/planner4_r1
  $B/uds data planner --flights 250 --seed0 921000 --jobs 2 --horizon 5 --behaviour \
     models/cards/dagger/behaviour_r4.npz --epsilon 0.25 --classes $C --out data/planner5_h5
  $B/uds data planner --flights 250 --seed0 921000 --jobs 2 --horizon 6 --gates-ahead 2 --behaviour \
     models/cards/dagger/behaviour_r4.npz --epsilon 0.25 --classes $C --out data/planner5_g2
  # the fifth round, flown by the switcher the fourth gave, labelled through the gate after the target
  behaviour 5 data/planner5_g2
  $B/uds data planner --flights 250 --seed0 922000 --jobs 2 --horizon 6 --gates-ahead 2 --behaviour \
     models/cards/dagger/behaviour_r5.npz --epsilon 0.25 --classes $C --out data/planner6_g2
  # the sixth round, flown by the switcher the fourth and fifth gave, labelled for min-jerk-stop as well
  behaviour 6 data/planner5_g2,data/planner6_g2
  $B/uds data planner --flights 250 --seed0 923000 --jobs 2 --horizon 6 --gates-ahead 2 --behaviour \
     models/cards/dagger/behaviour_r6.npz --epsilon 0.25 --classes $C3 --out data/planner7_g2s
  # the seventh, flown by the three-class switcher the fourth to sixth gave (chosen on validation below)
  behaviour 7 data/planner5_g2,data/planner6_g2,data/planner7_g2s $C3
  $B/uds data planner --flights 250 --seed0 924000 --jobs 2 --horizon 6 --gates-ahead 2 --behaviour \
     models/cards/dagger/behaviour_r7.npz --epsilon 0.25 --classes $C3 --out data/planner8_g2s
  # the eighth, flown by the same switcher on the retrained DroNet (five more epochs; the rounds before it
  # were flown on models/weights/styles/dronet.pt and the CovNet and novelty statistics fitted to it)
  $B/uds data planner --flights 250 --seed0 925000 --jobs 2 --horizon 6 --gates-ahead 2 --behaviour \
     models/cards/dagger/behaviour_r7.npz --epsilon 0.25 --classes $C3 --out data/planner9_g2s
fi
D3=data/planner4_r1
D6=data/planner5_g2,data/planner6_g2
# what the fourth to eighth rounds' labels say, per preset (models/cards/dagger/label_summary.md)
L="data/planner5_h5 data/planner5_g2 data/planner6_g2 data/planner7_g2s data/planner8_g2s data/planner9_g2s"
{ printf '# The fourth to eighth label rounds, per disturbance preset\n\n'
  printf '`python -m models.training.label_summary %s --crash-penalty 60`\n\n' "$L"
  printf '%s\n\n' "$(cat models/cards/dagger/label_summary_legend.txt)"
  $B/python -m models.training.label_summary $L --crash-penalty 60; } > models/cards/dagger/label_summary.md
# Validation races (seeds from 990,000, never the benchmark's) at both noise levels, into OUT_heavy and OUT_paper:
# valrace SWITCHER OUT [FLIGHTS (40) SEED0 (990000) PLANNERS (uds)]
valrace() { for n in heavy paper; do $B/uds bench race --flights "${3:-40}" --seed0 "${4:-990000}" \
  --planners "${5:-uds}" --noise $n --jobs 2 --fresh --switcher "$1" --out "$2_$n"; done; }
trainrec data/planner4_r0,$D3 runs/sw4_random
W=models/cards/switcher_variants/r4_validation
valrace models/cards/dagger/behaviour_r4.npz $W/round3
valrace runs/sw4_random/switcher.npz $W/round3_random
valrace models/cards/dagger/behaviour_r3.npz $W/behaviour_r3
# The fourth round's labels through the gate after the target, chosen on 40 validation races beside the
# switcher that flew the round and the 5 s labels to the target gate alone (behaviour_r5.npz: it flew the
# fifth round)
trainrec data/planner5_h5 runs/sw_h5
W=models/cards/switcher_variants/r5_validation
valrace models/cards/dagger/behaviour_r4.npz $W/shipped
valrace runs/sw_h5/switcher.npz $W/h5
valrace models/cards/dagger/behaviour_r5.npz $W/g2
# The fourth and fifth rounds together, chosen on the same races against the fourth's (behaviour_r6.npz: it
# was the shipped switcher, and flew the sixth round)
valrace models/cards/dagger/behaviour_r6.npz models/cards/switcher_variants/r6_validation/g2r6
# The sixth round's three classes: joined with the two-class rounds (each output learns from the labels
# that have its cost), or alone; and the two-class recipe on all three rounds (behaviour_r7.npz = joined3)
trainrec data/planner7_g2s runs/sw7_only3 $C3
trainrec $D6,data/planner7_g2s runs/sw7_joined2
W=models/cards/switcher_variants/r7_validation
valrace models/cards/dagger/behaviour_r7.npz $W/joined3
valrace runs/sw7_only3/switcher.npz $W/only3
valrace runs/sw7_joined2/switcher.npz $W/joined2
# The seventh round (flown by joined3): joined with the rest, or the three-class rounds alone
D8=$D6,data/planner7_g2s,data/planner8_g2s
trainrec $D8 runs/sw8_joined3 $C3
trainrec data/planner7_g2s,data/planner8_g2s runs/sw8_only3 $C3
W=models/cards/switcher_variants/r8_validation
valrace runs/sw8_joined3/switcher.npz $W/joined3
valrace runs/sw8_only3/switcher.npz $W/only3
# 160 more validation races for joined3 and the two-class switcher before it (the benchmark disagreed with
# the 40); the choice made again on all 200 (r7_validation_160/summary.md)
W=models/cards/switcher_variants/r7_validation_160
valrace models/cards/dagger/behaviour_r6.npz $W/g2r6 160 990040
valrace models/cards/dagger/behaviour_r7.npz $W/joined3 160 990040
# Switching less with it (uds-hyst, uds-dwell) on the same 200 courses (models/cards/hysteresis/validation_200.md)
valrace models/cards/dagger/behaviour_r7.npz models/cards/hysteresis/validation_200 200 990000 uds-hyst,uds-dwell
# The eighth round (flown by behaviour_r7 on the retrained DroNet) joined with the fourth to sixth, against
# behaviour_r7, on 200 validation courses flown on the retrained DroNet (r9_validation/summary.md)
D7=$D6,data/planner7_g2s
D9=$D7,data/planner9_g2s
behaviour 8 $D9 $C3
W=models/cards/switcher_variants/r9_validation
valrace models/cards/dagger/behaviour_r7.npz $W/shipped 200 990000
valrace models/cards/dagger/behaviour_r8.npz $W/joined 200 990000
# The same labels with a larger crash penalty, 120 s and 240 s, on the same 200 courses beside behaviour_r8
# (60 s), and the fixed planners on the `heavy` ones (crash_penalty/summary.md)
W=models/cards/switcher_variants/crash_penalty
for P in 120 240; do
  trainrec $D9 runs/sw_p$P $C3 $P
  valrace runs/sw_p$P/switcher.npz $W/p$P 200 990000
done
$B/uds bench race --flights 200 --seed0 990000 --planners min-jerk,min-jerk-stop --noise heavy --jobs 2 --fresh \
   --out $W/fixed_heavy
$B/uds bench race --flights 200 --seed0 990000 --planners min-vel,min-acc,ruckig --noise heavy --jobs 2 --fresh \
   --out $W/fixed3_heavy
# The shipped switcher, chosen on those races: the fourth to sixth and eighth rounds, 240 s per crash
trainrec $D9 models/weights $C3 240
mkdir -p models/cards/switcher_eval
$B/uds eval switcher --data $D9 --switcher models/weights/switcher.pt --json \
   --figure models/cards/switcher_confusion.png --card models/weights | tail -1 > models/cards/switcher_eval/result.json
$B/uds eval switcher --data $D9 --switcher models/weights/switcher.pt --json --crash-penalty 60 | tail -1 \
   > models/cards/switcher_eval/result_60s.json  # on the 60 s scale of the switchers before it
# decision by decision, on flights it never trained on, labelled as its own labels were
# (models/cards/switcher_eval/held_out.md)
$B/uds data planner --flights 40 --seed0 905000 --jobs 2 --fresh --horizon 6 --gates-ahead 2 \
   --out data/planner_heldout_random
$B/uds data planner --flights 40 --seed0 905100 --jobs 2 --fresh --horizon 6 --gates-ahead 2 \
   --behaviour models/weights/switcher.npz --epsilon 0 --out data/planner_heldout_own
for d in random own; do
  $B/uds eval switcher --data data/planner_heldout_$d --switcher models/weights/switcher.pt --held-out-flights --json \
     | tail -1 > models/cards/switcher_eval/held_out_$d.json
  # on the 60 s scale the switchers before it were scored on
  $B/uds eval switcher --data data/planner_heldout_$d --switcher models/weights/switcher.pt --held-out-flights --json \
     --crash-penalty 60 | tail -1 > models/cards/switcher_eval/held_out_${d}_60s.json
done
$B/python -m models.training.held_out_table models/cards/switcher_eval  # prints the table in held_out.md
$B/uds train switcher --data $D --out runs/paper_recipe --seed 0
cp runs/paper_recipe/switcher.pt models/weights/switcher_paper.pt
cp runs/paper_recipe/switcher.npz models/weights/switcher_paper.npz
$B/uds eval switcher --data $D --switcher models/weights/switcher_paper.pt --json | tail -1 \
   > models/cards/switcher_eval/paper_recipe.json
V=models/cards/switcher_variants
$B/python -m models.training.variants --data data/planner_r0 --out $V/r0_paper \
   --variants paper-ce,paper-regress-l1,time-ce,time-regress-l1-10,time-regress-l1-30,time-regress-l1-100
$B/python -m models.training.variants --data data/planner_r0 --out $V/r0_paper_mse \
   --variants time-regress-30,time-regress-10,paper-regress
$B/python -m models.training.variants --data data/planner_r0 --out $V/r0_paper_agile \
   --variants agile-time-regress-30,agile-time-ce-30,agile-time-regress-100,agile-time-regress-10,agile-paper-ce
$B/python -m models.training.variants --data $D --out $V/r01_paper --baselines '' \
   --variants agile-time-regress-30,agile-time-regress-100,agile-time-regress-10,paper-ce
# The second DAgger round: 40 validation races each, `uds` only; the round-2 behaviour switcher beside them.
$B/python -m models.training.variants --data $D2 --out $V/r2_paper --runs runs/variants_r2 --flights 40 \
   --baselines '' --methods uds --variants agile-time-regress-30,agile-time-regress-100
$B/python -m models.training.variants --data data/planner2_r2 --out $V/r2only_paper --runs runs/variants_r2only \
   --flights 40 --baselines '' --methods uds --variants agile-time-regress-30
$B/python -m models.training.variants --data $D2 --out $V/r2_paper_b --runs runs/variants_r2 --flights 40 \
   --baselines '' --methods uds --variants agile-time-regress-60,agile-time-regress-300
$B/python -m models.training.variants --data data/planner2_r0_78,data/planner2_r1,data/planner2_r2 \
   --out $V/r3_paper --runs runs/variants_r3 --flights 40 --baselines '' --methods uds \
   --variants agile-time-regress-30,agile-time-regress-60,agile-time-regress-100
$B/uds bench race --flights 40 --seed0 990000 --planners uds,uds-hyst,min-acc,min-jerk --noise paper --jobs 2 \
   --switcher models/cards/dagger/behaviour_r2.npz --out $V/r2_validation/behaviour_r2_paper
$B/uds bench race --flights 40 --seed0 990000 --planners uds,min-acc,min-jerk,min-jerk-stop --noise heavy --jobs 2 \
   --switcher models/cards/dagger/behaviour_r2.npz --out $V/r2_validation/behaviour_r2_heavy
for n in agile-time-regress-30 agile-time-regress-60 agile-time-regress-100; do
  $B/uds bench race --flights 40 --seed0 990000 --planners uds --noise heavy --jobs 2 \
     --switcher runs/variants_r2/$n/switcher.pt --out $V/r2_validation/${n}_heavy
done
mkdir -p models/cards/hysteresis
$B/python -m models.training.hysteresis --margins 0,0.005,0.01,0.02,0.05 --flights 40 --out models/cards/hysteresis/paper.json
$B/python -m models.training.hysteresis --margins 0,0.005,0.01,0.02,0.05 --flights 20 --noise heavy \
   --out models/cards/hysteresis/heavy.json
# The rule that leaves unused the measurements CovNet calls hopeless ([planner] max_var_sum): 40 validation
# races each, `uds` only; the shipped value is the highest summed success (`heavy` + `paper`).
for S in 1e9 8 4 2; do
  for n in heavy paper; do
    $B/uds bench race --flights 40 --seed0 990000 --planners uds --noise $n --jobs 2 --fresh --max-var-sum $S \
       --switcher models/cards/dagger/behaviour_r3.npz --out models/cards/max_var_sum/${S}_$n
  done
done
# a flight rule's validation: the shipped switcher on the 200 validation courses per noise level, the fixed
# planners on the `heavy` ones, into $1/uds_* and $1/fixed_heavy
valrule() { valrace models/weights/switcher.npz "$1/uds" 200 990000
  $B/uds bench race --flights 200 --seed0 990000 --planners min-jerk,min-jerk-stop,min-vel,min-acc,ruckig \
     --noise heavy --jobs 2 --fresh --out "$1/fixed_heavy"; }
# The flight's pass bookkeeping (only the gate just passed, seen again ahead along its own facing, takes a pass
# back; a drone at rest too near an unseen gate backs off): the shipped switcher on the 200 validation courses
# per noise level, against crash_penalty/p240_*, and the fixed planners on the `heavy` ones
# (models/cards/pass_bookkeeping/summary.md)
valrule models/cards/pass_bookkeeping
# Blank frames (washed out: no gate, whatever DroNet says): the shipped switcher on the 200 validation courses
# per noise level and the fixed planners on the `heavy` ones, each against the commit before the change flown
# on the same machine (before_*: the same commands in a checkout of a81536e, and there the benchmark's UDS,
# `uds bench race --planners uds --noise heavy|paper --jobs 2 --fresh
#  --out models/cards/blank_frames/before_race_uds_N`; models/cards/blank_frames/summary.md)
valrule models/cards/blank_frames
# Passes at a standstill and the back-off at rest (a drone at rest in the target's opening that sees the next gate
# counts the pass; one at rest nearer than 2.5 m to the estimate backs off at once): the same, against blank_frames/
# (models/cards/at_rest/summary.md)
valrule models/cards/at_rest
# Backing off along the gate's axis (not along the line through the drone), and a pass at a standstill ending the
# search under way: the same, against at_rest/ (models/cards/axis_back_off/summary.md)
valrule models/cards/axis_back_off
# Coasting through a gate it cannot stop short of, when the coast runs out (at the last gate only on two sightings
# within the coast): the same, against axis_back_off/ (models/cards/coast_through/summary.md)
valrule models/cards/coast_through
R=models/cards/race
rm -rf $R && mkdir -p $R
$B/uds bench race --noise paper --jobs 2 --out $R/paper
$B/uds bench race --noise heavy --jobs 2 --out $R/heavy
for n in heavy paper; do  # the switcher before the shipped one, on the same courses
  $B/uds bench race --planners uds --switcher models/cards/dagger/behaviour_r8.npz --noise $n --jobs 2 \
     --out $R/previous_switcher/$n
done
$B/uds bench race --planners uds,uds-dwell,threshold --switcher models/weights/switcher_paper.pt --noise paper \
   --jobs 2 --out $R/paper_recipe
$B/uds bench race --planners uds,uds-dwell,threshold --switcher models/weights/switcher_paper.pt --noise heavy \
   --jobs 2 --out $R/heavy_paper_recipe
$B/python -m sim_bridge.bench.plots tradeoff $R/tradeoff.png $R/paper/result.json $R/heavy/result.json
# the packages and the CPU the tables were made with: a flight's figures move a little with opencv, onnxruntime
# or ruckig, and with the CPU (the same code and packages on another CPU fly other flights: the networks'
# last bits differ, and a flight is chaotic)
{ echo "# Python $($B/python -c 'import sys; print(sys.version.split()[0])'), $(uname -m); the packages the race tables here were made with (pip freeze)"
  echo "# CPU: $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) cores; vector extensions: $(grep -o -w 'avx[0-9a-z_]*' /proc/cpuinfo | sort -u | tr '\n' ' ')"
  $B/pip freeze | grep -v -e '^-e' -e '^# Editable'; } > $R/environment.txt
$B/python -m sim_bridge.bench.switch_steps --flights 8 --planners uds,min-acc,min-jerk > models/cards/switch_steps.md
$B/uds bench planner --seconds 0.5 --out models/cards/bench_planner
echo FINISH_DONE
