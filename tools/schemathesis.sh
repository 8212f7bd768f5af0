#!/usr/bin/env bash
# The REST contract under schemathesis: makes a venv under target/ with a pinned schemathesis
# from PyPI, starts `rsu serve` on a free loopback port with a development vehicle token and an
# admin token (recording off), runs schemathesis against api/openapi.yaml with every check and
# the hooks in tools/schemathesis_hooks.py (freshness, sequence, route and map-matching rules of
# a state report), stops the server, and exits non-zero on any failure, on a daemon that died
# or logged a panic, or when no case ran.
# Usage: tools/schemathesis.sh [MAX_EXAMPLES] [MAX_TIME_S] [RSU_BINARY]
#   defaults 25 examples per operation and phase, 90 s for the whole run (the CI step, under
#   about 3 minutes on a 2-core machine with the install); docs/HARDENING.md has a longer run.
# Bounded: the schemathesis run has a wall-clock budget (--max-time) and is killed after
# MAX_TIME_S + 120 s; every request has a timeout; everything started is killed on exit;
# loopback only.
set -euo pipefail
cd "$(dirname "$0")/.."
MAX_EXAMPLES=${1:-25}
MAX_TIME_S=${2:-90}
RSU=${3:-target/release/rsu}
SCHEMATHESIS_VERSION=4.32.5
VENV=target/schemathesis-venv
OUT=target/schemathesis
mkdir -p "$OUT"

if ! "$VENV/bin/schemathesis" --version 2>/dev/null | grep -q "$SCHEMATHESIS_VERSION"; then
  rm -rf "$VENV"
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check "schemathesis==$SCHEMATHESIS_VERSION"
fi
"$VENV/bin/schemathesis" --version

PIDS=()
cleanup() {
  for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done
  for p in "${PIDS[@]}"; do wait "$p" 2>/dev/null || true; done
}
trap cleanup EXIT

# Development credentials, only for this run on loopback.
VEHICLE_TOKEN="schemathesis-vehicle-$RANDOM$RANDOM$RANDOM"
ADMIN_TOKEN="schemathesis-admin-$RANDOM$RANDOM$RANDOM"
RSU_RECORDER_ENABLED=false RSU_LOG=info \
  RSU_SERVER_VEHICLE_TOKENS="$VEHICLE_TOKEN" RSU_SERVER_ADMIN_TOKEN="$ADMIN_TOKEN" \
  "$RSU" serve --listen 127.0.0.1:0 2>"$OUT/serve.log" &
SERVER=$!
PIDS+=("$SERVER")
ADDR=""
for _ in $(seq 100); do
  ADDR=$(sed -n 's/.*addr=\([0-9.:]*\).*/\1/p' "$OUT/serve.log" | head -1)
  [ -n "$ADDR" ] && break
  sleep 0.1
done
[ -n "$ADDR" ] || { echo "schemathesis: the daemon did not start" >&2; cat "$OUT/serve.log" >&2; exit 1; }
for _ in $(seq 100); do
  curl -sf --max-time 2 "http://$ADDR/readyz" >/dev/null && break
  sleep 0.1
done
echo "schemathesis: daemon at $ADDR; at most $MAX_EXAMPLES examples per operation, $MAX_TIME_S s"

rm -f "$OUT/hook-stats.json" "$OUT/report.json"
RC=0
RSU_URL="http://$ADDR" RSU_ADMIN_TOKEN="$ADMIN_TOKEN" RSU_HOOK_STATS="$OUT/hook-stats.json" \
  timeout $((MAX_TIME_S + 120)) "$VENV/bin/schemathesis" --no-color \
  --config-file tools/schemathesis.toml run api/openapi.yaml \
  --url "http://$ADDR" \
  --header "Authorization: Bearer $ADMIN_TOKEN" \
  --checks all \
  --max-examples "$MAX_EXAMPLES" \
  --max-time "$MAX_TIME_S" \
  --workers 2 \
  --seed 11 \
  --request-timeout 10 \
  --generation-database none \
  --report json --report-json-path "$OUT/report.json" \
  2>&1 | tee "$OUT/run.log" || RC=$?

ALIVE=yes
kill -0 "$SERVER" 2>/dev/null || ALIVE=no
curl -sf --max-time 2 "http://$ADDR/healthz" >/dev/null || ALIVE=no
PANICS=$(grep -c "panicked" "$OUT/serve.log" || true)
echo "schemathesis: exit $RC; daemon alive after the run: $ALIVE; panics in its log: $PANICS"
[ -f "$OUT/hook-stats.json" ] && echo "schemathesis: hooks $(cat "$OUT/hook-stats.json")"
if [ "$ALIVE" != yes ] || [ "$PANICS" != 0 ]; then
  tail -50 "$OUT/serve.log" >&2
  exit 1
fi
exit "$RC"
