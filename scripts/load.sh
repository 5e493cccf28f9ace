#!/usr/bin/env bash
# Load test of `flowmatch serve` (wrk from Debian: apt-get install wrk; curl, jq, python3).
#
#  1. starts the server on a temporary data directory with a small queue bound (QUEUE_BOUND, 20);
#  2. uploads two generated icospheres (scripts/icosphere.py LEVEL; same connectivity);
#  3. posts JOBS (100) jobs, 8 requests at a time, with an Idempotency-Key each; a 503 (queue
#     full) is retried after its Retry-After, so the bound is crossed on purpose;
#  4. meanwhile measures status polling (GET /v1/jobs/{id}, random ids among the first 20 jobs)
#     with wrk while jobs compute, and again at the end with the worker pool idle;
#  5. waits until every job is finished, then checks by GET /v1/jobs?status=... that all JOBS
#     jobs (and no more) succeeded and that every result is served.
# Exit status 0 only when nothing was lost and wrk saw no error and no non-2xx response.
#   scripts/load.sh
# Environment: FLOWMATCH_BIN (default: build and use target/release/flowmatch), JOBS (100),
# QUEUE_BOUND (20), LEVEL (3: 642 vertices), K (20), FIELDS (10), DURATION (10s),
# CONNECTIONS (32), THREADS (2), WORKERS (server rayon threads; default: all cores).
set -euo pipefail
cd "$(dirname "$0")/.."
for c in wrk curl jq python3; do
    command -v "$c" >/dev/null || { echo "missing $c (apt-get install wrk curl jq)" >&2; exit 2; }
done
JOBS=${JOBS:-100} QUEUE_BOUND=${QUEUE_BOUND:-20} LEVEL=${LEVEL:-3} K=${K:-20} FIELDS=${FIELDS:-10}
DURATION=${DURATION:-10s} CONNECTIONS=${CONNECTIONS:-32} THREADS=${THREADS:-2}
if [[ -z "${FLOWMATCH_BIN:-}" ]]; then
    cargo build --release --bin flowmatch
    FLOWMATCH_BIN=target/release/flowmatch
fi
work=$(mktemp -d)
pid=
poster=
cleanup() {
    [[ -s "$work/log" ]] && { echo "--- last server log lines (WARN ... 503: the expected queue_full answers)"; tail -n 5 "$work/log"; }
    [[ -n "$poster" ]] && kill "$poster" 2>/dev/null
    [[ -n "$pid" ]] && kill "$pid" 2>/dev/null && wait "$pid" 2>/dev/null
    rm -rf "$work"
}
trap cleanup EXIT
workers=()
[[ -n "${WORKERS:-}" ]] && workers=(--workers "$WORKERS")
FLOWMATCH_LOG=warn "$FLOWMATCH_BIN" serve --addr 127.0.0.1:0 --data-dir "$work/data" \
    --queue-bound "$QUEUE_BOUND" "${workers[@]}" >"$work/out" 2>"$work/log" &
pid=$!
for _ in $(seq 100); do grep -q listening "$work/out" && break; sleep 0.1; done
url=$(sed -n 's/^flowmatch listening on //p' "$work/out")
[[ -n "$url" ]] || { echo "server did not start" >&2; exit 1; }
echo "server $url ($FLOWMATCH_BIN ${workers[*]}), queue bound $QUEUE_BOUND; $(nproc) cores"

python3 scripts/icosphere.py "$LEVEL" >"$work/a.off"
python3 scripts/icosphere.py "$LEVEL" 1 0.8 0.6 >"$work/b.off"
up() { curl -sf -XPOST -H 'Content-Type: model/x-off' --data-binary @"$1" "$url/v1/meshes"; }
a=$(up "$work/a.off" | jq -r .id)
bjson=$(up "$work/b.off")
b=$(jq -r .id <<<"$bjson")
n=$(jq -r .vertices <<<"$bjson")
body=$(jq -nc --arg a "$a" --arg b "$b" --argjson n "$n" --argjson k "$K" --argjson f "$FIELDS" \
    '{source: $a, target: $b, initial_map: {vertex: [range($n)]}, options: {k: $k, fields: $f}}')
echo "meshes: $n vertices each; job options k = $K, fields = $FIELDS"

# post_job I: POST with Idempotency-Key load-I; on 503 wait Retry-After and retry. Prints the id.
post_job() {
    local code ra
    while true; do
        code=$(curl -s -o "$work/post.$1" -D "$work/hdr.$1" -w '%{http_code}' -XPOST \
            -H 'Content-Type: application/json' -H "Idempotency-Key: load-$1" -d "$body" "$url/v1/jobs")
        case "$code" in
            202) jq -r .id "$work/post.$1"; return 0 ;;
            503)
                ra=$(sed -n 's/^retry-after: *\([0-9]*\).*/\1/Ip' "$work/hdr.$1")
                echo 503 >>"$work/rejected"
                sleep "${ra:-1}" ;;
            *) echo "POST /v1/jobs -> $code: $(cat "$work/post.$1")" >&2; return 1 ;;
        esac
    done
}
count() { curl -sf "$url/v1/jobs?limit=1${1:+&status=$1}" | jq -r .total; }
wrk_lua() {
    { printf 'ids = {'; printf '"%s",' "$@"; printf '}\n'
      echo 'request = function() return wrk.format("GET", "/v1/jobs/" .. ids[math.random(#ids)]) end'
    } >"$work/poll.lua"
}
run_wrk() {
    wrk -t"$THREADS" -c"$CONNECTIONS" -d"$DURATION" --latency -s "$work/poll.lua" "$url" | tee "$work/wrk.txt"
    if grep -qE 'Non-2xx|Socket errors' "$work/wrk.txt"; then echo "wrk saw errors" >&2; exit 1; fi
}

# 1. Post all JOBS jobs in the background, 8 at a time, each retried after Retry-After on 503.
: >"$work/rejected"
: >"$work/ids"
export -f post_job
export work body url
seq 0 $((JOBS - 1)) | xargs -P 8 -I{} bash -c 'post_job {} >>"$work/ids"' &
poster=$!
for _ in $(seq 300); do (( $(wc -l <"$work/ids") >= 20 )) && break; sleep 0.1; done
mapfile -t first <"$work/ids"
echo "first ${#first[@]} jobs accepted; 503s so far: $(wc -l <"$work/rejected")"

# 2. Polling (random ids among the first jobs) while the rest are posted and computed.
wrk_lua "${first[@]}"
done0=$(count succeeded)
echo "--- wrk: GET /v1/jobs/{id} while jobs compute; $(uptime)"
run_wrk
done1=$(count succeeded)
echo "jobs finished during the wrk run: $((done1 - done0)); then enqueued $(count enqueued), processing $(count processing); $(uptime)"

# 3. Everything finishes, nothing lost.
wait "$poster" || { echo "posting failed" >&2; exit 1; }
poster=
t0=$(date +%s)
while (( $(count succeeded) + $(count failed) + $(count canceled) < JOBS )); do
    (( $(date +%s) - t0 < 1800 )) || { echo "timeout waiting for jobs" >&2; exit 1; }
    sleep 1
done
mapfile -t all <"$work/ids"
total=$(count) ok=$(count succeeded) failed=$(count failed) canceled=$(count canceled)
rejected=$(wc -l <"$work/rejected")
echo "jobs posted $JOBS (503 + Retry-After: $rejected times), ids returned ${#all[@]}, distinct $(printf '%s\n' "${all[@]}" | sort -u | wc -l)"
echo "GET /v1/jobs: total $total, succeeded $ok, failed $failed, canceled $canceled"
served=0
for id in "${all[@]}"; do
    [[ $(curl -s -o /dev/null -w '%{http_code}' "$url/v1/jobs/$id/result") == 200 ]] && served=$((served + 1))
done
echo "results served: $served"
curl -sf "$url/metrics" | grep -E '^flowmatch_(jobs_finished_total|jobs_rejected|basis_cache_(hits|misses)_total|stage_duration_seconds_sum)'

# 4. Polling once the pool is idle, for comparison (same ids, now succeeded).
echo "--- wrk: GET /v1/jobs/{id}, worker pool idle; $(uptime)"
run_wrk
if (( total == JOBS && ok == JOBS && served == JOBS && ${#all[@]} == JOBS )); then
    echo "PASS: all $JOBS jobs succeeded, none lost or duplicated"
else
    echo "FAIL" >&2; exit 1
fi
