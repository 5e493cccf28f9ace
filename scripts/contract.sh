#!/usr/bin/env bash
# Contract test: schemathesis (PyPI) against openapi.yaml and a running `flowmatch serve`.
# Needs Python 3, curl, jq and `pip install schemathesis`. Passes when no response is a 5xx and
# every response conforms to the spec (status code, content type, headers, body schema), plus
# schemathesis' other checks (schema-invalid data rejected, Allow on 405, missing required header,
# use after DELETE, ...). Excluded: positive_data_acceptance ("schema-valid request rejected"):
# the server rightly refuses schema-valid bodies that name unknown meshes, maps of the wrong
# length, or bytes that are not a mesh, which no schema can express.
#
# It seeds a temporary data directory first, so that the id-taking routes are exercised on real
# resources and not only on 404s: two generated icospheres (scripts/icosphere.py), one job run to
# `succeeded` (result, ETag), one canceled, and enqueued ones (the server is then restarted with
# --max-concurrent-jobs 0, so the jobs schemathesis creates are queued, never computed). The ids
# reach schemathesis through dictionaries in a generated config file (used with probability 0.7;
# the other cases are generated ids, i.e. 404s).
#   scripts/contract.sh [extra schemathesis args]
# Environment: FLOWMATCH_BIN (default: build and use target/debug/flowmatch), MAX_EXAMPLES (100).
set -euo pipefail
cd "$(dirname "$0")/.."
for c in schemathesis curl jq python3; do
    command -v "$c" >/dev/null || { echo "missing $c (pip install schemathesis; apt-get install curl jq)" >&2; exit 2; }
done
if [[ -z "${FLOWMATCH_BIN:-}" ]]; then
    cargo build --bin flowmatch
    FLOWMATCH_BIN=target/debug/flowmatch
fi
work=$(mktemp -d)
pid=
stop() { [[ -n "$pid" ]] && kill "$pid" 2>/dev/null && wait "$pid" 2>/dev/null; pid=; }
trap 'stop; [[ -s "$work/log" ]] && { echo "--- server log"; tail -n 20 "$work/log"; }; rm -rf "$work"' EXIT
start() {
    FLOWMATCH_LOG=warn "$FLOWMATCH_BIN" serve --addr 127.0.0.1:0 --data-dir "$work/data" \
        --queue-bound 100000 "$@" >"$work/out" 2>>"$work/log" &
    pid=$!
    for _ in $(seq 100); do grep -q listening "$work/out" && break; sleep 0.1; done
    url=$(sed -n 's/^flowmatch listening on //p' "$work/out")
    [[ -n "$url" ]] || { echo "server did not start" >&2; exit 1; }
}
upload() { curl -sf -XPOST -H 'Content-Type: model/x-off' --data-binary @"$1" "$url/v1/meshes" | jq -r .id; }
job() { curl -sf -XPOST -H 'Content-Type: application/json' -d "$1" "$url/v1/jobs" | jq -r .id; }

# 1. Seed: meshes and a succeeded job (jobs run).
python3 scripts/icosphere.py 1 >"$work/a.off"
python3 scripts/icosphere.py 1 1 0.8 0.6 >"$work/b.off"
start
a=$(upload "$work/a.off")
b=$(upload "$work/b.off")
ident=$(jq -nc '[range(42)]')
body=$(jq -nc --arg a "$a" --arg b "$b" --argjson m "$ident" \
    '{source: $a, target: $b, initial_map: {vertex: $m}, ground_truth: "identity", options: {k: 6, fields: 3}}')
done_job=$(job "$body")
for _ in $(seq 600); do
    st=$(curl -sf "$url/v1/jobs/$done_job" | jq -r .status)
    [[ "$st" == succeeded ]] && break
    [[ "$st" == failed || "$st" == canceled ]] && { echo "seed job $st" >&2; exit 1; }
    sleep 0.1
done
[[ "$st" == succeeded ]] || { echo "seed job still $st" >&2; exit 1; }
stop

# 2. Restart with no job execution; enqueued and canceled jobs.
start --max-concurrent-jobs 0
held=$(job "$body")          # keeps both meshes in use: DELETE answers 409
victim=$(job "$body")        # only the cancel route gets it
canceled=$(job "$body")
curl -sf -XPOST "$url/v1/jobs/$canceled/cancel" >/dev/null
echo "server at $url; meshes $a $b; jobs succeeded $done_job, enqueued $held, canceled $canceled"

cat >"$work/schemathesis.toml" <<EOF
[dictionaries.meshes]
values = ["$a", "$b"]
[dictionaries.jobs]
values = ["$done_job", "$held", "$canceled"]
[dictionaries.cancel]
values = ["$done_job", "$canceled", "$victim"]

[[operations]]
include-path-regex = "^/v1/meshes/[{]id[}]"
parameters = { "path.id" = { dictionary = "meshes", probability = 0.7 } }
[[operations]]
include-path-regex = "^/v1/jobs/[{]id[}](/result)?$"
parameters = { "path.id" = { dictionary = "jobs", probability = 0.7 } }
[[operations]]
include-path = "/v1/jobs/{id}/cancel"
parameters = { "path.id" = { dictionary = "cancel", probability = 0.7 } }
[[operations]]
include-name = "POST /v1/jobs"
parameters = { "body.source" = { dictionary = "meshes", probability = 0.7 }, "body.target" = { dictionary = "meshes", probability = 0.7 } }
EOF
schemathesis --config-file "$work/schemathesis.toml" run openapi.yaml --url "$url" \
    --checks all --exclude-checks positive_data_acceptance \
    --max-examples "${MAX_EXAMPLES:-100}" --workers 2 "$@"
# The server must still be healthy afterwards.
curl -sf "$url/healthz" >/dev/null && curl -sf "$url/readyz" >/dev/null
echo "server healthy after the run; responses by status:"
curl -sf "$url/metrics" | grep '^flowmatch_http_requests_total'
curl -sf "$url/metrics" | grep -q '^flowmatch_http_requests_total{status="5' && { echo "5xx seen" >&2; exit 1; }
exit 0
