#!/usr/bin/env bash
# Soak: `rsu load` against `rsu serve` on a free loopback port for DURATION_S seconds, sampling
# the server's resident memory (VmRSS of /proc/PID/status) and its /metrics (tick errors,
# overruns, skipped ticks) every SAMPLE_S seconds, then printing errors, overruns, RSS after
# the warm-up against RSS at the end (growth %), the load world's vehicles entered and completed
# and the daemon's mean table size. Not in CI (docs/PERFORMANCE.md, "Soak").
#
# Usage: tools/soak.sh [DURATION_S] [VEHICLES]          (defaults: 3600 s, 200 vehicles)
# Environment: RSU (binary, default target/release/rsu), WARMUP_S (default 300),
#   SAMPLE_S (default 30), PROTOCOL (ws|http, default ws), OUT (directory for the samples and
#   logs, default target/soak-<date>).
# The daemon runs on the embedded default configuration with two changes, both for one load
# generator on one address: server.max_vehicles_per_peer = 256 (all VEHICLES come from
# 127.0.0.1) and the flight recorder writing into OUT. Run it niced on a shared machine:
#   nice -n 19 tools/soak.sh
# Exits non-zero when the load reports errors or collisions, a tick failed or overran, or RSS
# grew by 5 % or more after the warm-up. Bounded: the load stops itself after DURATION_S
# (at most 3600, `rsu load`'s own bound), everything started is killed on exit; loopback only.
set -euo pipefail
cd "$(dirname "$0")/.."
DURATION_S=${1:-3600}
VEHICLES=${2:-200}
RSU=${RSU:-target/release/rsu}
WARMUP_S=${WARMUP_S:-300}
SAMPLE_S=${SAMPLE_S:-30}
PROTOCOL=${PROTOCOL:-ws}
OUT=${OUT:-target/soak-$(date +%Y%m%d-%H%M%S)}
mkdir -p "$OUT"
PIDS=()
cleanup() {
  for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done
  for p in "${PIDS[@]}"; do wait "$p" 2>/dev/null || true; done
}
trap cleanup EXIT

cat >"$OUT/soak.toml" <<EOF
[server]
listen = "127.0.0.1:0"
max_vehicles_per_peer = 256
[recorder]
dir = "$OUT/recordings"
EOF
RSU_LOG=warn,intersection_manager::server=info "$RSU" serve --config "$OUT/soak.toml" \
  2>"$OUT/serve.log" &
SERVER=$!
PIDS+=("$SERVER")
ADDR=""
for _ in $(seq 100); do
  ADDR=$(sed -n 's/.*addr=\([0-9.:]*\).*/\1/p' "$OUT/serve.log" | head -1)
  [ -n "$ADDR" ] && break
  sleep 0.1
done
[ -n "$ADDR" ] || { echo "soak: the daemon did not start" >&2; cat "$OUT/serve.log" >&2; exit 1; }
echo "soak: daemon pid $SERVER at $ADDR; $VEHICLES $PROTOCOL vehicles for $DURATION_S s; samples in $OUT/samples.csv"

"$RSU" load --url "http://$ADDR" --vehicles "$VEHICLES" --duration-s "$DURATION_S" \
  --protocol "$PROTOCOL" --config "$OUT/soak.toml" --max-errors 1000000000 --format json \
  >"$OUT/load.json" 2>"$OUT/load.err" &
LOAD=$!
PIDS+=("$LOAD")

# One Prometheus sample's value (0 when absent), summed over its label sets.
metric() {
  awk -v m="$1" '$1 == m || index($1, m "{") == 1 { s += $2 } END { printf "%d\n", s }' "$OUT/metrics.txt"
}
rss_kib() { awk '/^VmRSS:/ { print $2 }' "/proc/$SERVER/status" 2>/dev/null || echo 0; }
echo "t_s,rss_kib,ticks,tick_errors,overruns,skipped,vehicles,reports_accepted,reports_rejected,load1" \
  >"$OUT/samples.csv"
START=$(date +%s)
sample() {
  local t=$(( $(date +%s) - START ))
  curl -sf --max-time 5 "http://$ADDR/metrics" >"$OUT/metrics.txt" || : >"$OUT/metrics.txt"
  echo "$t,$(rss_kib),$(metric rsu_ticks_total),$(metric rsu_tick_errors_total),$(metric rsu_tick_overruns_total),$(metric rsu_ticks_skipped_total),$(metric rsu_vehicles),$(metric rsu_reports_accepted_total),$(metric rsu_reports_rejected_total),$(cut -d' ' -f1 /proc/loadavg)" \
    >>"$OUT/samples.csv"
}
while kill -0 "$LOAD" 2>/dev/null; do
  sample
  # Sleep in short steps so the end of the load is noticed at once.
  for _ in $(seq "$SAMPLE_S"); do kill -0 "$LOAD" 2>/dev/null || break; sleep 1; done
done
sample # with the load over and its vehicles gone: the end
LOAD_RC=0
wait "$LOAD" || LOAD_RC=$?
cp "$OUT/metrics.txt" "$OUT/metrics-end.txt"
kill -TERM "$SERVER" 2>/dev/null || true
wait "$SERVER" 2>/dev/null || true

# The summary: RSS at the first sample at or after the warm-up against the last sample.
python3 - "$OUT" "$WARMUP_S" "$LOAD_RC" <<'EOF'
import csv, json, sys
out, warmup_s, load_rc = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
rows = list(csv.DictReader(open(f"{out}/samples.csv")))
rows = [{k: float(v) for k, v in r.items()} for r in rows]
try:
    load = json.load(open(f"{out}/load.json"))
except (OSError, ValueError):
    load = {}
warm = next((r for r in rows if r["t_s"] >= warmup_s), rows[-1])
# The end: the last sample taken while the load ran (the very last is after it stopped).
running = [r for r in rows if r["t_s"] < rows[-1]["t_s"]] or rows
end = running[-1]
growth = 100.0 * (end["rss_kib"] - warm["rss_kib"]) / max(warm["rss_kib"], 1.0)
peak = max(r["rss_kib"] for r in rows)
last = rows[-1]
summary = {
    "duration_s": last["t_s"],
    "samples": len(rows),
    "load_exit": load_rc,
    "load_errors": load.get("errors"),
    "load_rejected": load.get("rejected"),
    "load_errors_by_kind": load.get("errors_by_kind"),
    "collisions": load.get("collisions"),
    "decisions_received": load.get("decisions_received"),
    "reports_sent": load.get("reports_sent"),
    "vehicles_served": load.get("vehicles_served"),
    "vehicles_entered": load.get("vehicles_entered"),
    "vehicles_completed": load.get("completed"),
    "reports_withheld": load.get("reports_withheld"),
    "ticks": last["ticks"],
    "tick_errors": last["tick_errors"],
    "overruns": last["overruns"],
    "ticks_skipped": last["skipped"],
    "reports_rejected_by_server": last["reports_rejected"],
    "rss_after_warmup_kib": warm["rss_kib"],
    "rss_after_warmup_at_s": warm["t_s"],
    "rss_end_kib": end["rss_kib"],
    "rss_end_at_s": end["t_s"],
    "rss_peak_kib": peak,
    "rss_growth_pct": round(growth, 2),
    "load1_max": max(r["load1"] for r in rows),
    "load1_mean": round(sum(r["load1"] for r in rows) / len(rows), 2),
    "vehicles_in_table_mean": round(sum(r["vehicles"] for r in running) / len(running), 1),
}
json.dump(summary, open(f"{out}/summary.json", "w"), indent=2)
print(json.dumps(summary, indent=2))
ok = (load_rc == 0 and (load.get("errors") or 0) == 0 and (load.get("collisions") or 0) == 0
      and last["tick_errors"] == 0 and last["overruns"] == 0 and growth < 5.0)
print("soak:", "PASS" if ok else "FAIL",
      f"errors {load.get('errors')}, collisions {load.get('collisions')}, tick errors "
      f"{last['tick_errors']:.0f}, overruns {last['overruns']:.0f}, RSS {warm['rss_kib']:.0f} KiB "
      f"at {warm['t_s']:.0f} s -> {end['rss_kib']:.0f} KiB at {end['t_s']:.0f} s ({growth:+.2f} %)")
sys.exit(0 if ok else 1)
EOF
