#!/bin/bash
# Interleaved benches of two flowmatch binaries, A B A B (issue 12: "bench flow / bench eigen are
# not slower"): `bench flow` and `bench eigen MESH --no-peer --repeats 3`, ROUNDS rounds, the load
# before and after each run in OUTDIR/load.txt. Summarise with scripts/bench_ab_summary.py OUTDIR.
# usage: bash scripts/bench_ab.sh OLD_BIN NEW_BIN MESH OUTDIR [ROUNDS]
set -eu
OLD=$1; NEW=$2; M=$3; OUT=$4; ROUNDS=${5:-2}
mkdir -p "$OUT"
for round in $(seq 1 "$ROUNDS"); do
  for kind in flow eigen; do
    for tag in old new; do
      B=$OLD; [ $tag = new ] && B=$NEW
      echo "$(date +%T) load $(cut -d' ' -f1 /proc/loadavg) $kind $tag $round" >> "$OUT/load.txt"
      if [ $kind = flow ]; then "$B" bench flow > "$OUT/flow-$tag-$round.txt" 2>&1
      else "$B" bench eigen "$M" --no-peer --repeats 3 > "$OUT/eigen-$tag-$round.txt" 2>&1; fi
      echo "$(date +%T) load $(cut -d' ' -f1 /proc/loadavg) after" >> "$OUT/load.txt"
    done
  done
done
