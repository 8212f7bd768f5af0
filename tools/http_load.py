# Eight HTTP vehicles (paper Case 3 start states, re-reported in place) long-polling their
# next decision for DURATION seconds against a running `rsu serve`; prints latency percentiles.
import http.client, json, threading, time, sys, math
HOST, PORT = sys.argv[1], int(sys.argv[2]); DURATION = float(sys.argv[3])
H = {"M1": 0.0, "M2": math.pi/2, "M3": math.pi, "M4": -math.pi/2}
CASE3 = [("V1","M1-inside-left",-10,-2,5.5,-0.2),("V2","M1-outside-straight",-15,-6,5.5,0.8),
 ("V3","M2-inside-left",2,-10,5,0),("V4","M2-outside-right",6,-15,5,0.3),
 ("V5","M3-inside-left",10,2,4.5,0.2),("V6","M3-outside-straight",15,6,4.5,0.5),
 ("V7","M4-inside-left",-2,10,4,0),("V8","M4-outside-right",-6,15,4,0.2)]
lat, t2d, errors = [], [], [0]
lock = threading.Lock()
def run(v):
    vid, route, x, y, s, k = v
    c = http.client.HTTPConnection(HOST, PORT, timeout=5)
    seq, end = 0, time.time() + DURATION
    while time.time() < end:
        seq += 1
        sent = time.time() * 1000
        body = json.dumps({"seq": seq, "sent_at_ms": int(sent), "x_m": x, "y_m": y,
            "heading_rad": H[route[:2]], "speed_mps": s, "accel_mps2": 0, "steer_rad": 0,
            "route": route, "kappa": k})
        c.request("POST", f"/v1/vehicles/{vid}/state?wait=next", body, {"content-type": "application/json"})
        r = c.getresponse(); data = r.read(); got = time.time() * 1000
        if r.status != 200:
            with lock: errors[0] += 1
            continue
        d = json.loads(data)["decision"]
        with lock:
            lat.append(got - sent); t2d.append(got - d["issued_at_ms"])
ts = [threading.Thread(target=run, args=(v,)) for v in CASE3]
[t.start() for t in ts]; [t.join() for t in ts]
def q(a, p): a = sorted(a); return a[min(len(a)-1, int(math.ceil(p*len(a)))-1)]
for name, a in (("latency_ms (report sent -> first decision from it)", lat), ("tick_to_delivery_ms (issued_at -> received)", t2d)):
    print(f"{name}: n={len(a)} p50={q(a,.5):.1f} p90={q(a,.9):.1f} p99={q(a,.99):.1f} max={max(a):.1f}")
print("errors", errors[0])
