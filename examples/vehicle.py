#!/usr/bin/env python3
"""A vehicle in a few dozen lines: drives one route of a running `rsu serve` on its decisions.

It reads the route from GET /v1/intersection, connects to /v1/ws, reports its state at 10 Hz,
applies the newest valid decision's acceleration, and when decisions stop (none valid at
`valid_until_ms`) follows the expiry rule: before the conflict zone brake to stop before it,
inside it keep the speed and leave. It says bye once it has left the zone, and prints one JSON
line: the decisions it applied and where it ended on its route.

Simple kinematics: the vehicle moves along the route's centre line (no steering dynamics), so
it ignores the decision's steering. Needs Python 3.9+ and the `websockets` package only.

    python3 examples/vehicle.py --url http://127.0.0.1:8080 --id PY1 --route M1-inside-straight
"""
import argparse, asyncio, json, math, sys, time, urllib.request
import websockets

DT_S, BRAKE_MPS2, MARGIN_M, LENGTH_M = 0.1, 6.0, 1.0, 4.5

def point_at(route, s):
    """Position and heading at arc length s (line and arc segments, as /v1/intersection gives)."""
    for seg in route["path"]["segments"]:
        if seg["kind"] == "line":
            length = seg["length_m"]
        else:
            length = abs(seg["sweep_rad"]) * seg["radius_m"]
        if s <= length or seg is route["path"]["segments"][-1]:
            if seg["kind"] == "line":
                h = seg["heading_rad"]
                return seg["start"]["x"] + s * math.cos(h), seg["start"]["y"] + s * math.sin(h), h
            sign = 1.0 if seg["sweep_rad"] >= 0 else -1.0
            a = seg["start_angle_rad"] + sign * s / seg["radius_m"]
            c, r = seg["centre"], seg["radius_m"]
            return c["x"] + r * math.cos(a), c["y"] + r * math.sin(a), a + sign * math.pi / 2
        s -= length

def now_ms():
    return int(time.time() * 1000)

async def drive(args):
    with urllib.request.urlopen(args.url + "/v1/intersection", timeout=5) as r:
        route = next(x for x in json.load(r)["routes"] if x["id"] == args.route)
    entry, exit_ = route["cz_entry_s_m"], route["cz_exit_s_m"]
    headers = {"Authorization": "Bearer " + args.token} if args.token else {}
    ws_url = args.url.replace("http", "ws", 1) + "/v1/ws"
    s, v, a, seq, latest = args.start_s, args.speed, 0.0, 0, None
    applied, seen, expiry_steps = 0, set(), 0
    async with websockets.connect(ws_url, additional_headers=headers) as ws:
        async def receive():
            nonlocal latest
            async for text in ws:
                m = json.loads(text)
                if m.get("type") == "decision":
                    latest = m
                elif m.get("type") == "error":
                    print("server error:", m, file=sys.stderr)
        reader = asyncio.create_task(receive())
        deadline = time.monotonic() + args.timeout_s
        while s < exit_ + LENGTH_M and time.monotonic() < deadline:
            if latest is not None and latest["valid_until_ms"] >= now_ms():
                a = latest["accel_mps2"]
                applied += 1
                seen.add(latest["seq"])
            elif s < entry:  # expiry rule, before the zone: stop before it
                expiry_steps += 1
                room = max(entry - MARGIN_M - s, 0.1)
                a = -min(BRAKE_MPS2, v * v / (2 * room))
            else:  # expiry rule, inside the zone: keep the speed and leave
                expiry_steps += 1
                a = 0.0
            v_new = max(0.0, v + a * DT_S)
            s += (v + v_new) / 2 * DT_S
            v = v_new
            x, y, h = point_at(route, s)
            seq += 1
            await ws.send(json.dumps({
                "type": "state", "vehicle_id": args.id, "seq": seq, "sent_at_ms": now_ms(),
                "x_m": x, "y_m": y, "heading_rad": h, "speed_mps": v, "accel_mps2": a,
                "steer_rad": 0.0, "route": args.route}))
            await asyncio.sleep(DT_S)
        if s >= exit_:
            await ws.send(json.dumps({"type": "bye"}))
        reader.cancel()
    passed = s >= exit_
    print(json.dumps({"vehicle_id": args.id, "route": args.route, "decisions_applied": applied,
                      "distinct_decisions": len(seen), "expiry_steps": expiry_steps,
                      "reports_sent": seq, "route_s_m": s, "cz_entry_s_m": entry,
                      "cz_exit_s_m": exit_, "passed_zone": passed}))
    return 0 if passed else 1

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url", default="http://127.0.0.1:8080")
    p.add_argument("--id", default="PY1")
    p.add_argument("--route", default="M1-inside-straight")
    p.add_argument("--token", default="")
    p.add_argument("--start-s", type=float, default=15.0, help="start position on the route (m)")
    p.add_argument("--speed", type=float, default=6.0, help="initial speed (m/s)")
    p.add_argument("--timeout-s", type=float, default=60.0)
    sys.exit(asyncio.run(drive(p.parse_args())))
