#!/usr/bin/env python3
"""Slow-client attack on a fresh server: N connections that trickle request headers one
line per second and never finish them (slowloris), plus N that send the start of a body and then one byte a second (half of them with an
Idempotency-Key),
while a well-behaved client polls /healthz. Prints how long the slow connections were kept
and the well-behaved client's latency percentiles. Usage:
    python3 scripts/slowloris.py [path/to/ivnn] [N] [header_read_timeout_s] [request_timeout_s]
"""
import http.client, os, selectors, signal, socket, statistics, subprocess, sys, tempfile, time, shutil

BIN = sys.argv[1] if len(sys.argv) > 1 else "target/release/ivnn"
N = int(sys.argv[2]) if len(sys.argv) > 2 else 400
HRT = sys.argv[3] if len(sys.argv) > 3 else "5"
RT = sys.argv[4] if len(sys.argv) > 4 else "5"
D = tempfile.mkdtemp(prefix="ivnn-slowloris-")
p = subprocess.Popen([BIN, "--bind", "127.0.0.1:0", "--data-dir", D, "--workers", "1",
                      "--header-read-timeout", HRT, "--request-timeout", RT],
                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
port = int(p.stdout.readline().strip().rsplit(":", 1)[1])

sel = selectors.DefaultSelector()
opened = {}
t0 = time.time()
for i in range(2 * N):
    s = socket.create_connection(("127.0.0.1", port))
    s.setblocking(False)
    kind = "header" if i < N else "body"
    if kind == "header":
        s.send(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")
    else:
        # Half of them under an Idempotency-Key (its layer reads the body too).
        key = f"Idempotency-Key: slow-{i}\r\n".encode() if i % 2 else b""
        s.send(b"POST /v1/simulations HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
               + key + b"Content-Length: 1000\r\n\r\n{\"seed\": ")
    sel.register(s, selectors.EVENT_READ, (kind, time.time()))
    opened[s] = kind

kept = {"header": [], "body": []}
answers = {"header": {}, "body": {}}
lat = []
last_trickle = time.time()
deadline = time.time() + 4 * max(float(HRT), float(RT)) + 10
while opened and time.time() < deadline:
    for key, _ in sel.select(timeout=0.05):
        s = key.fileobj
        kind, since = key.data
        try:
            data = s.recv(4096)
        except (ConnectionResetError, BlockingIOError):
            data = b""
        if data:
            status = data.split(b"\r\n", 1)[0].decode(errors="replace")
            answers[kind][status] = answers[kind].get(status, 0) + 1
            continue  # the close follows
        kept[kind].append(time.time() - since)
        sel.unregister(s); s.close(); del opened[s]
    if time.time() - last_trickle >= 1.0:
        last_trickle = time.time()
        for s, kind in list(opened.items()):
            try:
                s.send(b"X-Slow: 1\r\n" if kind == "header" else b"1")
            except OSError:
                pass
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    a = time.time(); c.request("GET", "/healthz"); r = c.getresponse(); r.read(); c.close()
    assert r.status == 200
    lat.append(time.time() - a)

def q(xs, f):
    xs = sorted(xs); return xs[min(len(xs) - 1, int(f * len(xs)))] if xs else float("nan")

for kind in ("header", "body"):
    print(f"{kind}-trickling connections: {N}; closed by the server {len(kept[kind])}; "
          f"kept median {q(kept[kind], .5):.2f} s, max {max(kept[kind] or [float('nan')]):.2f} s; "
          f"answers {answers[kind]}")
print(f"still open at the end: {len(opened)}")
print(f"well-behaved /healthz during the attack: {len(lat)} requests, all 200, "
      f"median {1e3 * statistics.median(lat):.2f} ms, p99 {1e3 * q(lat, .99):.2f} ms, "
      f"max {1e3 * max(lat):.2f} ms")
p.send_signal(signal.SIGTERM); p.wait(); print("sigterm exit", p.returncode)
shutil.rmtree(D, ignore_errors=True)
