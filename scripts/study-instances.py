#!/usr/bin/env python3
"""The paper's study on 1, 2 and 3 ivnn instances sharing one PostgreSQL schema (issue 11):
wall time of the study, how many runs each instance trained, that every run succeeded
exactly once (attempt 1, one result), and the claim overhead: wall time minus phi0's training time (the runs wait for it) and the
runs' summed training seconds divided by the workers. Here the instances share this machine's cores,
so the wall time does not fall with more instances; the per-job costs printed are what
predict the scaling on separate machines.
Usage:
    python3 scripts/study-instances.py [path/to/ivnn] [postgres-url] [instances,...] [realizations]
Defaults: target/debug/ivnn, IVNN_TEST_DATABASE_URL, 1,2,3, 3 (11 levels x 3 x 2 = 66 runs).
Each configuration gets a fresh schema, dropped after; every instance runs one worker.
"""
import http.client, json, os, shutil, signal, subprocess, sys, tempfile, time, uuid

BIN = sys.argv[1] if len(sys.argv) > 1 else "target/debug/ivnn"
URL = sys.argv[2] if len(sys.argv) > 2 else os.environ.get("IVNN_TEST_DATABASE_URL")
COUNTS = [int(c) for c in (sys.argv[3] if len(sys.argv) > 3 else "1,2,3").split(",")]
REALIZATIONS = int(sys.argv[4]) if len(sys.argv) > 4 else 3


class Instance:
    def __init__(self, schema, name):
        self.dir = tempfile.mkdtemp()
        args = [BIN, "--bind", "127.0.0.1:0", "--data-dir", self.dir, "--workers", "1",
                "--max-queue", "100000", "--database-url", URL, "--database-schema", schema,
                "--instance-name", name]
        self.p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        self.port = int(self.p.stdout.readline().strip().rsplit(":", 1)[1])
        self.c = http.client.HTTPConnection("127.0.0.1", self.port, timeout=300)

    def req(self, method, path, body=None):
        data = None if body is None else json.dumps(body).encode()
        for retry in (False, True):
            try:
                self.c.request(method, path, data, {"content-type": "application/json"})
                r = self.c.getresponse()
                return r.status, json.loads(r.read() or b"null")
            except (http.client.RemoteDisconnected, ConnectionError):
                # An idle keep-alive connection the server closed: open a new one, once.
                if retry:
                    raise
                self.c = http.client.HTTPConnection("127.0.0.1", self.port, timeout=300)

    def close(self):
        self.p.send_signal(signal.SIGTERM)
        self.p.wait()
        shutil.rmtree(self.dir)


def run(n):
    schema = "ivnn_study_" + uuid.uuid4().hex
    # One instance first: it applies the migrations; the others find them applied.
    insts = [Instance(schema, "i0")]
    insts += [Instance(schema, f"i{k}") for k in range(1, n)]
    try:
        st, study = insts[0].req("POST", "/v1/studies", {"realizations": REALIZATIONS})
        assert st == 202, (st, study)
        t0 = time.perf_counter()
        while True:
            _, v = insts[-1].req("GET", "/v1/studies/" + study["id"])
            if v["status"] in ("succeeded", "failed", "cancelled"):
                break
            time.sleep(0.5)
        wall = time.perf_counter() - t0
        assert v["status"] == "succeeded", v["status"]
        by, seconds, attempts = {}, 0.0, set()
        for row in v["rows"]:
            _, job = insts[0].req("GET", "/v1/jobs/" + row["job_id"])
            by[job["instance"]] = by.get(job["instance"], 0) + 1
            attempts.add(job["attempt"])
            seconds += row["seconds"]
        runs = len(v["rows"])
        _, phi0 = insts[0].req("GET", f"/v1/jobs/{v['phi0_job_id']}/result")
        phi0_s = phi0["metrics"]["training_seconds"]
        # phi0 trains alone (every run waits for it); the runs share the n workers.
        overhead = wall - phi0_s - seconds / n
        print(f"{n} instance(s): {runs} runs + phi0 in {wall:.1f} s wall; runs per instance "
              f"{dict(sorted(by.items()))}; attempts {sorted(attempts)}; training "
              f"{seconds / runs:.3f} s per run; wall - training/instances = {overhead:.1f} s "
              f"(claims, polls, judging), {overhead / (runs + 1) * 1000:.0f} ms per job; phi0 {phi0_s:.1f} s",
              flush=True)
    finally:
        for i in insts:
            i.close()
        subprocess.run(["psql", URL, "-qc", f'DROP SCHEMA "{schema}" CASCADE'],
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


if __name__ == "__main__":
    if not URL:
        sys.exit("give a PostgreSQL URL (argument or IVNN_TEST_DATABASE_URL)")
    for n in COUNTS:
        run(n)
