#!/usr/bin/env python3
"""How soon an idle instance starts a job queued through another (PostgreSQL store): two
instances with one worker each share a schema; one worker is kept busy by an endless job, then
short jobs are submitted to that busy instance one at a time, so the other instance's worker is
the only one that can start them. Prints the median and maximum of started_at - created_at over the jobs (the
store's millisecond timestamps). Without the queue's NOTIFY, b would start each at its
worker's next one-second poll; as each job is queued about 130 ms after the idle worker's last claim (status
polls every 20 ms, a 100 ms pause, the request), that poll comes about 870 ms later each time.
Usage:
    python3 scripts/handoff-latency.py [path/to/ivnn] [postgres-url] [jobs]
Defaults: target/debug/ivnn, IVNN_TEST_DATABASE_URL, 20.
"""
import datetime, importlib.util, os, statistics, subprocess, sys, time, uuid

HERE = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location("study_instances", os.path.join(HERE, "study-instances.py"))
si = importlib.util.module_from_spec(spec)
spec.loader.exec_module(si)  # reads the same two arguments: binary and URL
JOBS = int(sys.argv[3]) if len(sys.argv) > 3 else 20


def ms(stamp):
    return datetime.datetime.fromisoformat(stamp.replace("Z", "+00:00")).timestamp() * 1000


def wait(inst, job_id, done):
    while True:
        _, v = inst.req("GET", "/v1/jobs/" + job_id)
        if done(v):
            return v
        time.sleep(0.02)


def main():
    if not si.URL:
        sys.exit("give a PostgreSQL URL (argument or IVNN_TEST_DATABASE_URL)")
    schema = "ivnn_handoff_" + uuid.uuid4().hex
    a = si.Instance(schema, "a")
    b = si.Instance(schema, "b")
    try:
        sim = {"seed": 1, "reference": {"segments": [{"dwell": 0.05}, {"move": 0.01}, {"dwell": 0.05}]}}
        st, ds = a.req("POST", "/v1/simulations", sim)
        assert st == 201, (st, ds)
        endless = {"dataset_id": ds["id"], "criterion": "ls",
                   "optimizer": {"max_iterations": 100000, "ftol": 0, "xtol": 0, "gtol": 0}}
        st, busy = a.req("POST", "/v1/jobs", endless)
        assert st == 202, (st, busy)
        # Either instance may take it (both are woken): jobs go to that one, the other starts them.
        v = wait(a, busy["id"], lambda v: v["status"] == "running")
        (via, idle) = (a, "b") if v["instance"] == "a" else (b, "a")
        short = {"dataset_id": ds["id"], "criterion": "ls", "optimizer": {"max_iterations": 2},
                 "model": {"lags": 2, "hidden": [3]}, "init": {"kind": "random", "seed": 1}}
        delays = []
        for _ in range(JOBS):
            st, job = via.req("POST", "/v1/jobs", short)
            assert st == 202, (st, job)
            v = wait(via, job["id"], lambda v: v["status"] in ("succeeded", "failed", "cancelled"))
            assert v["status"] == "succeeded" and v["instance"] == idle, v
            delays.append(ms(v["started_at"]) - ms(v["created_at"]))
            time.sleep(0.1)  # the idle worker waiting again
        a.req("DELETE", "/v1/jobs/" + busy["id"])
        print(f"{JOBS} jobs queued on the busy instance, started by the other: started_at - created_at median "
              f"{statistics.median(delays):.0f} ms, max {max(delays):.0f} ms", flush=True)
    finally:
        for i in (a, b):
            i.close()
        subprocess.run(["psql", si.URL, "-qc", f'DROP SCHEMA "{schema}" CASCADE'],
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


if __name__ == "__main__":
    main()
