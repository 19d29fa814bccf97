"""A user's session through the Python client generated from openapi/openapi.yaml.

Run by .ci/client against a live `ivnn serve` (its URL as the one argument), with the
generated package `ivnn_client` on the import path. Every call goes through the generated
code and every answer is checked as the type the contract promises: simulate a dataset,
upload one as CSV, train an LS job, poll it until it ends, fetch its result, evaluate the
model (by job and inline), read the job's event stream and the served document as text, and
see errors arrive parsed (a 422 as a `ValidationProblem` with its field list, a 404 as a
`Problem`) with `type` URIs that the service serves. Exits non-zero on the first failed
check.
"""

import io
import sys
import time
from urllib.parse import urljoin

from ivnn_client import Client
from ivnn_client.api.datasets import get_dataset, upload_dataset
from ivnn_client.api.jobs import get_job, get_job_result, stream_job_events, submit_job
from ivnn_client.api.models import evaluate_model
from ivnn_client.api.operations import get_problem_type, openapi
from ivnn_client.api.simulations import simulate
from ivnn_client.models import (
    Dataset,
    DatasetDetail,
    EvaluateRequest,
    EvaluateResponse,
    GetProblemTypeSlug,
    Job,
    JobRequest,
    JobRequestCriterion,
    JobResult,
    JobStatus,
    ModelArchitecture,
    ModelDocumentInput,
    OptimizerOptions,
    Problem,
    SampledReferenceInput,
    SimulationRequest,
    ValidationProblem,
)
from ivnn_client.types import File

FINAL = {JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.CANCELLED}
POLL_LIMIT_S = 60.0


def check(cond: bool, what: str) -> None:
    if not cond:
        raise SystemExit(f"client check failed: {what}")
    print(f"ok   {what}")


def answer(resp, status: int, kind: type, what: str):
    """The parsed body of a response that must have this status and type."""
    ok = resp.status_code == status and isinstance(resp.parsed, kind)
    got = (
        ""
        if ok
        else (
            f" (got {int(resp.status_code)} {type(resp.parsed).__name__}: {resp.content[:500]!r})"
        )
    )
    check(ok, f"{what}: {status} {kind.__name__}{got}")
    return resp.parsed


def get_text(resp, what: str) -> str:
    """The text of a 200 response whose media type is not JSON."""
    return answer(resp, 200, str, what)


def main(url: str) -> None:
    client = Client(base_url=url, raise_on_unexpected_status=True, timeout=30.0)

    # A short simulated experiment: the reference given as samples (a slow ramp and back).
    ramp = [0.0] * 20 + [i * 2e-4 for i in range(150)] + [0.03 - i * 2e-4 for i in range(150)]
    sim = answer(
        simulate.sync_detailed(
            client=client,
            body=SimulationRequest(reference=SampledReferenceInput(samples=ramp), seed=3),
        ),
        201,
        Dataset,
        "simulate",
    )
    check(sim.n == len(ramp) and "r" in sim.columns, f"simulated dataset {sim.id} has n and r")

    # A CSV upload goes through the same generated call as bytes.
    csv = b"t,u,y\n0,0,0\n0.001,0.1,0.0\n0.002,0.2,0.001\n0.003,0.3,0.002\n"
    up = answer(
        upload_dataset.sync_detailed(client=client, body=File(payload=io.BytesIO(csv)), name="csv"),
        201,
        Dataset,
        "upload a CSV dataset",
    )
    check(up.n == 4 and abs(up.ts - 0.001) < 1e-12, "the CSV dataset has 4 samples at 1 ms")
    detail = answer(
        get_dataset.sync_detailed(up.id, client=client),
        200,
        DatasetDetail,
        "get the uploaded dataset",
    )
    check(detail.id == up.id, "the dataset reads back")

    # Train, poll until final, fetch the result.
    job = answer(
        submit_job.sync_detailed(
            client=client,
            body=JobRequest(
                criterion=JobRequestCriterion.LS,
                dataset_id=sim.id,
                model=ModelArchitecture(lags=2, hidden=[3]),
                optimizer=OptimizerOptions(max_iterations=20),
            ),
        ),
        202,
        Job,
        "submit an LS job",
    )
    deadline = time.monotonic() + POLL_LIMIT_S
    while job.status not in FINAL:
        check(time.monotonic() < deadline, f"job {job.id} ends within {POLL_LIMIT_S:.0f} s")
        time.sleep(0.2)
        job = answer(get_job.sync_detailed(job.id, client=client), 200, Job, "poll the job")
    check(job.status == JobStatus.SUCCEEDED, f"job {job.id} succeeded ({job.status.value})")
    result = answer(
        get_job_result.sync_detailed(job.id, client=client), 200, JobResult, "fetch the result"
    )
    check(
        result.model.format_ == "ivnn.feedforward.v1" and result.metrics.iterations >= 1,
        f"the result has a model and metrics (cost {result.metrics.cost_final:.3g} N^2)",
    )

    # Evaluate the model on a reference: by its job, and given inline.
    r = [0.0, 0.001, 0.002, 0.003, 0.004]
    by_job = answer(
        evaluate_model.sync_detailed(client=client, body=EvaluateRequest(r=r, job_id=job.id)),
        200,
        EvaluateResponse,
        "evaluate the model by job",
    )
    check(len(by_job.f) == len(r), "one feedforward value per reference sample")
    inline = ModelDocumentInput.from_dict(result.model.to_dict())
    by_model = answer(
        evaluate_model.sync_detailed(client=client, body=EvaluateRequest(r=r, model=inline)),
        200,
        EvaluateResponse,
        "evaluate the same model inline",
    )
    check(by_model.f == by_job.f, "the inline model gives the same feedforward")

    # The media types without a JSON body arrive as text.
    stream = get_text(stream_job_events.sync_detailed(job.id, client=client), "the job's events")
    check("event: end" in stream, "the finished job's event stream ends with `event: end`")
    document = get_text(openapi.sync_detailed(client=client), "the OpenAPI document")
    check(document.startswith("openapi: 3.1"), "the served OpenAPI document is YAML text")

    # Errors arrive parsed: a 422 with its field list, a 404 as a problem.
    bad = answer(
        submit_job.sync_detailed(
            client=client,
            body=JobRequest(criterion=JobRequestCriterion.LS, dataset_id="ds_does_not_exist"),
        ),
        422,
        ValidationProblem,
        "an unknown dataset is refused",
    )
    fields = [e.field for e in bad.errors]
    check(bad.status == 422 and fields == ["/dataset_id"], f"the 422 names /dataset_id: {fields}")
    check(bad.type_ == "/problems/validation", f"the 422's type is {bad.type_}")
    missing = answer(
        get_job.sync_detailed("job_does_not_exist", client=client), 404, Problem, "unknown job"
    )
    check(missing.status == 404, f"the 404's type is {missing.type_}")

    # A problem's type is a relative URI this service serves: a page on what to do.
    for problem in (bad, missing):
        url_of_type = urljoin(url + "/", problem.type_)
        slug = problem.type_.rsplit("/", 1)[-1]
        page = get_text(
            get_problem_type.sync_detailed(GetProblemTypeSlug(slug), client=client),
            f"the page of {url_of_type}",
        )
        check("What to do" in page, f"{url_of_type} explains the problem and what to do")
    print("client check: all passed")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit("usage: client_check.py URL")
    main(sys.argv[1])
