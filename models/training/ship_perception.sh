#!/bin/bash
# Usage: models/training/ship_perception.sh nll mse   — ship CovNet (loss $1), export ONNX, bench, evaluate on the test splits and write the model cards.
set -e
cd "$(dirname "$0")/../.."
B=.venv/bin
LOSS=$1; OTHER=$2
cp models/weights/covnet_$LOSS.pt models/weights/covnet.pt
$B/uds export onnx
mkdir -p models/cards
$B/uds bench perception --seconds 5 --out models/cards/bench
$B/uds eval perception --json --out models/cards/eval --figure models/cards/noise_levels.png --cards models/weights \
   --bench-json models/cards/bench/result.json --compare-covnet models/weights/covnet_$OTHER.pt
echo FINISH_DONE
