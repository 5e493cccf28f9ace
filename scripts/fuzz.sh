#!/usr/bin/env bash
# Fuzz flowmatch's parsers (issue 17): each cargo-fuzz target of fuzz/ for a set time or
# number of runs, one process on one core, then a table of executions and crashes.
#
#   scripts/fuzz.sh                      # every target, 600 s each
#   scripts/fuzz.sh --time 60 npy        # one target, 60 s
#   scripts/fuzz.sh --runs 1000000       # every target, 10^6 executions each
#   scripts/fuzz.sh --runs 1000000 --time 300   # whichever comes first
#
# Needs the nightly toolchain (rustup toolchain install nightly) and cargo-fuzz (installed here
# with `cargo install cargo-fuzz --locked` when missing). Builds in release mode with debug
# assertions and overflow checks (-O -a) and AddressSanitizer, into FUZZ_TARGET_DIR (default
# fuzz/target; set it apart from the main build's target directory, whose flags differ).
# New corpus entries go to fuzz/corpus/TARGET (not kept); the inputs kept under
# tests/fuzz_regressions/TARGET are seeds, and a crash found is written to
# fuzz/artifacts/TARGET/: fix it, copy it to tests/fuzz_regressions/TARGET/ (cargo test replays
# it), and the script exits 1.
set -euo pipefail
cd "$(dirname "$0")/.."

TIME=""
RUNS=""
TARGETS=()
while [ $# -gt 0 ]; do
    case "$1" in
        --time) TIME="$2"; shift 2 ;;
        --runs) RUNS="$2"; shift 2 ;;
        -h|--help) sed -n '2,18p' "$0"; exit 0 ;;
        *) TARGETS+=("$1"); shift ;;
    esac
done
if ! command -v cargo-fuzz >/dev/null 2>&1; then
    cargo install cargo-fuzz --locked
fi
TD="${FUZZ_TARGET_DIR:-$PWD/fuzz/target}"
if [ ${#TARGETS[@]} -eq 0 ]; then
    mapfile -t TARGETS < <(cargo +nightly fuzz list)
fi
cargo +nightly fuzz build -O -a --target-dir "$TD"
LIMIT=()
if [ -n "$RUNS" ]; then LIMIT+=("-runs=$RUNS"); fi
if [ -n "$TIME" ] || [ -z "$RUNS" ]; then LIMIT+=("-max_total_time=${TIME:-600}"); fi
mkdir -p fuzz/logs
status=0
printf '%-14s %14s %8s %8s  %s\n' target executions seconds crashes log > fuzz/logs/summary.txt
for t in "${TARGETS[@]}"; do
    mkdir -p "fuzz/corpus/$t" "tests/fuzz_regressions/$t"
    log="fuzz/logs/$t.log"
    t0=$(date +%s)
    set +e
    cargo +nightly fuzz run -O -a --target-dir "$TD" "$t" "fuzz/corpus/$t" \
        "tests/fuzz_regressions/$t" -- "${LIMIT[@]}" -max_len=65536 -timeout=10 \
        -rss_limit_mb=2048 -print_final_stats=1 >"$log" 2>&1
    rc=$?
    set -e
    secs=$(( $(date +%s) - t0 ))
    execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
    crashes=$(ls "fuzz/artifacts/$t" 2>/dev/null | wc -l)
    if [ $rc -ne 0 ]; then status=1; fi
    printf '%-14s %14s %8s %8s  %s\n' "$t" "${execs:-?}" "$secs" "$crashes" "$log" \
        | tee -a fuzz/logs/summary.txt
done
echo "--- $(date -u +%FT%TZ), load: $(cut -d' ' -f1-3 /proc/loadavg)" >> fuzz/logs/summary.txt
cat fuzz/logs/summary.txt
exit $status
