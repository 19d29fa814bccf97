#!/usr/bin/env python3
"""Status-poll latency over HTTP on SQLite and on PostgreSQL: 1000 keep-alive
GET /v1/jobs/{id} while an IV job trains on the one worker; p50 and p99, medians of REPEATS
runs. (Claims/s and 1e6-sample datasets at the store: `cargo bench --bench store`.)
Wall-clock times on whatever else the machine runs (say so when quoting them).
Usage:
    python3 scripts/store-poll-latency.py [path/to/ivnn] [postgres-url] [repeats]
The URL defaults to IVNN_TEST_DATABASE_URL; each run gets a fresh schema, dropped after.
"""
import http.client, json, os, random, shutil, signal, statistics, subprocess, sys, tempfile, time, uuid

BIN = sys.argv[1] if len(sys.argv) > 1 else "target/release/ivnn"
URL = sys.argv[2] if len(sys.argv) > 2 else os.environ.get("IVNN_TEST_DATABASE_URL")
REPEATS = int(sys.argv[3]) if len(sys.argv) > 3 else 3


class Server:
    def __init__(self, backend, workers=2):
        self.dir = tempfile.mkdtemp()
        self.schema = None
        args = [BIN, "--bind", "127.0.0.1:0", "--data-dir", self.dir, "--workers", str(workers),
                "--max-body-bytes", str(256 << 20), "--max-queue", "100000"]
        if backend == "postgres":
            self.schema = "ivnn_bench_" + uuid.uuid4().hex
            args += ["--database-url", URL, "--database-schema", self.schema]
        self.p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        port = int(self.p.stdout.readline().strip().rsplit(":", 1)[1])
        self.c = http.client.HTTPConnection("127.0.0.1", port, timeout=300)

    def req(self, method, path, body=None, raw=False):
        data = body if isinstance(body, (bytes, type(None))) else json.dumps(body).encode()
        self.c.request(method, path, data, {"content-type": "application/json"})
        r = self.c.getresponse()
        out = r.read()
        return r.status, (out if raw else json.loads(out or b"null"))

    def close(self):
        self.p.send_signal(signal.SIGTERM)
        self.p.wait()
        shutil.rmtree(self.dir)
        if self.schema:
            subprocess.run(["psql", URL, "-qc", f'DROP SCHEMA "{self.schema}" CASCADE'],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def polls(backend, n=1000):
    s = Server(backend, workers=1)
    _, ds = s.req("POST", "/v1/simulations", {})
    _, j = s.req("POST", "/v1/jobs", {"dataset_id": ds["id"], "criterion": "iv",
                                       "optimizer": {"max_iterations": 100000, "ftol": 0, "xtol": 0, "gtol": 0}})
    time.sleep(1)
    lat = []
    for _ in range(n):
        a = time.perf_counter()
        st, _ = s.req("GET", "/v1/jobs/" + j["id"])
        lat.append(time.perf_counter() - a)
        assert st == 200
    s.req("DELETE", "/v1/jobs/" + j["id"])
    s.close()
    lat.sort()
    return 1e3 * statistics.median(lat), 1e3 * lat[int(0.99 * len(lat))]


def main():
    backends = ["sqlite"] + (["postgres"] if URL else [])
    if not URL:
        print("no PostgreSQL URL (argument or IVNN_TEST_DATABASE_URL): SQLite only")
    for b in backends:
        p = [polls(b) for _ in range(REPEATS)]
        print(f"{b:8s} status poll while an IV job trains: p50 {statistics.median(x[0] for x in p):6.2f} ms"
              f" p99 {statistics.median(x[1] for x in p):6.2f} ms (medians of {REPEATS} runs of 1000 polls)")


main()
