#!/usr/bin/env bash
# Contract test: schemathesis against openapi.yaml and a running `flowmatch serve`.
# Needs Python 3 and `pip install schemathesis` (PyPI). Starts its own server on a free port with
# a temporary data directory (jobs are queued, not run: the contract is about the HTTP surface).
# Passes when no response is a 5xx and every response conforms to the spec.
#   scripts/contract.sh [extra schemathesis args]
set -euo pipefail
cd "$(dirname "$0")/.."
command -v schemathesis >/dev/null || { echo "pip install schemathesis" >&2; exit 2; }
cargo build --release --bin flowmatch
data=$(mktemp -d)
out=$(mktemp)
trap 'kill "$pid" 2>/dev/null || true; rm -rf "$data" "$out"' EXIT
FLOWMATCH_LOG=warn target/release/flowmatch serve --addr 127.0.0.1:0 --data-dir "$data" \
    --max-concurrent-jobs 0 --queue-bound 100000 >"$out" &
pid=$!
for _ in $(seq 100); do grep -q listening "$out" && break; sleep 0.1; done
url=$(sed -n 's/^flowmatch listening on //p' "$out")
echo "server at $url"
schemathesis run openapi.yaml --url "$url" \
    --checks not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance,response_headers_conformance \
    --max-examples "${MAX_EXAMPLES:-100}" "$@"
