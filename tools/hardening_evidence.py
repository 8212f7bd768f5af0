#!/usr/bin/env python3
"""The request sequences of the hardening review (issue 11, findings 1-6), replayed against a
running `rsu serve`, printing what the daemon answered: run against a build from before the
fixes and against the current one, this is the evidence table of docs/HARDENING.md.

Usage: tools/hardening_evidence.py HOST:PORT VEHICLE_TOKEN ADMIN_TOKEN [CHECK ...]
The daemon must run with exactly these `[server]` keys changed from the default (both old and
new builds know them): `vehicle_tokens = [VEHICLE_TOKEN]`, `admin_token = ADMIN_TOKEN`, and
the recorder off. CHECK names (default: all, in this order) are the function names below
without `check_`. Python standard library only; loopback only (127.0.0.1, and 127.0.0.2 as a
second peer address); every socket has a timeout and every loop a bound. Prints one line per
observation: `finding | what | answer`.
"""

import base64
import http.client
import json
import math
import os
import socket
import struct
import sys
import time

HOST, PORT = sys.argv[1].rsplit(":", 1)
PORT = int(PORT)
TOKEN, ADMIN = sys.argv[2], sys.argv[3]
ONLY = sys.argv[4:]


def now_ms():
    return int(time.time() * 1000)


def say(finding, what, answer):
    print(f"{finding} | {what} | {answer}", flush=True)


def request(method, path, body=None, token=TOKEN, source=None, headers=None, timeout=5):
    """(status, parsed JSON or text); status 0 and the error text if no answer came."""
    c = http.client.HTTPConnection(
        HOST, PORT, timeout=timeout, source_address=(source, 0) if source else None
    )
    h = dict(headers or {})
    if token:
        h["Authorization"] = f"Bearer {token}"
    data = None
    if body is not None:
        data = body if isinstance(body, (bytes, str)) else json.dumps(body)
        h["Content-Type"] = "application/json"
    try:
        c.request(method, path, body=data, headers=h)
        r = c.getresponse()
        text = r.read().decode(errors="replace")
        try:
            return r.status, json.loads(text)
        except ValueError:
            return r.status, text
    except (OSError, http.client.HTTPException) as e:
        return 0, f"{type(e).__name__}: {e}"
    finally:
        c.close()


def code(answer):
    status, body = answer
    if isinstance(body, dict):
        if "code" in body:
            return f"{status} {body['code']}"
        if "implausible" in body:
            return f"{status} implausible={str(body['implausible']).lower()}"
    return f"{status}"


ROUTES = {}


def routes():
    if not ROUTES:
        _, geo = request("GET", "/v1/intersection")
        for r in geo["routes"]:
            seg = r["path"]["segments"][0]
            ROUTES[r["id"]] = (seg["start"]["x"], seg["start"]["y"], seg["heading_rad"],
                               seg["length_m"])
    return ROUTES


def on_approach(route, back_m):
    """A point `back_m` before the route's start along its approach (negative: after it)."""
    x0, y0, h, _ = routes()[route]
    return x0 - back_m * math.cos(h), y0 - back_m * math.sin(h), h


def report(seq, x, y, heading, speed, route, **extra):
    r = {"seq": seq, "sent_at_ms": now_ms(), "x_m": x, "y_m": y, "heading_rad": heading,
         "speed_mps": speed, "accel_mps2": 0.0, "steer_rad": 0.0, "route": route}
    r.update(extra)
    return r


def post(vid, body, wait=False, source=None, timeout=5):
    q = "?wait=next" if wait else ""
    return request("POST", f"/v1/vehicles/{vid}/state{q}", body, source=source, timeout=timeout)


def forget(*ids):
    for vid in ids:
        request("DELETE", f"/v1/vehicles/{vid}", token=ADMIN)


def forget_all():
    _, vs = request("GET", "/v1/vehicles", token=ADMIN)
    for v in vs.get("vehicles", []) if isinstance(vs, dict) else []:
        forget(v["vehicle_id"])


# --- A minimal WebSocket client over a raw socket (so frames can be malformed on purpose).

def ws_open(path="/v1/ws", token=TOKEN, rcvbuf=None):
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if rcvbuf:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.settimeout(5)
    s.connect((HOST, PORT))
    key = base64.b64encode(os.urandom(16)).decode()
    auth = f"Authorization: Bearer {token}\r\n" if token else ""
    s.sendall(f"GET {path} HTTP/1.1\r\nHost: {HOST}:{PORT}\r\nUpgrade: websocket\r\n"
              f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
              f"Sec-WebSocket-Version: 13\r\n{auth}\r\n".encode())
    buf = b""
    while b"\r\n\r\n" not in buf:
        chunk = s.recv(4096)
        if not chunk:
            raise OSError("closed during the handshake")
        buf += chunk
    head, rest = buf.split(b"\r\n\r\n", 1)
    if not head.startswith(b"HTTP/1.1 101"):
        raise OSError(head.split(b"\r\n")[0].decode())
    return [s, rest]


def ws_frame(opcode, payload, mask=True, rsv=0):
    b0 = 0x80 | (rsv << 4) | opcode
    n = len(payload)
    if n < 126:
        head = struct.pack("!BB", b0, (0x80 if mask else 0) | n)
    else:
        head = struct.pack("!BBH", b0, (0x80 if mask else 0) | 126, n)
    if not mask:
        return head + payload
    m = os.urandom(4)
    return head + m + bytes(c ^ m[i % 4] for i, c in enumerate(payload))


def ws_send_text(ws, text):
    ws[0].sendall(ws_frame(0x1, text.encode()))


def ws_read(ws, timeout):
    """The next frame (opcode, payload); ('eof', b'') at the end of the stream; None on timeout."""
    s = ws[0]
    deadline = time.time() + timeout

    def need(n):
        while len(ws[1]) < n:
            left = deadline - time.time()
            if left <= 0:
                return False
            s.settimeout(left)
            try:
                chunk = s.recv(65536)
            except socket.timeout:
                return False
            except OSError:
                chunk = b""
            if not chunk:
                raise EOFError
            ws[1] += chunk
        return True

    try:
        if not need(2):
            return None
        b0, b1 = ws[1][0], ws[1][1]
        n, off = b1 & 0x7F, 2
        if n == 126:
            if not need(4):
                return None
            n, off = struct.unpack("!H", ws[1][2:4])[0], 4
        elif n == 127:
            if not need(10):
                return None
            n, off = struct.unpack("!Q", ws[1][2:10])[0], 10
        if not need(off + n):
            return None
        payload = ws[1][off:off + n]
        ws[1] = ws[1][off + n:]
        return b0 & 0x0F, payload
    except EOFError:
        return "eof", b""


def ws_next_text(ws, timeout=3):
    end = time.time() + timeout
    while time.time() < end:
        f = ws_read(ws, end - time.time())
        if f is None or f[0] == "eof" or f[0] == 0x8:
            return None
        if f[0] == 0x1:
            return json.loads(f[1])
    return None


def ws_close_code(ws, timeout=5):
    """How the server ended the socket: 'close <code>', 'closed without a close frame', or
    'still open'."""
    end = time.time() + timeout
    while time.time() < end:
        f = ws_read(ws, end - time.time())
        if f is None:
            break
        if f[0] == "eof":
            return "closed without a close frame"
        if f[0] == 0x8:
            c = struct.unpack("!H", f[1][:2])[0] if len(f[1]) >= 2 else None
            return f"close {c}"
    return f"still open after {timeout} s"


# --- The findings.

def check_ws_without_upgrade():
    """5: GET /v1/ws without Upgrade and without a token."""
    say("5", "GET /v1/ws, no Upgrade, no token", code(request("GET", "/v1/ws", token=None)))


def check_big_header():
    """5: a single 100 KiB header."""
    answer = request("GET", "/healthz", headers={"X-Big": "a" * (100 * 1024)})
    say("5", "GET /healthz with a 100 KiB header", code(answer))


def check_integer_as_float():
    """5: seq written as 2.0."""
    x, y, h = on_approach("M1-inside-left", 20)
    body = report(2, x, y, h, 5.0, "M1-inside-left")
    body["seq"] = 2.0
    say("5", "report with seq 2.0", code(post("F1", body)))
    forget("F1")


def check_duplicate_keys():
    """5: duplicate JSON keys, over HTTP and over WebSocket."""
    x, y, h = on_approach("M1-inside-left", 20)
    text = (f'{{"seq":8,"seq":9,"sent_at_ms":{now_ms()},"x_m":{x},"y_m":{y},'
            f'"heading_rad":{h},"speed_mps":5,"accel_mps2":0,"steer_rad":0,'
            f'"route":"M1-inside-left"}}')
    status, body = post("D1", text)
    seq = body.get("report_seq") if isinstance(body, dict) else None
    say("5", 'HTTP report with "seq":8,"seq":9', f"{code((status, body))}"
        + (f" report_seq={seq}" if seq is not None else ""))
    forget("D1")
    ws = ws_open()
    ws_next_text(ws)  # welcome
    text = (f'{{"type":"bye","type":"state","vehicle_id":"D2","seq":1,"sent_at_ms":{now_ms()},'
            f'"x_m":{x},"y_m":{y},"heading_rad":{h},"speed_mps":5,"accel_mps2":0,'
            f'"steer_rad":0,"route":"M1-inside-left"}}')
    ws_send_text(ws, text)
    msg = ws_next_text(ws, 2)
    known = request("GET", "/v1/vehicles/D2")[0]
    what = msg.get("code", msg.get("type")) if msg else "nothing"
    say("5", 'WS {"type":"bye","type":"state",...}',
        f"first answer {what}; GET /v1/vehicles/D2 {known}")
    ws[0].close()
    forget("D2")


def check_ws_frames():
    """5: invalid UTF-8, an unmasked frame, a reserved opcode."""
    for what, frame in [
        ("text frame that is not UTF-8", ws_frame(0x1, b"\xff\xfe\x41")),
        ("unmasked text frame", ws_frame(0x1, b"hi", mask=False)),
        ("reserved opcode 0x3", ws_frame(0x3, b"")),
    ]:
        ws = ws_open()
        ws_next_text(ws)
        ws[0].sendall(frame)
        say("5", f"WS {what}", ws_close_code(ws))
        ws[0].close()


def check_map_matching():
    """2: reports not on their route, impossible motion, overlaps, clocks going back."""
    r1 = "M1-inside-left"
    x, y, h = on_approach(r1, 20)
    cases = [
        ("at (3000, 3000)", report(1, 3000.0, 3000.0, 0.0, 5.0, r1)),
        ("30 m beside its lane", report(1, x, y - 30.0, h, 5.0, r1)),
        ("on the opposite approach", report(1, -x, -y, h + math.pi, 5.0, r1)),
        ("heading 90 deg off its lane", report(1, x, y, h + math.pi / 2, 5.0, r1)),
    ]
    for k, (what, body) in enumerate(cases):
        say("2", f"report {what} declaring {r1}", code(post(f"MM{k}", body)))
    forget(*[f"MM{k}" for k in range(len(cases))])
    # A mid-approach change to another arm's route.
    say("2", "first report on M1-inside-left", code(post("RC", report(1, x, y, h, 5.0, r1))))
    x2, y2, h2 = on_approach("M2-inside-left", 20)
    say("2", "then M2-inside-left (another arm) mid-approach",
        code(post("RC", report(2, x2, y2, h2, 5.0, "M2-inside-left"))))
    forget("RC")
    # 0 -> 70 m/s in 0.1 s.
    post("SJ", report(1, x, y, h, 0.0, r1))
    time.sleep(0.1)
    say("2", "speed 0 then 70 m/s 0.1 s later", code(post("SJ", report(2, x, y, h, 70.0, r1))))
    forget("SJ")
    # Two vehicles at the identical position.
    xo, yo, ho = on_approach("M1-outside-straight", 15)
    post("OV1", report(1, xo, yo, ho, 3.0, "M1-outside-straight"))
    say("2", "a second vehicle at the identical position",
        code(post("OV2", report(1, xo, yo, ho, 3.0, "M1-outside-straight"))))
    forget("OV1", "OV2")
    # sent_at_ms back by 500 ms while seq rises.
    post("TB", report(1, x, y, h, 5.0, r1))
    body = report(2, x + 0.5, y, h, 5.0, r1)
    body["sent_at_ms"] = now_ms() - 500
    say("2", "sent_at_ms 500 ms back with seq rising", code(post("TB", body)))
    forget("TB")


def check_seq_lockout():
    """3: seq = 2^64 - 1, then a lower seq, then a new session."""
    r1 = "M1-inside-left"
    x, y, h = on_approach(r1, 25)
    say("3", "report with seq 18446744073709551615",
        code(post("SQ", report(18446744073709551615, x, y, h, 5.0, r1))))
    say("3", "then seq 5", code(post("SQ", report(5, x + 0.5, y, h, 5.0, r1))))
    say("3", "then seq 5 with session 2",
        code(post("SQ", report(5, x + 0.5, y, h, 5.0, r1, session=2))))
    forget("SQ")


def status():
    return request("GET", "/v1/status")[1]


def check_isolation():
    """1: a report in the published ranges that dead reckoning carries out of the engine's
    bounds, at 10 Hz for 4 s, beside a normal vehicle that long-polls its decisions."""
    forget_all()
    r1 = "M1-inside-left"
    x, y, h = on_approach(r1, 30)
    far = report(1, -9999.9, -2.0, math.pi, 20.0, r1)
    say("1", "report x -9999.9, heading pi, speed 20", code(post("FAR", far)))
    forget("FAR")
    before = status()
    ready_codes = set()
    good = {"decisions": 0, "timeouts": 0, "other": 0}
    gx, gy, gh = on_approach("M3-outside-straight", 30)
    end = time.time() + 4.0
    seq = 0
    spin_answers = set()
    while time.time() < end:
        seq += 1
        spin = report(seq, x, y, 99.99, 10.0, r1)
        spin["steer_rad"] = 1.2
        spin_answers.add(code(post("SPIN", spin)))
        st, body = post("GOOD", report(seq, gx + 0.3 * seq, gy, gh, 3.0, "M3-outside-straight"),
                        wait=True, timeout=5)
        if st == 200 and isinstance(body, dict) and body.get("decision"):
            good["decisions"] += 1
        elif st == 504:
            good["timeouts"] += 1
        else:
            good["other"] += 1
        ready_codes.add(request("GET", "/readyz")[0])
        time.sleep(0.05)
    after = status()
    say("1", "spinning vehicle (heading 99.99, steer 1.2, speed 10) at 10 Hz for 4 s",
        f"its reports: {sorted(spin_answers)}")
    say("1", "ticks_run / tick_errors during those 4 s",
        f"+{after['ticks_run'] - before['ticks_run']} / "
        f"+{after['tick_errors'] - before['tick_errors']}"
        + (f"; isolated_vehicles +{after['isolated_vehicles'] - before['isolated_vehicles']}"
           if "isolated_vehicles" in after else ""))
    say("1", f"normal vehicle, {seq} long-polled reports",
        f"{good['decisions']} decisions, {good['timeouts']} x 504, {good['other']} other")
    say("1", "/readyz during the 4 s", f"{sorted(ready_codes)}")
    forget("SPIN", "GOOD")


def check_slowloris():
    """4: one header byte every 0.5 s, never finishing the header (at most 20 s)."""
    s = socket.create_connection((HOST, PORT), timeout=5)
    s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")
    start = time.time()
    closed = None
    while time.time() - start < 20:
        try:
            s.sendall(b"X")
            s.settimeout(0.5)
            if s.recv(64) == b"":
                closed = time.time() - start
                break
        except socket.timeout:
            continue
        except OSError:
            closed = time.time() - start
            break
    s.close()
    say("4", "slowloris socket (a header byte every 0.5 s)",
        f"closed by the server after {closed:.1f} s" if closed else "still open after 20 s")


def check_idle_connections():
    """4: 1,100 idle TCP connections held, then /healthz."""
    held = []
    refused = 0
    for _ in range(1100):
        try:
            held.append(socket.create_connection((HOST, PORT), timeout=2))
        except OSError:
            refused += 1
    time.sleep(0.5)
    start = time.time()
    st, _ = request("GET", "/healthz", token=None, timeout=3)
    took = time.time() - start
    say("4", f"/healthz while {len(held)} idle connections are held ({refused} not opened)",
        f"{st or 'no answer'} after {took:.1f} s")
    for s in held:
        s.close()
    time.sleep(1.0)


def check_stuck_monitors():
    """4: 16 monitors (server.max_monitors) that never read (4 KiB receive buffers) beside
    standing vehicles reporting for 20 s; then a 17th monitor, and how the stuck ones ended."""
    forget_all()
    names = sorted(routes())

    def feed(seq):
        for k, route in enumerate(names):
            x, y, h = on_approach(route, 10 + 8 * (k % 3))
            post(f"SM{k}", report(seq, x, y, h, 0.0, route))

    feed(1)
    stuck = [ws_open("/v1/ws/monitor", rcvbuf=4096) for _ in range(16)]
    start = time.time()
    seq = 1
    while time.time() - start < 20:
        seq += 1
        feed(seq)
        time.sleep(0.5)
    try:
        extra = ws_open("/v1/ws/monitor")
        extra[0].close()
        seventeenth = "101 (a monitor slot was free)"
    except OSError as e:
        seventeenth = str(e)
    # Read one stuck monitor: a dropped one ends after its buffered frames; a held one streams.
    ws = stuck[0]
    ws[0].setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    end = time.time() + 5
    frames, ending, lagged = 0, "still streaming after 5 s of reading", False
    while time.time() < end:
        f = ws_read(ws, end - time.time())
        if f is None:
            ending = "no frame within the read window"
            break
        if f[0] == "eof":
            ending = "closed without a close frame"
            break
        if f[0] == 0x8:
            c = struct.unpack("!H", f[1][:2])[0] if len(f[1]) >= 2 else None
            ending = f"close {c} ({f[1][2:].decode(errors='replace')})"
            break
        if f[0] == 0x1:
            frames += 1
            lagged = lagged or b'"lagged"' in f[1][:40]
    for w in stuck:
        w[0].close()
    _, metrics = request("GET", "/metrics", token=None)
    closed = [ln for ln in str(metrics).splitlines() if ln.startswith("rsu_ws_closed_total")]
    say("4", "17th monitor after 16 that did not read for 20 s", seventeenth)
    say("4", "one of the 16, read afterwards",
        f"{frames} frames{' incl. lagged' if lagged else ''}, then {ending}; "
        f"{'; '.join(closed) or 'no rsu_ws_closed_total'}")
    forget(*[f"SM{k}" for k in range(len(names))])


def check_table_exhaustion():
    """3: 256 standing reports from one peer as fast as it can, then a vehicle from another
    peer address; then whether the standing ones outlive drop_after_ms as ghosts."""
    forget_all()
    answers = {}
    names = sorted(routes())
    # Routes that share an approach lane start at one point: 4 m apart on it, 8 m per round.
    starts, lane_slot = {}, {}
    for r in names:
        sharing = starts.setdefault(routes()[r][:2], [])
        lane_slot[r] = len(sharing)
        sharing.append(r)
    for k in range(256):
        route = names[k % len(names)]
        x, y, h = on_approach(route, 20 + 8 * (k // len(names)) * 2 + 4 * lane_slot[route])
        c = code(post(f"T{k}", report(1, x, y, h, 0.0, route)))
        answers[c] = answers.get(c, 0) + 1
    _, vs = request("GET", "/v1/vehicles")
    n = len(vs["vehicles"])
    say("3", "256 standing reports from 127.0.0.1 (distinct ids)",
        f"{answers}; table holds {n}")
    x, y, h = on_approach("M2-outside-straight", 5)
    say("3", "then a vehicle from 127.0.0.2",
        code(post("OTHER", report(1, x, y, h, 0.0, "M2-outside-straight"),
                  source="127.0.0.2")))
    forget("OTHER")
    time.sleep(16)
    _, vs = request("GET", "/v1/vehicles")
    ghosts = sum(1 for v in vs["vehicles"] if v.get("ghost"))
    say("3", "16 s later (drop_after_ms 3 s), silent since",
        f"table holds {len(vs['vehicles'])} ({ghosts} ghosts)")
    forget_all()


def check_fleet_token():
    """6: one fleet token reports for two vehicles."""
    x, y, h = on_approach("M1-inside-left", 20)
    a = code(post("FT1", report(1, x, y, h, 5.0, "M1-inside-left")))
    x, y, h = on_approach("M2-inside-left", 20)
    b = code(post("FT2", report(1, x, y, h, 5.0, "M2-inside-left")))
    say("6", "the fleet token reports for FT1 and for FT2", f"{a}, {b}")
    forget("FT1", "FT2")


CHECKS = [
    check_ws_without_upgrade, check_big_header, check_integer_as_float, check_duplicate_keys,
    check_ws_frames, check_map_matching, check_seq_lockout, check_isolation, check_slowloris,
    check_stuck_monitors, check_table_exhaustion, check_idle_connections, check_fleet_token,
]

if __name__ == "__main__":
    for check in CHECKS:
        name = check.__name__[len("check_"):]
        if ONLY and name not in ONLY:
            continue
        try:
            check()
        except Exception as e:  # one check's failure must not hide the others' answers
            say("?", name, f"check failed: {type(e).__name__}: {e}")
