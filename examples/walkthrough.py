#!/usr/bin/env python3
"""The README walkthrough end to end against a running ivnn server, standard library only.

    python3 examples/walkthrough.py [--url http://127.0.0.1:8080] [--out DIR] [--quick]

With IVNN_API_TOKEN set it sends `Authorization: Bearer <token>`. It simulates a noiseless
and a noisy experiment, fits phi0 by LS on the noiseless one, trains IV from phi0 on the
noisy one and `auto` (physics-guided) from scratch, prints their metrics, evaluates the
feedforward on a reference, and saves into DIR the model documents, the job figures (SVG)
and the exported feedforward (model.c, model.py). It then checks the exported Python
module against the service: both must give the same F(r) to 1e-12 relative.
`--quick` uses a short experiment and few iterations (seconds instead of minutes).
"""

import argparse
import importlib.util
import json
import math
import os
import sys
import time
import urllib.error
import urllib.request


class Client:
    """A tiny JSON-over-HTTP client for the ivnn API."""

    def __init__(self, base, token=None):
        self.base = base.rstrip("/")
        self.token = token

    def request(self, method, path, body=None, raw=False):
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method)
        if body is not None:
            req.add_header("content-type", "application/json")
        if self.token:
            req.add_header("authorization", "Bearer " + self.token)
        try:
            with urllib.request.urlopen(req, timeout=120) as resp:
                payload = resp.read()
        except urllib.error.HTTPError as e:
            problem = e.read().decode(errors="replace")
            sys.exit(f"{method} {path}: {e.code} {problem}")
        return payload if raw else json.loads(payload)

    def get(self, path, raw=False):
        return self.request("GET", path, raw=raw)

    def post(self, path, body):
        return self.request("POST", path, body)

    def wait(self, job_id, every=0.5):
        """Polls a job until it ends; prints its progress on one line."""
        while True:
            job = self.get(f"/v1/jobs/{job_id}")
            p = job["progress"]
            print(f"\r  {job_id} {job['status']:<9} {p['iteration']}/{p['max_iterations']}", end="")
            if job["status"] in ("succeeded", "failed", "cancelled"):
                print()
                if job["status"] != "succeeded":
                    sys.exit(f"job {job_id} {job['status']}: {job.get('error')}")
                return job
            time.sleep(every)


def job(client, body):
    """Submits a job, waits for it, returns its id and result."""
    job_id = client.post("/v1/jobs", body)["id"]
    client.wait(job_id)
    return job_id, client.get(f"/v1/jobs/{job_id}/result")


def summary(name, result):
    m = result["metrics"]
    keys = ["iterations", "termination", "train_residual_rms", "test_residual_norm",
            "tracking_error_norm", "tracking_error_norm_without_feedforward"]
    print(f"{name}: " + ", ".join(f"{k} {m.get(k)}" for k in keys))


def save_artifacts(client, name, job_id, result, out):
    """The model document, every linked figure and the exported code of one job."""
    with open(os.path.join(out, f"{name}.json"), "w") as f:
        json.dump(result["model"], f)
    for fig, url in result["figures"].items():
        with open(os.path.join(out, f"{name}-{fig}.svg"), "wb") as f:
            f.write(client.get(url, raw=True))
    for ext in ("c", "py"):
        with open(os.path.join(out, f"{name}-model.{ext}"), "wb") as f:
            f.write(client.get(f"/v1/jobs/{job_id}/model.{ext}", raw=True))


def check_python_export(client, job_id, path, r):
    """The exported module against POST /v1/models/evaluate, on the same reference."""
    spec = importlib.util.spec_from_file_location("exported_model", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    mine = module.evaluate(r)
    theirs = client.post("/v1/models/evaluate", {"job_id": job_id, "r": r})["f"]
    worst = max(abs(a - b) / abs(b) if b else abs(a) for a, b in zip(mine, theirs))
    print(f"exported Python against the service: max relative difference {worst:.1e}")
    if worst > 1e-12:
        sys.exit("the exported model does not match the service")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--url", default=os.environ.get("IVNN", "http://127.0.0.1:8080"))
    ap.add_argument("--out", default="ivnn-walkthrough")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    client = Client(args.url, os.environ.get("IVNN_API_TOKEN"))
    print("server:", client.get("/healthz")["status"])

    # 1. Data: a noiseless run (the test set) and a noisy one (the training set).
    experiment = {}
    if args.quick:
        experiment = {"reference": {"segments": [{"dwell": 0.1}, {"move": 0.05}, {"dwell": 0.1},
                                                 {"move": -0.05}, {"dwell": 0.1}]}}
    clean = client.post("/v1/simulations", {"name": "noiseless", **experiment})["id"]
    noisy = client.post("/v1/simulations", {"name": "noisy", "seed": 1,
                                            "disturbance": {"sigma": 0.005}, **experiment})["id"]
    iters = 30 if args.quick else 300

    # 2. phi0: LS on the noiseless data from a seeded random init.
    phi0, phi0_result = job(client, {"dataset_id": clean, "criterion": "ls",
                                     "init": {"kind": "random", "seed": 1},
                                     "optimizer": {"max_iterations": iters}})
    summary("phi0 (LS, noiseless)", phi0_result)

    # 3. IV on the noisy data, from phi0, tested on the noiseless data.
    iv, iv_result = job(client, {"dataset_id": noisy, "criterion": "iv",
                                 "instruments": {"kind": "reference_lags"},
                                 "init": {"kind": "job", "job_id": phi0},
                                 "test_dataset_id": clean,
                                 "reference_model": {"job_id": phi0},
                                 "optimizer": {"max_iterations": 10 if args.quick else 40}})
    summary("IV from phi0", iv_result)

    # 4. auto: the physics-guided model, from scratch on the noisy data.
    auto, auto_result = job(client, {"dataset_id": noisy, "criterion": "auto",
                                     "init": {"kind": "random", "seed": 1},
                                     "test_dataset_id": clean,
                                     "optimizer": {"max_iterations": iters}})
    summary("auto", auto_result)
    print("auto physics:", json.dumps(auto_result["model"].get("physics")))

    # 5. The feedforward on a new reference (m) -> F (N).
    r = [0.0, 0.0, 0.0001, 0.0003, 0.0006]
    print("F(r) of IV:", client.post("/v1/models/evaluate", {"job_id": iv, "r": r})["f"])

    # 6. Everything to keep: documents, figures, code.
    for name, job_id, result in (("phi0", phi0, phi0_result), ("iv", iv, iv_result),
                                 ("auto", auto, auto_result)):
        save_artifacts(client, name, job_id, result, args.out)
    print(f"wrote model documents, figures and model.c/model.py into {args.out}/")

    # 7. The exported Python module computes what the service computes.
    longer = [0.005 * (1 - math.cos(k / 400.0)) for k in range(2000)]
    check_python_export(client, auto, os.path.join(args.out, "auto-model.py"), longer)


if __name__ == "__main__":
    main()
