"""Schemathesis hooks for `rsu serve` (tools/schemathesis.sh).

JSON Schema cannot say what the daemon also requires of a state report (api/openapi.yaml,
StateReport): its `sent_at_ms` within `server.max_report_age_ms` of the server clock and not
ahead of it by more than `server.clock_skew_tolerance_ms`; `seq` increasing per vehicle and
`sent_at_ms` not going back; a `route` that exists in this intersection (GET /v1/intersection);
a position and heading on that route (map matching); `vehicle_id`, when given over HTTP, equal
to the URL's. A generated report that is valid by the schema but breaks one of these is refused
by design (409, 422), which `positive_data_acceptance` would count as a failure.

So, for every *positive* case of `POST /v1/vehicles/{id}/state` (negative cases are left as
generated: they must be refused for their schema violation, whatever else they carry):
- the vehicle id is a fresh one per case (so `seq` and `sent_at_ms` never compete with an
  earlier case's, and no rate bucket is shared), and `vehicle_id` in the body, if present,
  equals it;
- `sent_at_ms` is the current time;
- `route` names a route of the served intersection (in the form generated: an id string or an
  {entry, lane, movement} object), picked from the generated value;
- the position lies on that route's approach line and the heading is the route's there.
Every other field (seq, session, speed, acceleration, steering, kappa, size) stays as generated.
Outside the stateful phase an accepted report's vehicle is deleted again (admin token), so the
run does not fill the vehicle table (`tick.max_vehicles`, `server.max_vehicles_per_peer`), and
half of the positive cases of `GET`/`DELETE /v1/vehicles/{id}` first get a vehicle under their
generated id (once per id), so those operations are tested on vehicles that exist, not only on
404. The stateful phase's sequences see the table as the API left it.

Environment: RSU_URL (the daemon, http://127.0.0.1:PORT) and RSU_ADMIN_TOKEN.
"""

import json
import math
import os
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
import uuid
import zlib

import schemathesis

STATE_PATH = "/v1/vehicles/{id}/state"
BASE_URL = os.environ["RSU_URL"].rstrip("/")
ADMIN_TOKEN = os.environ["RSU_ADMIN_TOKEN"]

with urllib.request.urlopen(f"{BASE_URL}/v1/intersection", timeout=10) as r:
    _INTERSECTION = json.load(r)
# Each route's first segment is its straight approach: (id, start x, start y, heading, length).
ROUTES = []
for _route in _INTERSECTION["routes"]:
    _first = _route["path"]["segments"][0]
    assert _first["kind"] == "line", _route["id"]
    ROUTES.append(
        (
            _route["id"],
            _first["start"]["x"],
            _first["start"]["y"],
            _first["heading_rad"],
            _first["length_m"],
        )
    )
assert ROUTES, "the intersection has no routes"

# What the hooks changed, printed at the end by tools/schemathesis.sh from this file.
STATS_FILE = os.environ.get("RSU_HOOK_STATS")
# Positive cases only: answers by operation and status, and the reports the hooks adjusted.
_stats = {"state_cases_adjusted": 0}
_lock = threading.Lock()


def _count(what, status):
    with _lock:
        by_status = _stats.setdefault(what, {})
        by_status[status] = by_status.get(status, 0) + 1


def _save_stats():
    if STATS_FILE:
        with _lock, open(STATS_FILE, "w") as f:
            json.dump(_stats, f, sort_keys=True)


def _pick(value):
    """A route chosen by the generated value, so the choice varies with the generated data."""
    key = json.dumps(value, sort_keys=True, default=str).encode()
    return ROUTES[zlib.crc32(key) % len(ROUTES)]


def _fraction(value):
    """A number in [0.05, 0.95] from a generated number (where along the approach)."""
    if isinstance(value, (int, float)) and math.isfinite(value):
        return 0.05 + 0.9 * (abs(value) % 1.0)
    return 0.5


def _is_positive(case):
    meta = case.meta
    return meta is None or meta.generation.mode.is_positive


def _is_stateful(case):
    meta = case.meta
    return meta is not None and str(meta.phase.name) == "stateful"


# Ids the hooks created a vehicle for (each at most once: a deleted vehicle stays deleted).
_made = set()


def _admin(method, path, body=None):
    """One request of the hooks' own (admin token); the status, 0 if it could not be sent."""
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(
        f"{BASE_URL}{path}",
        data=data,
        method=method,
        headers={"Authorization": f"Bearer {ADMIN_TOKEN}", "Content-Type": "application/json"},
    )
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code
    except OSError:
        return 0


def _report_on_route(seq, key):
    """A report that acceptance takes: fresh, on a real route's approach, heading along it."""
    route_id, x0, y0, heading, length = _pick(key)
    along = 0.5 * length
    return {
        "seq": seq,
        "sent_at_ms": int(time.time() * 1000),
        "x_m": x0 + along * math.cos(heading),
        "y_m": y0 + along * math.sin(heading),
        "heading_rad": math.atan2(math.sin(heading), math.cos(heading)),
        "speed_mps": 5.0,
        "accel_mps2": 0.0,
        "steer_rad": 0.0,
        "route": route_id,
    }


VEHICLE_PATH = "/v1/vehicles/{id}"


@schemathesis.hook
def before_call(context, case, kwargs):
    if case.operation.path == VEHICLE_PATH and _is_positive(case):
        # Half of the positive GET and DELETE cases find their vehicle (created here, under the
        # generated id, once per id), so those operations reach their 200 and 204 answers, not
        # only 404. Not in the stateful phase: its sequences (e.g. DELETE, then GET) must see
        # the table as the API left it.
        vehicle = case.path_parameters.get("id")
        with _lock:
            fresh = isinstance(vehicle, str) and vehicle not in _made
            if fresh:
                _made.add(vehicle)
        if (fresh and not _is_stateful(case)
                and zlib.crc32(vehicle.encode()) % 2 == 0):
            status = _admin(
                "POST",
                f"/v1/vehicles/{urllib.parse.quote(vehicle, safe='')}/state",
                _report_on_route(int(time.time() * 1000), vehicle),
            )
            _count("vehicles_made_for_get_delete", str(status))
        return
    if case.operation.path != STATE_PATH or case.method.upper() != "POST":
        return
    if not _is_positive(case) or not isinstance(case.body, dict):
        return
    body = case.body
    vehicle = "st-" + uuid.uuid4().hex
    case.path_parameters["id"] = vehicle
    if "vehicle_id" in body:
        body["vehicle_id"] = vehicle
    body["sent_at_ms"] = int(time.time() * 1000)
    route_id, x0, y0, heading, length = _pick(body.get("route"))
    if isinstance(body.get("route"), dict):
        entry, lane, movement = route_id.split("-")
        body["route"] = {"entry": entry, "lane": lane, "movement": movement}
    else:
        body["route"] = route_id
    along = _fraction(body.get("x_m")) * length
    body["x_m"] = x0 + along * math.cos(heading)
    body["y_m"] = y0 + along * math.sin(heading)
    body["heading_rad"] = math.atan2(math.sin(heading), math.cos(heading))
    with _lock:
        _stats["state_cases_adjusted"] += 1


@schemathesis.hook
def after_call(context, case, response):
    if case.operation.path == VEHICLE_PATH and _is_positive(case):
        _count(f"{case.method.upper()} {VEHICLE_PATH}", str(response.status_code))
        vehicle = case.path_parameters.get("id")
        if (case.method.upper() == "GET" and response.status_code == 200
                and not _is_stateful(case)):
            _admin("DELETE", f"/v1/vehicles/{urllib.parse.quote(vehicle, safe='')}")
        _save_stats()
        return
    if case.operation.path != STATE_PATH or case.method.upper() != "POST":
        return
    if not _is_positive(case) or not isinstance(case.body, dict):
        return
    _count("POST " + STATE_PATH, str(response.status_code))
    if response.status_code == 200 and not _is_stateful(case):
        # Out of the table again (404: it expired in between, nothing to clean up).
        _admin("DELETE", f"/v1/vehicles/{case.path_parameters['id']}")
    _save_stats()
