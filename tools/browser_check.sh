#!/usr/bin/env bash
# The dashboard in a real browser: starts `rsu serve` on a free loopback port with recording
# off, drives it with a short `rsu load`, loads GET / in headless Chromium, and checks that the
# page drew vehicles (`data-vehicles` on <body> > 0). Also writes a screenshot.
# Usage: tools/browser_check.sh [RSU_BINARY] [SCREENSHOT_PNG]
# Bounded: every step has a timeout; everything it started is killed on exit; loopback only.
set -euo pipefail
cd "$(dirname "$0")/.."
RSU=${1:-target/release/rsu}
SHOT=${2:-target/dashboard.png}
CHROMIUM=$(command -v chromium || command -v chromium-browser || true)
if [ -z "$CHROMIUM" ]; then
  echo "browser_check: chromium not found (apt-get install -y chromium)" >&2
  exit 1
fi
WORK=$(mktemp -d)
PIDS=()
cleanup() {
  for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done
  for p in "${PIDS[@]}"; do wait "$p" 2>/dev/null || true; done
  rm -rf "$WORK"
}
trap cleanup EXIT

RSU_RECORDER_ENABLED=false RSU_LOG=info "$RSU" serve --listen 127.0.0.1:0 2>"$WORK/serve.log" &
PIDS+=($!)
ADDR=""
for _ in $(seq 100); do
  ADDR=$(sed -n 's/.*addr=\([0-9.:]*\).*/\1/p' "$WORK/serve.log" | head -1)
  [ -n "$ADDR" ] && break
  sleep 0.1
done
[ -n "$ADDR" ] || { echo "browser_check: the daemon did not start" >&2; cat "$WORK/serve.log" >&2; exit 1; }
echo "browser_check: daemon at $ADDR"

timeout 60 "$RSU" load --url "http://$ADDR" --vehicles 60 --duration-s 25 --format json \
  >"$WORK/load.json" 2>"$WORK/load.err" &
PIDS+=($!)
# Let vehicles queue and enter.
for _ in $(seq 100); do
  N=$(curl -sf --max-time 2 "http://$ADDR/v1/status" | sed -n 's/.*"vehicles":\([0-9]*\).*/\1/p')
  [ "${N:-0}" -gt 10 ] && break
  sleep 0.1
done

chrome() {
  timeout 60 "$CHROMIUM" --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
    --disable-background-networking --disable-component-update --disable-sync \
    --user-data-dir="$(mktemp -d -p "$WORK")" --window-size=1400,900 "$@" 2>>"$WORK/chromium.log"
}
chrome --virtual-time-budget=5000 --dump-dom "http://$ADDR/" >"$WORK/dom.html" || true
DRAWN=$(sed -n 's/.*<body[^>]*data-vehicles="\([0-9]*\)".*/\1/p' "$WORK/dom.html" | head -1)
if [ -z "$DRAWN" ]; then
  echo "browser_check: no <body data-vehicles> in the page (page not reached?)" >&2
  head -c 2000 "$WORK/dom.html" >&2 || true
  tail -20 "$WORK/chromium.log" >&2 || true
  exit 1
fi
echo "browser_check: the page drew $DRAWN vehicles"
if [ "$DRAWN" -le 0 ]; then
  echo "browser_check: zero vehicles drawn" >&2
  exit 1
fi
mkdir -p "$(dirname "$SHOT")"
chrome --virtual-time-budget=5000 --screenshot="$SHOT" "http://$ADDR/" >/dev/null || true
[ -s "$SHOT" ] || { echo "browser_check: no screenshot written" >&2; exit 1; }
echo "browser_check: screenshot $SHOT"
