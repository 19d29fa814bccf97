openapi: 3.1.0
jsonSchemaDialect: https://spec.openapis.org/oas/3.1/dialect/base
info:
  title: ivnn
  version: 0.1.0
  summary: Neural-network feedforward controllers learned from closed-loop data (LS or IVNN).
  description: |
    `ivnn` learns neural-network feedforward controllers from closed-loop data, by least
    squares (LS) or by the instrumental-variable criterion (IV) of Kon, Heertjes and Oomen,
    "Neural Network Training Using Closed-Loop Data: Hazards and an Instrumental Variable
    (IVNN) Solution".

    A typical session: upload a closed-loop dataset (`POST /v1/datasets`) or simulate one
    (`POST /v1/simulations`), submit a training job (`POST /v1/jobs`), follow it
    (`GET /v1/jobs/{id}` or the event stream `GET /v1/jobs/{id}/events`), fetch the trained
    model (`GET /v1/jobs/{id}/result`) and evaluate it on a new reference
    (`POST /v1/models/evaluate`). The paper's Monte-Carlo consistency study runs as a set of
    jobs with `POST /v1/studies`.

    **Units.** Signals are sampled with sample time `ts` in seconds (s). The controller
    output `u`, the disturbance `d` and the feedforward `f` are forces in newtons (N); the
    measured plant output `y` and the reference `r` are positions in metres (m). Costs of
    the LS criterion are in N². All numbers are JSON numbers (IEEE-754 doubles); NaN and
    infinities are rejected in requests.

    **Conventions.**
    - Request bodies are `application/json` (a dataset upload may also be `text/csv`).
      Unknown fields are rejected with `422` wherever a schema below says
      `additionalProperties: false`. Request fields are never nullable: an explicit `null`
      is refused with `422` naming it; omit an optional field instead.
    - Errors are RFC 9457 `application/problem+json` documents (`Problem`); validation
      errors (`400`, `422`) carry a list of `{field, reason}` (`ValidationProblem`) where
      `field` is a JSON pointer into the request body (or `/name` of a query parameter;
      empty for the whole body). A problem's `status` is the response's status code, and
      its `type` is the one its response names in `x-problem-type`: a relative URI
      `/problems/{slug}` that this service serves, a page explaining the problem and what
      to do. Bad input changes nothing.
    - A request that exceeds the request timeout (`--request-timeout`, default 60 s; event
      streams excepted; the body is read within it) is answered `408` problem+json, and then
      nothing of it is stored (a request whose write had begun is answered with its result
      instead), so a retry is safe. A client that has not sent a request's headers within
      `--header-read-timeout` (default 30 s) is disconnected, possibly after a bare `408`
      status line from the HTTP layer. An undocumented method on a
      documented path is answered `405` problem+json with an `Allow` header listing the
      path's methods (`HEAD` is answered like `GET`, without a body); any undocumented
      path is answered `404` problem+json. These global answers are listed under
      `x-global-responses`.
    - Lists are paginated with an opaque cursor: `?limit=N&after=ID`, the response's
      `next_after` is the cursor of the next page and `null` on the last one.
    - IDs are opaque strings (currently `ds_...` for datasets, `job_...` for jobs and
      `study_...` for studies).
    - Every response carries an `x-request-id` header: the one the client sent, or a fresh
      UUID.
    - Timestamps are RFC 3339 UTC strings with millisecond precision.

    **Authentication.** When the service is started with `--api-token T` (or
    `IVNN_API_TOKEN`), every `/v1` route requires `Authorization: Bearer T` and answers `401`
    otherwise. Without a token configured, no authentication is required. `/healthz`,
    `/readyz`, `/metrics`, `/openapi.yaml` and `/problems/{slug}` never require it.
servers:
  - url: http://127.0.0.1:8080
    description: Default bind address of `ivnn serve`.
tags:
  - name: datasets
    description: Closed-loop datasets (u, y, optionally r), uploaded or simulated.
  - name: simulations
    description: Closed-loop simulations of the paper's Stribeck plant, stored as datasets.
  - name: jobs
    description: Training jobs (Levenberg–Marquardt on the LS or IV criterion) run by the worker pool.
  - name: models
    description: Evaluation of trained feedforward models.
  - name: studies
    description: |
      The paper's Monte-Carlo consistency study (section 5): noise levels x realizations x
      criteria, every run started at the noiseless fit phi0 and judged on the noiseless data,
      run as jobs on the worker pool.
  - name: operations
    description: Liveness, readiness, metrics, this document and the problem types.
security:
  - bearerAuth: []
  - {}
x-global-responses:
  description: |
    Answers outside the operations below: `unmatched-path` for a path no template matches,
    `undocumented-method` for a method a matched path has no operation for (before any
    token check). Keyed by status, like an operation's `responses`.
  unmatched-path:
    '404':
      $ref: '#/components/responses/NotFound'
  undocumented-method:
    '405':
      $ref: '#/components/responses/MethodNotAllowed'
paths:
  /v1/datasets:
    parameters:
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [datasets]
      operationId: listDatasets
      summary: List datasets
      description: Dataset metadata in creation order (oldest first), paginated. Arrays are never included here.
      parameters:
        - $ref: '#/components/parameters/Limit'
        - $ref: '#/components/parameters/After'
      responses:
        '200':
          description: One page of dataset metadata.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/DatasetPage'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '422':
          $ref: '#/components/responses/ValidationFailed'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
    post:
      tags: [datasets]
      operationId: uploadDataset
      summary: Upload a closed-loop dataset
      description: |
        Uploads a closed-loop dataset as JSON (`{ts, u, y, r?, name?}`) or as CSV with a
        header row. All columns must have the same length (at least 3, at most 10 000 000
        samples) and finite values. `u` is the controller output (N), `y` the measured plant
        output (m), `r` the reference (m, needed for IV training with reference
        instruments).

        CSV: the header names the columns `u`, `y`, `r` and optionally `t` (time, s), in any
        order, case-insensitive, surrounding whitespace trimmed; `u` and `y` are required.
        An optional `experiment` column labels each row's experiment: the rows of one label
        must be one contiguous block (a 422 names the first row, `/experiment/{row}`, that
        breaks it); with `t`, the sample time comes from the first experiment's `t`.
        The sample time comes from `?ts=` or, without it, from the mean step of the `t`
        column, which must be uniform to 1e-6 relative. The name comes from `?name=`.
        The query parameters `ts` and `name` are used for CSV uploads only.
      parameters:
        - $ref: '#/components/parameters/UploadTs'
        - $ref: '#/components/parameters/UploadName'
        - $ref: '#/components/parameters/IdempotencyKey'
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/DatasetUpload'
            example:
              ts: 0.001
              name: run 1
              u: [0.0, 0.12, 0.31, 0.4]
              y: [0.0, 0.0, 0.00001, 0.00004]
              r: [0.0, 0.00001, 0.00004, 0.0001]
          text/csv:
            schema:
              type: string
              format: binary
              description: |
                Comma-separated values (UTF-8 text) with a header row naming the columns
                (`u`, `y`, optional `r` and `t`), one row per sample.
            example: |
              t,u,y,r
              0.000,0.0,0.0,0.0
              0.001,0.12,0.0,0.00001
              0.002,0.31,0.00001,0.00004
      responses:
        '201':
          description: The stored dataset's metadata.
          headers:
            Location:
              $ref: '#/components/headers/DatasetLocation'
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Dataset'
        '400':
          $ref: '#/components/responses/Malformed'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '409':
          $ref: '#/components/responses/Conflict'
        '413':
          $ref: '#/components/responses/TooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/ValidationFailed'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/datasets/{id}:
    parameters:
      - $ref: '#/components/parameters/Id'
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [datasets]
      operationId: getDataset
      summary: Get a dataset's metadata (and its signals on request)
      description: The dataset's metadata; with `?include=data` also every stored column as an array in `data`.
      parameters:
        - $ref: '#/components/parameters/Include'
      responses:
        '200':
          description: The dataset.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/DatasetDetail'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '422':
          $ref: '#/components/responses/ValidationFailed'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
    delete:
      tags: [datasets]
      operationId: deleteDataset
      summary: Delete a dataset
      description: Deletes the dataset and its signals, unless an unfinished (queued or running) job uses it (`409`).
      responses:
        '204':
          description: Deleted.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '409':
          $ref: '#/components/responses/Conflict'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/simulations:
    parameters:
      - $ref: '#/components/parameters/RequestId'
    post:
      tags: [simulations]
      operationId: simulate
      summary: Simulate a closed-loop experiment into a new dataset
      description: |
        Runs the closed loop `e = r - y`, `u = C(z) e`, plant input `u + f + d` with
        `d = H(z) nu`, `nu` white Gaussian with standard deviation `sigma` (N), on the
        Stribeck plant of the paper, and stores the result as a dataset with the columns
        `u` (N), `y` (m), `r` (m), the true disturbance `d` (N) and, with a feedforward,
        `f` (N). Every field is optional and defaults to the paper's setting (an empty
        object `{}` simulates the paper's noiseless experiment, N = 5435 samples at
        ts = 1 ms). The settings used are stored in the dataset's `simulation`.

        A simulation can also look like a real machine: `preset: "linear_axis"` (a 1 kHz
        linear positioning axis, docs/defaults.md#presets; fields given beside it replace
        the preset's field as a whole), a two-degree-of-freedom `controller`
        `u = gain sat(C_r(z) r - C_y(z) y)`, an input `delay` (the plant takes
        `u(k - delay) + f(k - delay) + d(k)`; the logged `u` is the controller output at k),
        a quantizing `sensor` (the controller sees and the dataset records
        `q round(y / q)`), and a plant with asymmetric viscous and Coulomb friction, an
        offset force and a cogging ripple.
      parameters:
        - $ref: '#/components/parameters/IdempotencyKey'
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/SimulationRequest'
            examples:
              paper:
                summary: The paper's loop with force noise
                value:
                  seed: 7
                  disturbance:
                    sigma: 0.005
              linear_axis:
                summary: The linear positioning axis preset
                value:
                  preset: linear_axis
                  seed: 1
      responses:
        '201':
          description: The stored dataset's metadata, including the settings used.
          headers:
            Location:
              $ref: '#/components/headers/DatasetLocation'
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Dataset'
        '400':
          $ref: '#/components/responses/Malformed'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '409':
          $ref: '#/components/responses/Conflict'
        '413':
          $ref: '#/components/responses/TooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/ValidationFailed'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/jobs:
    parameters:
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [jobs]
      operationId: listJobs
      summary: List jobs
      description: Jobs in creation order (oldest first), paginated.
      parameters:
        - $ref: '#/components/parameters/Limit'
        - $ref: '#/components/parameters/After'
      responses:
        '200':
          description: One page of jobs.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobPage'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '422':
          $ref: '#/components/responses/ValidationFailed'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
    post:
      tags: [jobs]
      operationId: submitJob
      summary: Submit a training job
      description: |
        Validates the request completely (datasets exist, lengths, the reference `r` for IV
        with reference instruments, model shapes, optimizer settings), stores the job and
        queues it; nothing is stored when the request is invalid. The training data is a
        stored dataset (`dataset_id`) or an inline `simulation`, which is run and stored as
        a dataset first (exactly one of the two). Answers `429` with `Retry-After` when
        `--max-queue` jobs are queued already.
      parameters:
        - $ref: '#/components/parameters/IdempotencyKey'
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/JobRequest'
            example:
              dataset_id: ds_5f0c6f1f6a2b4c5d8e9f0a1b2c3d4e5f
              criterion: iv
              instruments:
                kind: reference_lags
              init:
                kind: random
                seed: 1
              optimizer:
                max_iterations: 200
      responses:
        '202':
          description: Accepted and queued; the job as it is now.
          headers:
            Location:
              $ref: '#/components/headers/JobLocation'
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Job'
        '400':
          $ref: '#/components/responses/Malformed'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '409':
          $ref: '#/components/responses/Conflict'
        '413':
          $ref: '#/components/responses/TooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/ValidationFailed'
        '429':
          $ref: '#/components/responses/QueueFull'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/jobs/{id}:
    parameters:
      - $ref: '#/components/parameters/Id'
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [jobs]
      operationId: getJob
      summary: Get a job's status and progress
      responses:
        '200':
          description: The job.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Job'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
    delete:
      tags: [jobs]
      operationId: cancelJob
      summary: Cancel a job
      description: |
        A queued job is cancelled at once; a running job gets `cancel_requested: true` and
        stops at its next iteration (poll it or follow its events to see it end as
        `cancelled`). A job that has already ended answers `409`.
      responses:
        '202':
          description: Cancellation accepted; the job as it is now.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Job'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '409':
          $ref: '#/components/responses/Conflict'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/jobs/{id}/result:
    parameters:
      - $ref: '#/components/parameters/Id'
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [jobs]
      operationId: getJobResult
      summary: Get the trained model and its metrics
      description: The result of a succeeded job; `409` while the job is queued or running, and when it failed or was cancelled.
      responses:
        '200':
          description: The trained feedforward model and the job's metrics.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobResult'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '409':
          $ref: '#/components/responses/Conflict'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/jobs/{id}/events:
    parameters:
      - $ref: '#/components/parameters/Id'
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [jobs]
      operationId: streamJobEvents
      summary: Follow a job's progress as Server-Sent Events
      description: |
        A `text/event-stream` that first sends the job's current state, then an event
        whenever its status, iteration, cost or attempt changes, and closes after the final
        state. Events: `event: progress` while the job is queued or running and
        `event: end` once it is `succeeded`, `failed` or `cancelled`; the `data:` of each
        event is the job as JSON (schema `Job`). Keep-alive comments are sent while nothing
        changes. The stream also closes when the server shuts down (reconnect to resume).
        The request timeout does not apply to this route.
      responses:
        '200':
          description: The event stream.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            text/event-stream:
              schema:
                description: |
                  One Server-Sent Event: OpenAPI 3.1 tools such as schemathesis read `schema`
                  as each event of a stream; its `data:` is a `Job` document as JSON. The
                  second choice, the stream's whole text, is for clients without an
                  event-stream reader (a generated client returns the text).
                anyOf:
                  - $ref: '#/components/schemas/JobEvent'
                  - type: string
                    description: The whole stream as text.
              x-event-data-schema:
                $ref: '#/components/schemas/Job'
              example: |
                event: progress
                data: {"id":"job_...","status":"running",...}

                event: end
                data: {"id":"job_...","status":"succeeded",...}
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/models/evaluate:
    parameters:
      - $ref: '#/components/parameters/RequestId'
    post:
      tags: [models]
      operationId: evaluateModel
      summary: Evaluate a feedforward model on a reference
      description: |
        Computes the feedforward `f = F(r)` (N) of a model — given inline or as the result
        of a succeeded job — on the reference samples `r` (m). Values before the start are
        padded with `r(1)`. `f[k]` is the force to apply at sample k: a model with an input
        `delay` d reads r up to k + d, so `f` has `len(r) - d` values (the length of `r`
        for a model without delay); `r` must have more than d samples.
      parameters:
        - $ref: '#/components/parameters/IdempotencyKey'
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/EvaluateRequest'
            example:
              job_id: job_9a8b7c6d5e4f40312a1b0c9d8e7f6a5b
              r: [0.0, 0.0, 0.00001, 0.00004]
      responses:
        '200':
          description: The feedforward, one value per reference sample (the last `delay` excepted).
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/EvaluateResponse'
        '400':
          $ref: '#/components/responses/Malformed'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '409':
          $ref: '#/components/responses/Conflict'
        '413':
          $ref: '#/components/responses/TooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/ValidationFailed'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/studies:
    parameters:
      - $ref: '#/components/parameters/RequestId'
    post:
      tags: [studies]
      operationId: createStudy
      summary: Start a Monte-Carlo consistency study
      description: |
        Validates the request completely, then simulates the noiseless experiment (stored as
        a dataset: the training data of phi0 and the test data of every run), queues the
        noiseless fit phi0 (an LS job from the best of six seeded random inits, `seed` to
        `seed + 5`, after 100 iterations each) and one job per (sigma,
        realization, criterion). Each run waits for phi0, starts from its model and trains
        on its own simulated dataset (the experiment with `disturbance.sigma` = sigma and a
        noise seed derived from `seed`; LS and IV of one realization share the data). Every
        field is optional and defaults to the paper's setting, so `{}` is the paper's study
        (11 noise levels x 20 realizations x LS and IV: 440 runs). Nothing is stored when
        the request is invalid. Answers `429` with `Retry-After` when the study's jobs
        (runs + 1) do not fit under `--max-queue` besides the jobs queued already, and `422`
        on `/realizations` when they could never fit (more than `--max-queue`) or when the
        study would simulate more than 1e7 samples over all its datasets (it is written in
        one transaction: all of it or nothing).
      parameters:
        - $ref: '#/components/parameters/IdempotencyKey'
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/StudyRequest'
            example:
              sigmas: [0.0, 0.005]
              realizations: 2
              criteria: [ls, iv]
              seed: 1
              simulation:
                reference:
                  segments: [{dwell: 0.1}, {move: 0.05}, {dwell: 0.1}]
              model:
                lags: 2
                hidden: [10, 10]
              optimizer:
                max_iterations: 15
              phi0_optimizer:
                max_iterations: 150
      responses:
        '202':
          description: Accepted and queued; the study as it is now.
          headers:
            Location:
              $ref: '#/components/headers/StudyLocation'
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Study'
        '400':
          $ref: '#/components/responses/Malformed'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '409':
          $ref: '#/components/responses/Conflict'
        '413':
          $ref: '#/components/responses/TooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/ValidationFailed'
        '429':
          $ref: '#/components/responses/QueueFull'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/studies/{id}:
    parameters:
      - $ref: '#/components/parameters/Id'
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [studies]
      operationId: getStudy
      summary: Get a study's status, rows, summaries and figure links
      description: |
        The study as its jobs say now: one row per run (metrics null until the run has
        succeeded), the summaries over the rows that have a value, and the URLs of its
        figures. Poll it until `status` is final (`succeeded`, `failed` or `cancelled`).
      responses:
        '200':
          description: The study.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Study'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
    delete:
      tags: [studies]
      operationId: cancelStudy
      summary: Cancel a study
      description: |
        Cancels every unfinished job of the study (queued jobs at once, running ones at their
        next iteration); finished runs keep their results. The study's status becomes
        `cancelled`. Cancelling a study again, or one that has ended, is harmless.
      responses:
        '202':
          description: Cancellation accepted; the study as it is now.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Study'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/studies/{id}/figures/{figure}:
    parameters:
      - $ref: '#/components/parameters/Id'
      - $ref: '#/components/parameters/Figure'
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [studies]
      operationId: getStudyFigure
      summary: Get one of a study's figures as SVG
      description: |
        Drawn from the rows as they are now (runs without a value are left out): LS as red
        triangles, IV as blue circles, each with its mean per noise level as a line.
        `parameter.svg` is W0(3,1) against sigma (the paper's Fig. 4, phi0's value dashed),
        `test_residual.svg` the test residual || u0 - F(y0) || (N, Fig. 5) and
        `tracking.svg` the noiseless tracking error with the learned feedforward (m). Any
        other figure name answers `404`.
      responses:
        '200':
          description: The figure.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            image/svg+xml:
              schema:
                type: string
                description: An SVG document.
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/jobs/{id}/model.c:
    parameters:
      - $ref: '#/components/parameters/Id'
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [jobs]
      operationId: getJobModelC
      summary: Get a succeeded job's feedforward as one C99 file
      description: |
        One self-contained C99 file (docs/deploy-c.md): the weights as `static const double`
        arrays, the delay line in a state type `ivnn_ff_state`, `void ivnn_ff_reset(ivnn_ff_state *s)`
        and `double ivnn_ff_step(ivnn_ff_state *s, double r)` (the feedforward in N for the next
        reference sample r in m, the delay line padded with the first sample as
        `POST /v1/models/evaluate` does), no allocation, no library call other than `tanh`,
        and a header comment with the job id, the model format and the training metrics.
        Covers v1 and v2 (physics-guided) models. It agrees with `POST /v1/models/evaluate` to
        a few ulp (the service's `tanh` against libm's). `ivnn export --c model.json` writes
        the same file from a model document. `409` while the job is queued or running, and
        when it failed or was cancelled.
      responses:
        '200':
          description: The C source.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            text/x-c; charset=utf-8:
              schema:
                type: string
                description: A C99 translation unit.
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '409':
          $ref: '#/components/responses/Conflict'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/jobs/{id}/model.py:
    parameters:
      - $ref: '#/components/parameters/Id'
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [jobs]
      operationId: getJobModelPython
      summary: Get a succeeded job's feedforward as a Python module
      description: |
        A Python module using the standard library only: the weights as lists, a class
        `Feedforward` with `reset()` and `step(r)` (N for the next reference sample, m), and
        `evaluate(rs)` for a whole reference, computing what `POST /v1/models/evaluate` does
        (run as a script it reads `{"r": [...]}` on stdin and prints `{"f": [...]}`).
        `ivnn export --python model.json` writes the same module. `409` while the job is
        queued or running, and when it failed or was cancelled.
      responses:
        '200':
          description: The Python source.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            text/x-python; charset=utf-8:
              schema:
                type: string
                description: A Python 3 module.
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '409':
          $ref: '#/components/responses/Conflict'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/jobs/{id}/figures/{figure}:
    parameters:
      - $ref: '#/components/parameters/Id'
      - $ref: '#/components/parameters/JobFigure'
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [jobs]
      operationId: getJobFigure
      summary: Get one of a succeeded job's figures as SVG
      description: |
        `convergence.svg`: the criterion per iteration on a log axis (iteration 0 is
        `cost_initial`, then `cost_history`). `fit.svg`: the measured `u` and the model's
        `F(y)` over time on the training dataset, the residual `u - F(y)` below it.
        `tracking.svg` (simulated datasets only, else `404`): the noiseless tracking error on
        the recorded closed loop with the learned feedforward and without it (the signals
        whose norms are `tracking_error_norm` and `tracking_error_norm_without_feedforward`),
        `|r - y|` on a log axis when the two differ by more than a factor 30, `r - y` on a
        linear one otherwise. Signals longer than 4000 samples are drawn as their envelope
        (minimum and maximum per bucket). The result's `figures` links the ones that exist.
        `409` while the job is queued or running, when it failed or was cancelled, and for
        `fit.svg`/`tracking.svg` when its dataset was deleted; any other figure name `404`.
      responses:
        '200':
          description: The figure.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            image/svg+xml:
              schema:
                type: string
                description: An SVG document.
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '409':
          $ref: '#/components/responses/Conflict'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /:
    parameters:
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [operations]
      operationId: statusPage
      summary: The status page (HTML)
      description: |
        A server-rendered HTML page (no script) for a browser: the newest 200 jobs with their
        status, a progress bar (`<progress>` of iterations), cost, timestamps and links to
        the job, its result and model document, its figures and its exported code, and the
        studies their runs belong to (grouped by their noiseless fit phi0). It reloads
        itself every 3 s while a job is queued or running. With `--api-token` it needs the
        token: an `Authorization: Bearer` header, or the session cookie the page's form sets
        (`POST /`); without either it answers `401` with that form. The token never goes in
        a URL.
      responses:
        '200':
          description: The page.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            text/html; charset=utf-8:
              schema:
                type: string
                description: An HTML document.
        '401':
          description: The server has a token and the request carries neither it nor the session cookie; the page with the token form.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            text/html; charset=utf-8:
              schema:
                type: string
                description: An HTML document with the token form.
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
    post:
      tags: [operations]
      operationId: statusPageLogin
      summary: Give the status page the API token (the page's form)
      description: |
        The form of the status page: `token=<the server's --api-token>` as
        `application/x-www-form-urlencoded`. The right token answers a page that goes on to
        `/` at once, with an HttpOnly, SameSite=Strict session cookie holding a SHA-256 of the token (never the
        token), which opens the page and the `GET` routes under `/v1` it links to (not writes:
        those still need the bearer header). A wrong token shows the form again (`401`).
        Without a server token it just goes on to `/`. A form without `token` is `422`.
      requestBody:
        required: true
        content:
          application/x-www-form-urlencoded:
            schema:
              type: object
              required: [token]
              properties:
                token:
                  type: string
      responses:
        '200':
          description: Accepted; a page that goes on to `/` at once (a meta refresh, so the reload is a GET), with the session cookie.
          headers:
            Set-Cookie:
              description: '`ivnn_session=<SHA-256 of the token, hex>; Path=/; HttpOnly; SameSite=Strict` (absent when the server has no token).'
              schema:
                type: string
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            text/html; charset=utf-8:
              schema:
                type: string
                description: An HTML document that refreshes to `/`.
        '401':
          description: A wrong token; the page with the token form again.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            text/html; charset=utf-8:
              schema:
                type: string
                description: An HTML document with the token form.
        '422':
          $ref: '#/components/responses/ValidationFailed'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /healthz:
    parameters:
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [operations]
      operationId: healthz
      summary: Liveness probe
      security: []
      responses:
        '200':
          description: The process is up.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Health'
  /readyz:
    parameters:
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [operations]
      operationId: readyz
      summary: Readiness probe
      description: Ready when the store answers and the server is not shutting down; otherwise `503`, an `unavailable` problem with the same members.
      security: []
      responses:
        '200':
          description: Ready.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Readiness'
        '503':
          $ref: '#/components/responses/NotReady'
  /metrics:
    parameters:
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [operations]
      operationId: metrics
      summary: Prometheus metrics
      description: |
        Prometheus text exposition format 0.0.4: `ivnn_http_requests_total{method,route,status}`
        (counter), `ivnn_jobs{state}` (gauge, jobs in the store by state),
        `ivnn_lm_iterations_total` (counter), `ivnn_training_seconds_total` (counter, s) and
        `ivnn_instance_info{instance,store}` (gauge, always 1: which instance answered, from
        `--instance-name`, and its store, `sqlite` or `postgres`).
      security: []
      responses:
        '200':
          description: The metrics.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            text/plain; version=0.0.4:
              schema:
                type: string
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /openapi.yaml:
    parameters:
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [operations]
      operationId: openapi
      summary: This OpenAPI document
      security: []
      responses:
        '200':
          description: The OpenAPI 3.1 document, verbatim.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/yaml:
              schema:
                description: |
                  The document: a YAML mapping once parsed; the second choice, its text, is
                  for clients without a YAML parser (a generated client returns the text).
                anyOf:
                  - type: object
                    description: The document, parsed.
                  - type: string
                    description: The document as YAML text.
  /problems/{slug}:
    parameters:
      - $ref: '#/components/parameters/ProblemSlug'
      - $ref: '#/components/parameters/RequestId'
    get:
      tags: [operations]
      operationId: getProblemType
      summary: Explain a problem type
      description: |
        The page a problem's `type` URI points at: what the problem means and what to do
        about it, with links to every other problem type. Any other slug answers `404`.
      security: []
      responses:
        '200':
          description: The problem type's page.
          headers:
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            text/html:
              schema:
                type: string
                description: An HTML document.
        '404':
          $ref: '#/components/responses/NotFound'
components:
  securitySchemes:
    bearerAuth:
      type: http
      scheme: bearer
      description: |
        Required on every `/v1` route only when the service was started with `--api-token T`
        (or `IVNN_API_TOKEN`); then send `Authorization: Bearer T`. Without a configured
        token the header is not needed (and ignored).
  parameters:
    IdempotencyKey:
      name: Idempotency-Key
      in: header
      required: false
      description: |
        Makes the POST safe to retry (IETF Idempotency-Key draft): a retry with the same key and
        the same body gets the first response again, with `Idempotent-Replayed: true`, and
        creates nothing; the same key with another body is answered 422; a retry while the first
        request still runs is answered 409. Keys are kept 24 h; server errors are not kept.
      schema:
        type: string
        minLength: 1
        maxLength: 255
    Id:
      name: id
      in: path
      required: true
      description: The resource's opaque id.
      schema:
        type: string
    RequestId:
      name: x-request-id
      in: header
      required: false
      description: Correlation id; echoed in the response's `x-request-id` (a UUID is generated when absent).
      schema:
        type: string
    Limit:
      name: limit
      in: query
      required: false
      description: Page size.
      schema:
        type: integer
        minimum: 1
        maximum: 500
        default: 50
    After:
      name: after
      in: query
      required: false
      description: Cursor — the id of the last item of the previous page (the previous response's `next_after`).
      schema:
        type: string
    Include:
      name: include
      in: query
      required: false
      description: '`data` adds every stored column as an array (`data`) to the metadata.'
      schema:
        type: string
        enum: [data]
    Figure:
      name: figure
      in: path
      required: true
      description: The figure's file name.
      schema:
        type: string
        enum: [parameter.svg, test_residual.svg, tracking.svg]
    JobFigure:
      name: figure
      in: path
      required: true
      description: The figure's file name.
      schema:
        type: string
        enum: [convergence.svg, fit.svg, tracking.svg]
    ProblemSlug:
      name: slug
      in: path
      required: true
      description: The problem type, the last segment of a problem's `type`.
      schema:
        type: string
        enum: [malformed, unauthorized, not-found, method-not-allowed, timeout, conflict, too-large, media-type, validation, queue-full, internal, unavailable]
    UploadTs:
      name: ts
      in: query
      required: false
      description: CSV uploads only — the sample time, s. Required unless the CSV has a `t` column; takes precedence over it.
      schema:
        type: number
        exclusiveMinimum: 0
    UploadName:
      name: name
      in: query
      required: false
      description: CSV uploads only — a name for the dataset.
      schema:
        type: string
  headers:
    RequestId:
      description: The request's correlation id (the client's `x-request-id`, or a generated UUID).
      required: true
      schema:
        type: string
    DatasetLocation:
      description: Path of the new dataset, `/v1/datasets/{id}`.
      required: true
      schema:
        type: string
    JobLocation:
      description: Path of the new job, `/v1/jobs/{id}`.
      required: true
      schema:
        type: string
    StudyLocation:
      description: Path of the new study, `/v1/studies/{id}`.
      required: true
      schema:
        type: string
    Allow:
      description: The methods the path supports, comma-separated (e.g. `GET,HEAD,POST`).
      required: true
      schema:
        type: string
    RetryAfter:
      description: Seconds to wait before retrying.
      required: true
      schema:
        type: integer
        minimum: 0
    WwwAuthenticate:
      description: Always `Bearer`.
      required: true
      schema:
        type: string
  responses:
    # Every error answer is an RFC 9457 problem document of one shared schema (`Problem`, or
    # `ValidationProblem` with its field list). Which problem a response carries is in its
    # `x-problem-type`: the `type` the body has (its `status` is the response's code).
    Malformed:
      description: The body is not valid JSON/CSV syntax, or could not be read.
      x-problem-type: /problems/malformed
      headers:
        x-request-id:
          $ref: '#/components/headers/RequestId'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/ValidationProblem'
    Unauthorized:
      description: The service requires a bearer token (`--api-token`) and the request has none or a wrong one.
      x-problem-type: /problems/unauthorized
      headers:
        WWW-Authenticate:
          $ref: '#/components/headers/WwwAuthenticate'
        x-request-id:
          $ref: '#/components/headers/RequestId'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    NotFound:
      description: No resource with this id (or no route with this path).
      x-problem-type: /problems/not-found
      headers:
        x-request-id:
          $ref: '#/components/headers/RequestId'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    RequestTimeout:
      description: The request took longer than `--request-timeout` seconds (default 60); nothing it would have created or changed was stored.
      x-problem-type: /problems/timeout
      headers:
        x-request-id:
          $ref: '#/components/headers/RequestId'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    MethodNotAllowed:
      description: The path exists but this method is not one of its operations; `Allow` lists the ones it has.
      x-problem-type: /problems/method-not-allowed
      headers:
        Allow:
          $ref: '#/components/headers/Allow'
        x-request-id:
          $ref: '#/components/headers/RequestId'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    Conflict:
      description: The resource is in a state that does not allow this request (see `detail`), or, for a POST with an `Idempotency-Key`, the first request with that key is still being processed (retry later) or was cut off by a server restart before it was answered (it may or may not have taken effect, so check, then use a new key).
      x-problem-type: /problems/conflict
      headers:
        x-request-id:
          $ref: '#/components/headers/RequestId'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    TooLarge:
      description: The request body exceeds `--max-body-bytes` (default 64 MiB).
      x-problem-type: /problems/too-large
      headers:
        x-request-id:
          $ref: '#/components/headers/RequestId'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    UnsupportedMediaType:
      description: The request's Content-Type is missing or not one this operation accepts.
      x-problem-type: /problems/media-type
      headers:
        x-request-id:
          $ref: '#/components/headers/RequestId'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    ValidationFailed:
      description: Fields with wrong types, values or combinations; `errors` names each by JSON pointer.
      x-problem-type: /problems/validation
      headers:
        x-request-id:
          $ref: '#/components/headers/RequestId'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/ValidationProblem'
    QueueFull:
      description: 'The jobs queued already and the ones this request adds would exceed `--max-queue`; nothing was stored; retry after `Retry-After` seconds.'
      x-problem-type: /problems/queue-full
      headers:
        Retry-After:
          $ref: '#/components/headers/RetryAfter'
        x-request-id:
          $ref: '#/components/headers/RequestId'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    Internal:
      description: A bug or an infrastructure failure; the cause is in the server's log, not in the response.
      x-problem-type: /problems/internal
      headers:
        x-request-id:
          $ref: '#/components/headers/RequestId'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    Unavailable:
      description: The database cannot be reached now (a PostgreSQL store that is down, restarting or out of connections); nothing was stored; retry later. The service reconnects by itself.
      x-problem-type: /problems/unavailable
      headers:
        x-request-id:
          $ref: '#/components/headers/RequestId'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    NotReady:
      description: |
        Not ready (the store does not answer, or the server is shutting down): an
        `unavailable` problem whose `detail` says which, with the readiness members.
      x-problem-type: /problems/unavailable
      headers:
        x-request-id:
          $ref: '#/components/headers/RequestId'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/NotReadyProblem'
  schemas:
    # ---------------------------------------------------------------- errors
    Problem:
      type: object
      description: |
        An RFC 9457 problem document: every error answer of the service. Which problem it is
        is `type`; each response lists the one it carries (its `x-problem-type`).
      required: [type, title, status, detail]
      properties:
        type:
          type: string
          format: uri-reference
          description: |
            The problem type: `/problems/` followed by one of `malformed` (400),
            `unauthorized` (401), `not-found` (404), `method-not-allowed` (405), `timeout`
            (408), `conflict` (409), `too-large` (413), `media-type` (415), `validation`
            (422), `queue-full` (429), `internal` (500), `unavailable` (503). A path of this service, relative
            (resolve it against the request's URL): `GET /problems/{slug}` explains the
            problem and what to do.
          examples: [/problems/validation]
        title:
          type: string
          description: Short summary of the problem type.
          examples: [Invalid request]
        status:
          type: integer
          minimum: 400
          maximum: 599
          description: The HTTP status code of the response, repeated.
        detail:
          type: string
          description: What went wrong in this request, in words a user can act on.
    ValidationProblem:
      description: A problem document with the list of offending fields (`400`, `422`).
      allOf:
        - $ref: '#/components/schemas/Problem'
        - type: object
          required: [errors]
          properties:
            errors:
              type: array
              minItems: 1
              description: The offending fields, each by JSON pointer.
              items:
                $ref: '#/components/schemas/FieldError'
    NotReadyProblem:
      description: The `unavailable` problem of `/readyz`, with what readiness found.
      allOf:
        - $ref: '#/components/schemas/Problem'
        - type: object
          required: [store, shutting_down, workers, busy_workers]
          properties:
            store:
              type: boolean
              description: Whether the store answers.
            shutting_down:
              type: boolean
            workers:
              type: integer
              minimum: 0
              description: Training worker threads.
            busy_workers:
              type: integer
              minimum: 0
              description: Workers training a job right now.
    FieldError:
      type: object
      description: One offending field of a request.
      required: [field, reason]
      properties:
        field:
          type: string
          description: |
            JSON pointer into the request body (e.g. `/u/17`, `/instruments/dataset_id`), or
            `/name` of a query parameter; empty when it concerns the whole body.
          examples: [/u/17]
        reason:
          type: string
          description: What is wrong, in words a user can act on.
    # ---------------------------------------------------------------- operations
    Health:
      type: object
      required: [status]
      properties:
        status:
          type: string
          const: ok
    Readiness:
      type: object
      required: [status, store, shutting_down, workers, busy_workers]
      properties:
        status:
          type: string
          enum: [ready]
        store:
          type: boolean
          description: Whether the store answers.
        shutting_down:
          type: boolean
        workers:
          type: integer
          minimum: 0
          description: Training worker threads.
        busy_workers:
          type: integer
          minimum: 0
          description: Workers training a job right now.
    # ---------------------------------------------------------------- datasets
    DatasetUpload:
      type: object
      description: |
        A closed-loop dataset. `u`, `y` and `r` must have the same length (3 ..= 10 000 000) and finite values.
        Several experiments (e.g. repetitions of one move, each from rest): give `experiments` instead of
        `u`, `y`, `r`; every experiment must have the columns of the first. They are stored one after the
        other (`n` is the total, `experiment_samples` their lengths); no delay line or instrument lag
        crosses from one into the next. Errors name the field, e.g. `/experiments/3/y`.
      additionalProperties: false
      required: [ts]
      properties:
        experiments:
          type: array
          minItems: 1
          description: The experiments, in order (instead of the flat `u`, `y`, `r`).
          items:
            type: object
            additionalProperties: false
            required: [u, y]
            properties:
              u:
                type: array
                minItems: 3
                items:
                  type: number
              y:
                type: array
                minItems: 3
                items:
                  type: number
              r:
                type: array
                minItems: 3
                items:
                  type: number
        ts:
          type: number
          exclusiveMinimum: 0
          description: Sample time, s.
          examples: [0.001]
        u:
          type: array
          minItems: 3
          maxItems: 10000000
          description: Controller output u(1..N), N (newton).
          items:
            type: number
        y:
          type: array
          minItems: 3
          maxItems: 10000000
          description: Measured plant output y(1..N), m.
          items:
            type: number
        r:
          type: array
          minItems: 3
          maxItems: 10000000
          description: Reference r(1..N), m. Needed for IV training with reference instruments.
          items:
            type: number
        name:
          type: string
          description: A name for the dataset.
    Dataset:
      type: object
      description: Dataset metadata.
      required: [id, name, n, experiments, experiment_samples, ts, columns, source, created_at]
      properties:
        id:
          type: string
          description: Opaque id.
          examples: [ds_5f0c6f1f6a2b4c5d8e9f0a1b2c3d4e5f]
        name:
          type: [string, 'null']
          description: The user's name for it; null when none was given.
        n:
          type: integer
          minimum: 3
          description: Samples per column, all experiments together.
        experiments:
          type: integer
          minimum: 1
          description: |
            Experiments (repetitions of a move, each from rest) the columns hold one after
            the other; 1 for a single log.
        experiment_samples:
          type: array
          description: Samples of each experiment in order; they sum to `n`.
          items:
            type: integer
            minimum: 1
        ts:
          type: number
          exclusiveMinimum: 0
          description: Sample time, s.
        columns:
          type: array
          description: |
            The stored columns in order: `u` (N), `y` (m), `r` (m, when given); simulated
            datasets also have `d` (the true disturbance, N) and, when simulated with a
            feedforward, `f` (N).
          items:
            type: string
          examples: [[u, y, r]]
        source:
          type: string
          enum: [upload, simulation]
        simulation:
          $ref: '#/components/schemas/SimulationSettings'
          description: The settings used, for simulated datasets only (absent for uploads).
        created_at:
          type: string
          format: date-time
          description: RFC 3339 UTC.
    DatasetDetail:
      description: Dataset metadata, with the signals when `?include=data` was given.
      allOf:
        - $ref: '#/components/schemas/Dataset'
        - type: object
          properties:
            data:
              $ref: '#/components/schemas/DatasetData'
    DatasetData:
      type: object
      description: Every stored column by name (the names of `columns`), each an array of `n` numbers.
      properties:
        u:
          type: array
          description: Controller output, N.
          items:
            type: number
        y:
          type: array
          description: Plant output, m.
          items:
            type: number
        r:
          type: array
          description: Reference, m.
          items:
            type: number
        d:
          type: array
          description: True disturbance (simulated datasets), N.
          items:
            type: number
        f:
          type: array
          description: Applied feedforward (simulated with a feedforward), N.
          items:
            type: number
      additionalProperties:
        type: array
        items:
          type: number
    DatasetPage:
      type: object
      required: [items, next_after]
      properties:
        items:
          type: array
          items:
            $ref: '#/components/schemas/Dataset'
        next_after:
          type: [string, 'null']
          description: Cursor for the next page (`?after=`); null on the last page.
    # ---------------------------------------------------------------- simulations (requests)
    SimulationRequest:
      type: object
      description: A closed-loop experiment; every field is optional and defaults to the paper's setting.
      additionalProperties: false
      properties:
        preset:
          type: string
          enum: [linear_axis]
          description: |
            A named machine whose settings replace the paper's defaults (docs/defaults.md#presets);
            every other field given replaces the preset's field as a whole. With `ts`, the
            preset's controller is discretized at that sample time.
        repetitions:
          type: integer
          minimum: 1
          maximum: 1000
          default: 1
          description: |
            P: the same reference P times, each from rest, with independent noise, stored as P
            experiments. Repetition i (0-based) uses the noise seed `seed + i * 0x9E3779B97F4A7C15`
            (wrapping 64-bit), so repetition 0 is the plain simulation with `seed`.
        ts:
          type: number
          exclusiveMinimum: 0
          default: 0.001
          description: Sample time, s.
        seed:
          type: integer
          minimum: 0
          maximum: 18446744073709551615
          default: 0
          description: Seed of the noise stream nu.
        plant:
          $ref: '#/components/schemas/PlantParamsInput'
        controller:
          $ref: '#/components/schemas/ControllerInput'
        sensor:
          $ref: '#/components/schemas/SensorInput'
        delay:
          type: integer
          minimum: 0
          maximum: 100
          default: 0
          description: |
            Input delay, samples: the plant's input at k is the controller output plus
            feedforward at k - delay (zero before the start) plus d(k). With a delay of at
            least 1, C_y (or C) may have direct feedthrough.
        disturbance:
          $ref: '#/components/schemas/DisturbanceInput'
        reference:
          $ref: '#/components/schemas/ReferenceInput'
        feedforward:
          $ref: '#/components/schemas/ModelRefInput'
          description: A feedforward model applied during the experiment (its output is stored as column `f`).
        name:
          type: string
          description: Name of the resulting dataset.
    ExperimentInput:
      type: object
      description: |
        A closed-loop experiment (the fields of `SimulationRequest` without `feedforward`
        and `name`); every field is optional and defaults to the paper's setting.
      additionalProperties: false
      properties:
        ts:
          type: number
          exclusiveMinimum: 0
          default: 0.001
          description: Sample time, s.
        seed:
          type: integer
          minimum: 0
          maximum: 18446744073709551615
          default: 0
          description: Seed of the noise stream nu.
        plant:
          $ref: '#/components/schemas/PlantParamsInput'
        controller:
          $ref: '#/components/schemas/ControllerInput'
        sensor:
          $ref: '#/components/schemas/SensorInput'
        delay:
          type: integer
          minimum: 0
          maximum: 100
          default: 0
          description: |
            Input delay, samples: the plant's input at k is the controller output plus
            feedforward at k - delay (zero before the start) plus d(k). With a delay of at
            least 1, C_y (or C) may have direct feedthrough.
        disturbance:
          $ref: '#/components/schemas/DisturbanceInput'
        reference:
          $ref: '#/components/schemas/ReferenceInput'
    PlantParamsInput:
      type: object
      description: |
        Stribeck mass-damper `u_tilde = m d2y + c1 dy + (c2 - c1) dy / cosh(alpha dy)`, plus
        (when given) `c1_neg` for `c1` in the `c1 dy` term when `dy < 0`,
        `coulomb tanh(dy / coulomb_eps) + offset + ripple.amplitude sin(2 pi y / ripple.period)`.
        Every field defaults to the paper's value (the further terms to absent).
      additionalProperties: false
      properties:
        c1_neg:
          type: number
          description: Viscous friction for negative velocity, N s/m (default c1).
        coulomb:
          type: number
          minimum: 0
          default: 0
          description: Coulomb friction level, N.
        coulomb_eps:
          type: number
          exclusiveMinimum: 0
          default: 0.001
          description: Smoothing velocity of the Coulomb term, m/s.
        offset:
          type: number
          default: 0
          description: Constant force acting on the plant as friction does, N.
        ripple:
          $ref: '#/components/schemas/RippleInput'
        m:
          type: number
          exclusiveMinimum: 0
          default: 5
          description: Moving mass, kg.
        c1:
          type: number
          default: 1
          description: Viscous friction at high velocity, N s/m.
        c2:
          type: number
          default: 20
          description: Friction slope at zero velocity, N s/m.
        alpha:
          type: number
          minimum: 0
          default: 2.5
          description: Decay rate of the Stribeck term, s/m.
    RippleInput:
      type: object
      description: 'Cogging: the force `amplitude sin(2 pi y / period)`; its stiffness 2 pi |amplitude| / period must stay below m / (2 ts^2).'
      additionalProperties: false
      required: [amplitude, period]
      properties:
        amplitude:
          type: number
          description: N.
        period:
          type: number
          exclusiveMinimum: 0
          description: Spatial period, m.
    ControllerInput:
      type: object
      description: |
        The feedback controller `u = gain sat(v)`: either `v = C(z) (r - y)` with C as
        `num`/`den` in descending powers of z (the paper's form; default
        (123.38 z - 122.76) / (z^2 - 1.908 z + 0.91)), or `v = C_r(z) r - C_y(z) y` with
        `c_r`, `c_y` in ascending powers of z^-1 (the paper's loop is C_r = C_y = C). With
        neither, C is the paper's. C (or C_y) must be strictly proper when `delay` is 0.
      additionalProperties: false
      properties:
        num:
          type: array
          minItems: 1
          description: Numerator of C(z), descending powers of z.
          items:
            type: number
        den:
          type: array
          minItems: 1
          description: Denominator of C(z), descending powers of z; `den[0]` nonzero.
          items:
            type: number
        c_r:
          $ref: '#/components/schemas/ZInverseTransferFunctionInput'
          description: C_r(z), on the reference (controller unit per m).
        c_y:
          $ref: '#/components/schemas/ZInverseTransferFunctionInput'
          description: C_y(z), on the measured output (controller unit per m).
        saturation:
          type: number
          exclusiveMinimum: 0
          description: Symmetric limit of v, in the controller's unit (e.g. V); absent = none.
        gain:
          type: number
          exclusiveMinimum: 0
          default: 1
          description: Force per controller unit, N per unit (e.g. N/V).
    ZInverseTransferFunctionInput:
      type: object
      description: '(num[0] + num[1] z^-1 + ...) / (den[0] + den[1] z^-1 + ...), at rest before k = 1.'
      additionalProperties: false
      required: [num, den]
      properties:
        num:
          type: array
          minItems: 1
          items:
            type: number
        den:
          type: array
          minItems: 1
          description: '`den[0]` must be nonzero.'
          items:
            type: number
    SensorInput:
      type: object
      description: The position sensor.
      additionalProperties: false
      properties:
        quantization:
          type: number
          minimum: 0
          default: 0
          description: Encoder resolution q, m; the measured y is q round(y / q); 0 = exact.
    DisturbanceInput:
      type: object
      description: 'The disturbance d = H(z) nu (N). Default H(z) = (0.8048 z^2 - 1.61 z + 0.8048) / (z^2 - 1.57 z + 0.65), sigma = 0.'
      additionalProperties: false
      properties:
        num:
          type: array
          minItems: 1
          description: Numerator of H, descending powers of z.
          default: [0.8048, -1.61, 0.8048]
          items:
            type: number
        den:
          type: array
          minItems: 1
          description: Denominator of H, descending powers of z.
          default: [1, -1.57, 0.65]
          items:
            type: number
        sigma:
          type: number
          minimum: 0
          default: 0
          description: Standard deviation of the white noise nu, N. The paper sweeps 0 ..= 0.01.
    ReferenceInput:
      description: The reference to track (m) — planned segments with bounds, or samples.
      oneOf:
        - $ref: '#/components/schemas/PlannedReferenceInput'
        - $ref: '#/components/schemas/SampledReferenceInput'
    PlannedReferenceInput:
      type: object
      description: |
        Fourth-order (snap-limited) point-to-point moves and dwells (Lambrechts, Boerlage,
        Steinbuch 2005). Phase durations are rounded up to whole samples and the snap scaled
        so each move ends exactly on its target; no bound is exceeded. `r(1) = 0`.
      additionalProperties: false
      properties:
        segments:
          type: array
          description: 'Dwells and moves in order. Default: dwell 0.5 s, move +0.25 m, dwell 0.5 s, move -0.35 m, dwell 0.5 s, move +0.1 m, dwell 1.0 s.'
          items:
            $ref: '#/components/schemas/SegmentInput'
        vmax:
          type: number
          exclusiveMinimum: 0
          default: 0.5
          description: Velocity bound, m/s.
        amax:
          type: number
          exclusiveMinimum: 0
          default: 1
          description: Acceleration bound, m/s^2.
        jmax:
          type: number
          exclusiveMinimum: 0
          default: 62
          description: Jerk bound, m/s^3.
        smax:
          type: number
          exclusiveMinimum: 0
          default: 4100
          description: Snap bound, m/s^4.
    SampledReferenceInput:
      type: object
      description: The reference given as samples r(1..N), m, one per ts.
      additionalProperties: false
      required: [samples]
      properties:
        samples:
          type: array
          minItems: 3
          items:
            type: number
    SegmentInput:
      description: '`{"dwell": s}` stands still for s seconds (>= 0); `{"move": m}` moves by the signed distance m metres.'
      oneOf:
        - $ref: '#/components/schemas/DwellInput'
        - $ref: '#/components/schemas/MoveInput'
    DwellInput:
      type: object
      description: Stand still.
      additionalProperties: false
      required: [dwell]
      properties:
        dwell:
          type: number
          minimum: 0
          description: Duration, s.
    MoveInput:
      type: object
      description: Move by a signed distance.
      additionalProperties: false
      required: [move]
      properties:
        move:
          type: number
          description: Signed distance, m.
    ModelRefInput:
      description: A model given by a succeeded job (`{job_id}`) or inline (`{model}`).
      oneOf:
        - $ref: '#/components/schemas/ModelRefJob'
        - $ref: '#/components/schemas/ModelRefInline'
    ModelRefJob:
      type: object
      description: The result model of a succeeded job.
      additionalProperties: false
      required: [job_id]
      properties:
        job_id:
          type: string
          description: A succeeded job whose result model is used.
    ModelRefInline:
      type: object
      description: A model given inline.
      additionalProperties: false
      required: [model]
      properties:
        model:
          $ref: '#/components/schemas/ModelDocumentInput'
    # ---------------------------------------------------------------- simulations (as stored)
    ExperimentSettings:
      type: object
      description: A complete closed-loop experiment (defaults filled in).
      required: [ts, seed, plant, controller, disturbance, reference]
      properties:
        ts:
          type: number
          description: Sample time, s.
        seed:
          type: integer
          minimum: 0
          description: Seed of the noise stream.
        plant:
          $ref: '#/components/schemas/PlantParams'
        controller:
          $ref: '#/components/schemas/Controller'
        disturbance:
          $ref: '#/components/schemas/Disturbance'
        reference:
          $ref: '#/components/schemas/Reference'
        sensor:
          type: object
          description: Present when the encoder quantizes.
          required: [quantization]
          properties:
            quantization:
              type: number
              description: Encoder resolution, m.
        delay:
          type: integer
          minimum: 1
          description: Input delay, samples; absent when 0.
    SimulationSettings:
      description: The complete settings a simulated dataset was made with (defaults filled in).
      allOf:
        - $ref: '#/components/schemas/ExperimentSettings'
        - type: object
          properties:
            feedforward:
              description: The feedforward applied, when there was one; an inline model is recorded as the string `"given inline"`.
              oneOf:
                - type: object
                  required: [job_id]
                  properties:
                    job_id:
                      type: string
                - type: object
                  required: [model]
                  properties:
                    model:
                      type: string
    PlantParams:
      type: object
      required: [m, c1, c2, alpha]
      properties:
        m:
          type: number
          description: Moving mass, kg.
        c1:
          type: number
          description: Viscous friction at high velocity, N s/m.
        c2:
          type: number
          description: Friction slope at zero velocity, N s/m.
        alpha:
          type: number
          description: Decay rate of the Stribeck term, s/m.
        c1_neg:
          type: number
          description: Viscous friction for negative velocity, N s/m (absent = c1).
        coulomb:
          type: number
          description: Coulomb friction level, N (absent = 0).
        coulomb_eps:
          type: number
          description: Smoothing velocity of the Coulomb term, m/s (absent = 0.001).
        offset:
          type: number
          description: Constant force, N (absent = 0).
        ripple:
          type: object
          required: [amplitude, period]
          properties:
            amplitude:
              type: number
              description: N.
            period:
              type: number
              description: m.
    Controller:
      type: object
      description: |
        The controller as run: `num`/`den` (C(z) on r - y, descending powers of z) or
        `c_r`/`c_y` (powers of z^-1), with `saturation` and `gain` when set.
      properties:
        num:
          type: array
          items:
            type: number
        den:
          type: array
          items:
            type: number
        c_r:
          $ref: '#/components/schemas/TransferFunction'
          description: C_r, coefficients in ascending powers of z^-1.
        c_y:
          $ref: '#/components/schemas/TransferFunction'
          description: C_y, coefficients in ascending powers of z^-1.
        saturation:
          type: number
        gain:
          type: number
    TransferFunction:
      type: object
      description: num/den coefficient lists (descending powers of z unless said otherwise).
      required: [num, den]
      properties:
        num:
          type: array
          items:
            type: number
        den:
          type: array
          items:
            type: number
    Disturbance:
      type: object
      required: [num, den, sigma]
      properties:
        num:
          type: array
          items:
            type: number
        den:
          type: array
          items:
            type: number
        sigma:
          type: number
          description: Standard deviation of nu, N.
    Reference:
      oneOf:
        - $ref: '#/components/schemas/PlannedReference'
        - $ref: '#/components/schemas/SampledReference'
    PlannedReference:
      type: object
      required: [segments, vmax, amax, jmax, smax]
      properties:
        segments:
          type: array
          items:
            $ref: '#/components/schemas/Segment'
        vmax:
          type: number
          description: m/s.
        amax:
          type: number
          description: m/s^2.
        jmax:
          type: number
          description: m/s^3.
        smax:
          type: number
          description: m/s^4.
    SampledReference:
      type: object
      required: [samples]
      properties:
        samples:
          type: array
          description: r(1..N), m.
          items:
            type: number
    Segment:
      oneOf:
        - type: object
          required: [dwell]
          properties:
            dwell:
              type: number
              description: s.
        - type: object
          required: [move]
          properties:
            move:
              type: number
              description: m.
    # ---------------------------------------------------------------- models
    ModelDocument:
      type: object
      description: |
        The feedforward model `ivnn.feedforward.v1`, self-describing: the input is the delay
        line `[x(k), x(k-1), ..., x(k-lags)]` of the signal x (m), multiplied by
        `input_transform`, then the layers `h = act(W h + b)` in order; the last layer's
        single output is the feedforward, N. `ivnn.feedforward.v2` (written only for
        physics-guided models) adds `physics`, whose theta^T b(x) is added to the output.
        `delay` (either format, written only when > 0): the force to apply at sample k is the
        output on the delay line ending at x(k + delay).
      required: [format, ts, lags, input_transform, layers]
      properties:
        format:
          type: string
          enum: [ivnn.feedforward.v1, ivnn.feedforward.v2]
        physics:
          $ref: '#/components/schemas/Physics'
        delay:
          type: integer
          minimum: 1
          maximum: 100
          description: Input delay d, samples; absent means 0. The feedforward at k reads x up to k + d.
        ts:
          type: number
          description: Sample time the model was trained at, s.
        lags:
          type: integer
          minimum: 0
          description: Lags p of the delay line.
        input_transform:
          type: array
          description: '(p+1) x (p+1) matrix, row-major; the derivative basis `[x, dx, d2x]` by default.'
          items:
            type: array
            items:
              type: number
        layers:
          type: array
          minItems: 1
          items:
            $ref: '#/components/schemas/Layer'
    Layer:
      type: object
      required: [weights, bias, activation]
      properties:
        weights:
          type: array
          description: n_out rows of n_in weights; `weights[i][j]` from input j to neuron i.
          items:
            type: array
            items:
              type: number
        bias:
          type: array
          description: One bias per neuron.
          items:
            type: number
        activation:
          type: string
          enum: [tanh, linear]
          description: '`tanh` for hidden layers, `linear` for the output layer.'
    ModelDocumentInput:
      type: object
      description: |
        A model document (see `ModelDocument`). The last layer must be `linear` with one
        neuron, hidden layers `tanh`; every row of a layer's weights has as many entries as
        the layer has inputs (`lags + 1` for the first); all values finite.
      additionalProperties: false
      required: [format, ts, lags, input_transform, layers]
      properties:
        format:
          type: string
          enum: [ivnn.feedforward.v1, ivnn.feedforward.v2]
        physics:
          $ref: '#/components/schemas/Physics'
          description: v2 only.
        delay:
          type: integer
          minimum: 0
          maximum: 100
          default: 0
          description: Input delay d, samples (see `ModelDocument`).
        ts:
          type: number
          exclusiveMinimum: 0
          description: Sample time, s.
        lags:
          type: integer
          minimum: 0
          maximum: 64
        input_transform:
          type: array
          items:
            type: array
            items:
              type: number
        layers:
          type: array
          minItems: 1
          items:
            $ref: '#/components/schemas/LayerInput'
    LayerInput:
      type: object
      additionalProperties: false
      required: [weights, bias, activation]
      properties:
        weights:
          type: array
          minItems: 1
          items:
            type: array
            items:
              type: number
        bias:
          type: array
          items:
            type: number
        activation:
          type: string
          enum: [tanh, linear]
    EvaluateRequest:
      type: object
      description: Exactly one of `job_id` and `model`, plus the reference.
      additionalProperties: false
      required: [r]
      # Exactly one of the two, written so that generators keep the object type.
      if:
        required: [job_id]
      then:
        not:
          required: [model]
      else:
        required: [model]
      properties:
        job_id:
          type: string
          description: A succeeded job whose model is evaluated.
        model:
          $ref: '#/components/schemas/ModelDocumentInput'
        r:
          type: array
          minItems: 1
          maxItems: 10000000
          description: Reference samples r(1..N), m.
          items:
            type: number
    EvaluateResponse:
      type: object
      required: [f]
      properties:
        f:
          type: array
          description: Feedforward F(r), N, at samples 0 .. len(r) - delay - 1 (f[k] from r up to k + delay).
          items:
            type: number
    # ---------------------------------------------------------------- jobs
    JobRequest:
      type: object
      description: A training job. Exactly one of `dataset_id` and `simulation`.
      additionalProperties: false
      required: [criterion]
      # Exactly one of the two, written so that generators keep the object type.
      if:
        required: [dataset_id]
      then:
        not:
          required: [simulation]
      else:
        required: [simulation]
      properties:
        dataset_id:
          type: string
          description: The training dataset (u, y; r for IV with reference instruments).
        simulation:
          $ref: '#/components/schemas/SimulationRequest'
          description: An inline simulation, run and stored as a dataset first; the job's `dataset_id` is then the new dataset.
        criterion:
          type: string
          enum: [ls, iv, auto]
          description: '`ls`: sum_k (u(k) - F(y(k)))^2. `iv`: || Z^T (u - F(y)) ||^2 with instruments Z. `auto` (recommended): a physics-guided model, eps by scan and theta in closed form (IV with b(r) when r is recorded, LS otherwise), the network started small, then LM on LS + orthogonal penalty (lambda 1) + ridge (mu 1e-4), at most 400 iterations; `metrics.method` records the steps.'
        instruments:
          $ref: '#/components/schemas/InstrumentsInput'
        model:
          $ref: '#/components/schemas/ModelArchitecture'
        init:
          $ref: '#/components/schemas/InitInput'
        optimizer:
          $ref: '#/components/schemas/OptimizerOptions'
        test_dataset_id:
          type: string
          description: A dataset for the metric `test_residual_norm` = || u_test - F(y_test) ||_2 (N).
        reference_model:
          $ref: '#/components/schemas/ModelRefInput'
          description: A model with as many parameters as the trained one, for the metric `parameter_distance` = || phi - phi_ref ||_2.
        preprocess:
          type: string
          enum: [average]
          description: |
            `average`: train on the sample-wise mean of the dataset's experiments, which must repeat one
            reference (at least 2, equal lengths, r equal to 1e-12; simulated repetitions do): the noise
            variance falls by P. `auto` averages repetitions by itself and sets its ridge from their spread.
        delay:
          type: integer
          minimum: 0
          maximum: 100
          default: 0
          description: |
            Input delay d, samples: u(k) is explained by y up to k + d (a log's computation, hold,
            drive and sensor latency). Each experiment is aligned before training, u(k) paired with
            y(k + d) and r(k + d); it loses its last d samples, and no delay line crosses from one
            experiment into the next. Every criterion applies unchanged to the aligned data. The
            model document records `delay`; evaluation, tracking metrics and the residual metrics
            (`test_residual_norm`, `validation_residual_rms`) apply it.
        validation:
          type: object
          description: |
            Hold out data for `metrics.validation_residual_rms`, not trained on. One experiment:
            its last round(fraction * N) samples. P >= 2 experiments: the last round(fraction * P)
            experiments (at least 1, at most P - 1). The held-out part starts its own delay line
            (none crosses the cut). Nothing is held out unless asked. Not with `validation_dataset_id`.
          additionalProperties: false
          required: [fraction]
          properties:
            fraction:
              type: number
              exclusiveMinimum: 0
              exclusiveMaximum: 1
        validation_dataset_id:
          type: string
          description: Another dataset (same ts, u and y) for `metrics.validation_residual_rms`. Not with `validation`.
        regularization:
          type: object
          description: Penalties of a physics-guided model's objective (auto, init physics, model.physics, or a physics-guided init model only). Default for `auto` orthogonal 1, ridge 1e-4; otherwise 0.
          additionalProperties: false
          properties:
            orthogonal:
              type: number
              minimum: 0
              default: 0
              description: lambda of lambda || P_B NN(y) ||^2 (the network's output projected on the physical basis).
            ridge:
              type: number
              minimum: 0
              default: 0
              description: mu of mu || phi - phi_start ||^2.
    InstrumentsInput:
      type: object
      description: Instrument choice; only for `criterion` `iv`.
      additionalProperties: false
      properties:
        kind:
          type: string
          enum: [reference_lags, dataset_output_lags, reference_jacobian, cross_experiment]
          default: reference_lags
          description: |
            `cross_experiment`: for a dataset of P >= 2 repetitions of one reference, z(k) of
            experiment i = dF/dphi on the mean of the *other* experiments' y, at the current
            parameters (recomputed in 5 rounds), 2SLS-weighted by (Z^T Z)^(-1/2).
            `reference_lags` (the paper's): z(k) = [r(k), ..., r(k-L+1)].
            `dataset_output_lags`: the same lags of y of another dataset recorded with the same
            reference (`dataset_id`, same length). `reference_jacobian`: z(k) = dF/dphi on the
            noise-free reference at the initial parameters (L = number of parameters).
        dataset_id:
          type: string
          description: For `dataset_output_lags` only (required there).
        lags:
          type: integer
          minimum: 1
          maximum: 10000
          description: Number of lags L; default the number of parameters. Not for `reference_jacobian`.
        constant:
          type: boolean
          default: false
          description: Adds a column of ones (penalizes an output offset).
    ModelArchitecture:
      type: object
      description: Network architecture for random initialization (must match the init model when `init` gives one).
      additionalProperties: false
      properties:
        lags:
          type: integer
          minimum: 0
          maximum: 64
          default: 2
          description: Lags p of the delay line.
        hidden:
          type: array
          default: [10, 10]
          description: Sizes of the tanh hidden layers (default 161 parameters in total).
          items:
            type: integer
            minimum: 1
        input_transform:
          description: '`"derivative"` (default: rows [1,0,0], [1,-1,0]/ts, [1,-2,1]/ts^2) or an explicit (lags+1) x (lags+1) matrix.'
          oneOf:
            - type: string
              enum: [derivative]
            - type: array
              items:
                type: array
                items:
                  type: number
        physics:
          type: object
          description: A physical part theta^T b(x) beside the network; the job starts from the physics start (init physics).
          additionalProperties: false
          required: [basis]
          properties:
            basis:
              $ref: '#/components/schemas/PhysicsBasis'
            eps:
              type: number
              exclusiveMinimum: 0
              description: Smoothing of sign_dx = tanh(dx/eps), m/s; chosen by a scan of the closed-form residual when absent. Only with sign_dx.
            closed_form:
              type: string
              enum: [ls, iv]
              description: How theta is fitted in closed form at the physics start. `ls` is linear LS on b(y), biased by the noise in y under feedback. `iv` is linear IV with instruments b(r), which is consistent in closed loop and needs r in the dataset. When absent, `iv` is used where the dataset records r and `ls` otherwise.
            network:
              type: boolean
              default: true
              description: Whether a network is trained beside the physics. `false` keeps the closed-form physical model alone, with the network's output layer zero and no LM run; it needs criterion `ls`.
    PhysicsBasis:
      type: array
      minItems: 1
      description: 'Basis functions of the delay line: `x` (m), `dx` = (x(k)-x(k-1))/ts, `d2x` = (x(k)-2x(k-1)+x(k-2))/ts^2, `sign_dx` = tanh(dx/eps), `one`; each at most once, within the lags.'
      items:
        type: string
        enum: [x, dx, d2x, sign_dx, one]
    Physics:
      type: object
      description: The physical part of an `ivnn.feedforward.v2` document; the feedforward is theta^T b(x) plus the network's output.
      additionalProperties: false
      required: [basis, weights]
      properties:
        basis:
          $ref: '#/components/schemas/PhysicsBasis'
        eps:
          type: number
          exclusiveMinimum: 0
          description: Smoothing of sign_dx, m/s (present exactly when the basis has sign_dx).
        weights:
          type: array
          description: theta, one per basis function.
          items:
            type: number
    InitInput:
      description: 'Where training starts. Default: `{"kind": "random", "seed": 0}`.'
      oneOf:
        - $ref: '#/components/schemas/InitRandom'
        - $ref: '#/components/schemas/InitPhysics'
        - $ref: '#/components/schemas/InitJob'
        - $ref: '#/components/schemas/InitWeights'
      discriminator:
        propertyName: kind
        mapping:
          random: '#/components/schemas/InitRandom'
          physics: '#/components/schemas/InitPhysics'
          job: '#/components/schemas/InitJob'
          weights: '#/components/schemas/InitWeights'
    InitRandom:
      type: object
      description: Seeded Glorot-uniform initialization.
      additionalProperties: false
      required: [kind]
      properties:
        kind:
          type: string
          const: random
        seed:
          type: integer
          minimum: 0
          maximum: 18446744073709551615
          default: 0
        restarts:
          type: integer
          minimum: 1
          maximum: 64
          default: 1
          description: Seeds tried, `seed .. seed + restarts - 1`; each is trained 100 LM iterations (at most `max_iterations`) with the job's criterion and the lowest cost is continued to `max_iterations`. Not with a physics-guided start (`auto`, `model.physics`).
    InitPhysics:
      type: object
      description: >-
        Physics-guided start (the basis of model.physics, default [d2x, dx, sign_dx]); Glorot network from the seed with its output layer scaled by 0.01, theta in closed form. `auto` turns a random init into this. An `ls` job from this start without `regularization` runs the ridge continuation (orthogonal 1, ridge 1e-6, 1e-8, 0, 0 in four equal shares of `max_iterations`, each stage anchored where the last ended; without `optimizer` 6000 iterations): the noiseless fit of docs/estimators.md section 4.
      additionalProperties: false
      required: [kind]
      properties:
        kind:
          type: string
          const: physics
        seed:
          type: integer
          minimum: 0
          maximum: 18446744073709551615
          default: 0
    InitJob:
      type: object
      description: Start from the result model of an earlier succeeded job.
      additionalProperties: false
      required: [kind, job_id]
      properties:
        kind:
          type: string
          const: job
        job_id:
          type: string
    InitWeights:
      type: object
      description: Start from the given model.
      additionalProperties: false
      required: [kind, model]
      properties:
        kind:
          type: string
          const: weights
        model:
          $ref: '#/components/schemas/ModelDocumentInput'
    OptimizerOptions:
      type: object
      description: Levenberg–Marquardt stopping rules; all tolerances relative.
      additionalProperties: false
      properties:
        max_iterations:
          type: integer
          minimum: 0
          maximum: 100000
          default: 1000
          description: Most iterations (Jacobian evaluations).
        ftol:
          type: number
          minimum: 0
          default: 1.0e-12
          description: Stop when the actual and predicted relative cost decreases are below this.
        xtol:
          type: number
          minimum: 0
          default: 1.0e-12
          description: Stop when the scaled step is below xtol times the scaled parameter norm.
        gtol:
          type: number
          minimum: 0
          default: 1.0e-12
          description: Stop when the largest cosine between the residual and a Jacobian column is below this.
        stall_window:
          type: integer
          minimum: 0
          maximum: 100000
          default: 0
          description: Iterations w the stall rule looks back over; 0 (the default) turns it off.
        stall_tolerance:
          type: number
          minimum: 0
          maximum: 1
          default: 0
          description: 'Stall rule: stop (termination `stalled`) after the k-th iteration of a stage when the cost''s decrease over the last `stall_window` = w iterations is at most this fraction of its decrease since the stage''s first iteration, c[k-w] - c[k] <= stall_tolerance (c[1] - c[k]), tested from k = w + 1 on. Relative to the progress made, not to the cost: a steady decrease is not a stall (until k is about w / stall_tolerance). 0 (the default) turns it off; docs/mathematics.md.'
    Job:
      type: object
      required: [id, status, criterion, dataset_id, attempt, created_at, started_at, finished_at, progress, cancel_requested, links]
      properties:
        id:
          type: string
          description: Opaque id.
          examples: [job_9a8b7c6d5e4f40312a1b0c9d8e7f6a5b]
        status:
          type: string
          enum: [queued, running, succeeded, failed, cancelled]
        criterion:
          type: string
          enum: [ls, iv, auto]
        dataset_id:
          type: string
          description: The training dataset (the stored inline simulation, when the job was submitted with one).
        attempt:
          type: integer
          minimum: 0
          description: How many times a worker has started it. A job interrupted by a restart or a crash runs again and continues from its last checkpoint (`--checkpoint-seconds`), ending exactly where an uninterrupted run would (on the same build and machine; faer picks its SIMD kernels at run time).
        created_at:
          type: string
          format: date-time
        started_at:
          type: [string, 'null']
          format: date-time
          description: When the current attempt started; null until a worker takes the job.
        finished_at:
          type: [string, 'null']
          format: date-time
          description: When it reached a final state; null before.
        progress:
          $ref: '#/components/schemas/JobProgress'
        error:
          type: string
          description: Why it failed; omitted unless the job failed.
        cancel_requested:
          type: boolean
          description: A user asked to cancel it while it ran.
        instance:
          type: string
          description: |
            The service instance (`--instance-name`, default host and process id) whose worker
            claimed the latest attempt; omitted until a worker first claims the job. With
            several instances on one PostgreSQL database, the one that ran it.
        links:
          $ref: '#/components/schemas/JobLinks'
    JobProgress:
      type: object
      required: [iteration, max_iterations, cost]
      properties:
        iteration:
          type: integer
          minimum: 0
          description: Levenberg–Marquardt iterations done.
        max_iterations:
          type: integer
          minimum: 0
          description: The iteration limit.
        cost:
          type: [number, 'null']
          description: Current value of the criterion (N² for LS); null until known.
    JobEvent:
      type: object
      description: One event of a job's event stream, as Server-Sent Events fields.
      required: [event, data]
      properties:
        event:
          type: string
          enum: [progress, end]
        data:
          type: string
          contentMediaType: application/json
          contentSchema:
            $ref: '#/components/schemas/Job'
    JobLinks:
      type: object
      required: [self, events, result]
      properties:
        self:
          type: string
          description: '`/v1/jobs/{id}`.'
        events:
          type: string
          description: '`/v1/jobs/{id}/events`.'
        result:
          type: string
          description: '`/v1/jobs/{id}/result`.'
    JobPage:
      type: object
      required: [items, next_after]
      properties:
        items:
          type: array
          items:
            $ref: '#/components/schemas/Job'
        next_after:
          type: [string, 'null']
          description: Cursor for the next page (`?after=`); null on the last page.
    JobResult:
      type: object
      required: [model, metrics, figures]
      properties:
        model:
          $ref: '#/components/schemas/ModelDocument'
        metrics:
          $ref: '#/components/schemas/JobMetrics'
        figures:
          $ref: '#/components/schemas/JobFigures'
    JobFigures:
      type: object
      description: |
        URLs of the job's SVG figures (`GET /v1/jobs/{id}/figures/{figure}`): `convergence`
        always, `fit` while the training dataset exists, `tracking` when it is simulated.
        The job's code is at `/v1/jobs/{id}/model.c` and `/v1/jobs/{id}/model.py`.
      required: [convergence]
      additionalProperties: false
      properties:
        convergence:
          type: string
          description: '`/v1/jobs/{id}/figures/convergence.svg`: the criterion per iteration.'
        fit:
          type: string
          description: '`/v1/jobs/{id}/figures/fit.svg`: u, F(y) and the residual over time.'
        tracking:
          type: string
          description: '`/v1/jobs/{id}/figures/tracking.svg`: r - y with and without the feedforward.'
    JobMetrics:
      type: object
      description: What a finished job reports. Metrics that do not apply are null.
      required:
        - criterion
        - iterations
        - termination
        - cost_initial
        - cost_final
        - j_ls
        - train_residual_rms
        - j_iv
        - test_residual_norm
        - parameter_distance
        - tracking_error_norm
        - tracking_error_norm_without_feedforward
        - w0_31
        - cost_history
        - training_seconds
      properties:
        criterion:
          type: string
          enum: [ls, iv, auto]
        iterations:
          type: integer
          minimum: 0
          description: Levenberg–Marquardt iterations.
        termination:
          type: string
          enum: [ftol, xtol, gtol, zero_cost, max_iterations, no_progress, cancelled, stalled]
          description: Why the optimizer stopped.
        cost_initial:
          type: number
          description: Criterion value at the initial parameters (N² for LS).
        cost_final:
          type: number
          description: Criterion value at the final parameters (N² for LS).
        j_ls:
          type: number
          description: J_LS = sum_k (u(k) - F(y(k)))^2 over k = p+1..N at the final parameters, N².
        train_residual_rms:
          type: number
          description: sqrt(J_LS / (N - p)), N.
        j_iv:
          type: [number, 'null']
          description: '|| Z^T (u - F(y)) ||^2 with the job''s instruments (reference lags for LS jobs); null when the dataset has no r.'
        test_residual_norm:
          type: [number, 'null']
          description: '|| u_test - F(y_test) ||_2, N (with the model''s delay applied); null without `test_dataset_id`.'
        validation_residual_rms:
          type: number
          description: 'rms of u - F(y) over the held-out samples (`validation` or `validation_dataset_id`), N, with the trained model and its delay; absent without held-out data.'
        parameter_distance:
          type: [number, 'null']
          description: '|| phi - phi_ref ||_2; null without `reference_model`.'
        tracking_error_norm:
          type: [number, 'null']
          description: '|| r - y ||_2 of the noiseless closed loop with the learned feedforward, m; null unless the dataset was simulated (or the loop is unstable with it).'
        tracking_error_norm_without_feedforward:
          type: [number, 'null']
          description: The same without feedforward, m.
        w0_31:
          type: [number, 'null']
          description: First-layer weight W0(3,1) (the paper's Fig. 4); null when the first layer has fewer than 3 neurons.
        cost_history:
          type: array
          description: Criterion value after each iteration.
          items:
            type: number
        training_seconds:
          type: number
          minimum: 0
          description: Wall-clock training time, s (over all attempts, up to the last checkpoint of each interrupted one).
        method:
          type: object
          description: Physics-guided and `auto` jobs only. What the job did, step by step, and what the data did not allow it to correct.
          required: [steps, limitations]
          properties:
            steps:
              type: array
              items:
                type: object
                required: [step, criterion, iterations, cost]
                properties:
                  step:
                    type: string
                    enum: [average, noise_variance, eps_scan, physics_closed_form, joint_lm, continuation_lm]
                    description: |
                      `average`: the repetitions averaged (`iterations` = P, `cost` 0);
                      `noise_variance`: sigma_d^2 from their spread, or on one experiment its
                      bound from the physics fit's residual (`cost`, N^2); `eps_scan`;
                      `physics_closed_form` (criterion `ls` or `iv`; a physics-only job,
                      `model.physics.network: false`, ends here); `joint_lm`; `continuation_lm`
                      (an `ls` job from a physics start without `regularization`: the ridge
                      continuation).
                  criterion:
                    type: string
                    description: '`ls`, `iv`, `mean`, `repetition_spread`, `physics_residual`, or the joint objective `ls+orthogonal+ridge` (the terms used).'
                  iterations:
                    type: integer
                    minimum: 0
                    description: LM iterations; eps candidates for the scan; repetitions for `average` and `noise_variance`; 0 for a closed form.
                  cost:
                    type: [number, 'null']
                    description: The step's final cost, N^2 (the noise variance for `noise_variance`).
            limitations:
              type: array
              items:
                type: string
    # ---------------------------------------------------------------- studies
    StudyRequest:
      type: object
      description: |
        A Monte-Carlo consistency study; every field is optional and defaults to the paper's
        setting. At most 10 000 runs (`sigmas` x `realizations` x `criteria`) and 1e7 simulated
        samples (datasets x samples x `repetitions`).
      additionalProperties: false
      properties:
        sigmas:
          type: array
          minItems: 1
          default: [0, 0.001, 0.002, 0.003, 0.004, 0.005, 0.006, 0.007, 0.008, 0.009, 0.01]
          description: Noise levels, the standard deviation of nu, N.
          items:
            type: number
            minimum: 0
        realizations:
          type: integer
          minimum: 1
          maximum: 10000
          default: 20
          description: Noise realizations per level.
        criteria:
          type: array
          minItems: 1
          default: [ls, iv]
          description: |
            The estimators compared; every realization is trained with each. `ls` and `iv`
            are the paper's (IV with `instruments`); `ls_averaged` is LS on the average of
            the repetitions (`preprocess: average`) and `iv_cross` IV with instruments from
            the other repetitions (`cross_experiment`), both needing `repetitions` >= 2;
            `auto` is the service's recipe, always from its own physics start;
            `physics_ls` and `physics_iv` are the closed-form physical model alone (basis
            [d2x, dx, sign_dx], eps by scan), theta by LS on b(y) or by IV with b(r).
          items:
            $ref: '#/components/schemas/StudyEstimator'
        start:
          type: string
          enum: [phi0, random]
          default: phi0
          description: |
            Where each run starts: at the noiseless fit phi0 (the paper's setup), or from the
            study's seeded random init, as a user without noiseless data starts.
        repetitions:
          type: integer
          minimum: 1
          maximum: 64
          default: 1
          description: |
            Repetitions of the experiment in each realization's dataset (the same reference
            from rest, independent noise); the noiseless test set is one experiment.
        seed:
          type: integer
          minimum: 0
          maximum: 18446744073709551615
          default: 1
          description: The seed every other seed derives from (phi0's init and each realization's noise).
        simulation:
          $ref: '#/components/schemas/ExperimentInput'
          description: The experiment. Its `seed` and `disturbance.sigma` are ignored (set per run).
        model:
          $ref: '#/components/schemas/StudyModelInput'
        optimizer:
          $ref: '#/components/schemas/OptimizerOptions'
          description: Optimizer of each run from phi0 (default `max_iterations` 100, the stall rule off; `stall_window` 10 with `stall_tolerance` 0.01 ends IV's runs after about 32 iterations, at the price of a different table, docs/mathematics.md).
          default:
            max_iterations: 100
            ftol: 1.0e-12
            xtol: 1.0e-12
            gtol: 1.0e-12
            stall_window: 0
            stall_tolerance: 0
        phi0_optimizer:
          $ref: '#/components/schemas/OptimizerOptions'
          description: Optimizer of the noiseless fit phi0 (default `max_iterations` 3000).
          default:
            max_iterations: 3000
            ftol: 1.0e-12
            xtol: 1.0e-12
            gtol: 1.0e-12
            stall_window: 0
            stall_tolerance: 0
        instruments:
          $ref: '#/components/schemas/StudyInstrumentsInput'
    StudyEstimator:
      type: string
      enum: [ls, iv, ls_averaged, iv_cross, auto, physics_ls, physics_iv]
      description: What a study run trains (see `StudyRequest.criteria`).
    StudyInstrumentsInput:
      type: object
      description: |
        Instruments of the study's IV runs (those of `InstrumentsInput` without
        `dataset_output_lags`, which needs a dataset per run).
      additionalProperties: false
      properties:
        kind:
          type: string
          enum: [reference_lags, reference_jacobian]
          default: reference_lags
          description: |
            `reference_lags` (the paper's): z(k) = [r(k), ..., r(k-L+1)].
            `reference_jacobian`: z(k) = dF/dphi on the noise-free reference at the initial
            parameters (L = number of parameters).
        dataset_id:
          type: string
          description: Not used by studies (accepted for symmetry with `InstrumentsInput`, and ignored).
        lags:
          type: integer
          minimum: 1
          maximum: 10000
          description: Number of lags L; default the number of parameters. Not for `reference_jacobian`.
        constant:
          type: boolean
          default: false
          description: Adds a column of ones (penalizes an output offset).
    StudyModelInput:
      type: object
      description: Network architecture of every run (derivative input transform).
      additionalProperties: false
      properties:
        lags:
          type: integer
          minimum: 0
          maximum: 64
          default: 2
          description: Lags p of the delay line.
        hidden:
          type: array
          default: [10, 10]
          description: Sizes of the tanh hidden layers.
          items:
            type: integer
            minimum: 1
    Study:
      type: object
      required: [id, status, progress, phi0_job_id, test_dataset_id, created_at, spec, rows, summary, figures]
      properties:
        id:
          type: string
          description: Opaque id.
          examples: [study_3c1d2e4f5a6b47c8a9b0c1d2e3f4a5b6]
        status:
          type: string
          enum: [queued, running, succeeded, failed, cancelled]
          description: |
            `queued` until a job has started, `running` until every job has ended, then
            `succeeded` when every job succeeded and `failed` otherwise (also as soon as phi0
            failed); `cancelled` once the study was cancelled.
        progress:
          $ref: '#/components/schemas/StudyProgress'
        phi0_job_id:
          type: string
          description: The noiseless fit every run is compared with (and, with `start` phi0, starts from).
        test_dataset_id:
          type: string
          description: The noiseless dataset (phi0's training data, every run's test data).
        created_at:
          type: string
          format: date-time
        spec:
          $ref: '#/components/schemas/StudySettings'
        rows:
          type: array
          description: One row per run, ordered by sigma, then realization, then criterion.
          items:
            $ref: '#/components/schemas/StudyRow'
        summary:
          type: array
          description: One entry per (sigma, criterion, metric), in that order.
          items:
            $ref: '#/components/schemas/StudySummary'
        figures:
          $ref: '#/components/schemas/StudyFigures'
    StudyProgress:
      type: object
      required: [done, total]
      properties:
        done:
          type: integer
          minimum: 0
          description: Jobs that have ended (succeeded, failed or cancelled).
        total:
          type: integer
          minimum: 0
          description: The study's jobs, phi0 included (runs + 1).
    StudySettings:
      type: object
      description: The study request with every default filled in.
      required: [sigmas, realizations, criteria, start, repetitions, seed, simulation, model, optimizer, phi0_optimizer, instruments]
      properties:
        sigmas:
          type: array
          description: Noise levels, N.
          items:
            type: number
        realizations:
          type: integer
          minimum: 1
        criteria:
          type: array
          items:
            $ref: '#/components/schemas/StudyEstimator'
        start:
          type: string
          enum: [phi0, random]
        repetitions:
          type: integer
          minimum: 1
        seed:
          type: integer
          minimum: 0
        simulation:
          $ref: '#/components/schemas/ExperimentSettings'
        model:
          type: object
          required: [lags, hidden]
          properties:
            lags:
              type: integer
              minimum: 0
            hidden:
              type: array
              items:
                type: integer
                minimum: 1
        optimizer:
          $ref: '#/components/schemas/OptimizerSettings'
        phi0_optimizer:
          $ref: '#/components/schemas/OptimizerSettings'
        instruments:
          type: object
          required: [kind, constant]
          properties:
            kind:
              type: string
              enum: [reference_lags, reference_jacobian]
            lags:
              type: integer
              minimum: 1
              description: Omitted when the default (the number of parameters) is used.
            constant:
              type: boolean
    OptimizerSettings:
      type: object
      description: Levenberg–Marquardt stopping rules as used (see `OptimizerOptions`).
      required: [max_iterations, ftol, xtol, gtol]
      properties:
        max_iterations:
          type: integer
          minimum: 0
        ftol:
          type: number
          minimum: 0
        xtol:
          type: number
          minimum: 0
        gtol:
          type: number
          minimum: 0
        stall_window:
          type: integer
          minimum: 0
          description: Absent from studies stored before the stall rule existed (the rule off).
        stall_tolerance:
          type: number
          minimum: 0
          maximum: 1
          description: Absent from studies stored before the stall rule existed (the rule off).
    StudyRow:
      type: object
      description: One run. The metrics are null until its job has succeeded (see `JobMetrics`).
      required: [sigma, realization, criterion, job_id, status, w0_31, parameter_distance, test_residual_norm, tracking_error_norm, iterations, seconds]
      properties:
        sigma:
          type: number
          minimum: 0
          description: Noise level, N.
        realization:
          type: integer
          minimum: 0
          description: Realization, 0-based.
        criterion:
          $ref: '#/components/schemas/StudyEstimator'
        job_id:
          type: [string, 'null']
          description: The job that runs it.
        status:
          type: string
          enum: [queued, running, succeeded, failed, cancelled]
          description: The job's status.
        w0_31:
          type: [number, 'null']
          description: First-layer weight W0(3,1) of the trained network; null when the first layer has fewer than 3 neurons.
        parameter_distance:
          type: [number, 'null']
          description: '|| phi - phi0 ||_2.'
        test_residual_norm:
          type: [number, 'null']
          description: '|| u0 - F(y0) ||_2 on the noiseless data, N.'
        tracking_error_norm:
          type: [number, 'null']
          description: '|| r - y ||_2 of the noiseless closed loop with the learned feedforward, m.'
        iterations:
          type: [integer, 'null']
          minimum: 0
          description: Levenberg–Marquardt iterations.
        seconds:
          type: [number, 'null']
          minimum: 0
          description: Training time of the run, s.
    StudySummary:
      type: object
      description: Statistics of one metric over the rows of one (sigma, criterion) that have a value.
      required: [sigma, criterion, metric, n, mean, std, median]
      properties:
        sigma:
          type: number
          minimum: 0
          description: Noise level, N.
        criterion:
          $ref: '#/components/schemas/StudyEstimator'
        metric:
          type: string
          enum: [w0_31, parameter_distance, test_residual_norm, tracking_error_norm, iterations, seconds]
          description: The `StudyRow` field summarized.
        n:
          type: integer
          minimum: 0
          description: Rows with a value.
        mean:
          type: [number, 'null']
          description: Mean; null when n = 0.
        std:
          type: [number, 'null']
          minimum: 0
          description: Sample standard deviation (n - 1 in the denominator); null when n < 2.
        median:
          type: [number, 'null']
          description: Median; null when n = 0.
    StudyFigures:
      type: object
      description: URLs of the study's SVG figures (`GET /v1/studies/{id}/figures/{figure}`).
      required: [parameter, test_residual, tracking]
      properties:
        parameter:
          type: string
          description: '`/v1/studies/{id}/figures/parameter.svg`: W0(3,1) against sigma.'
        test_residual:
          type: string
          description: '`/v1/studies/{id}/figures/test_residual.svg`: test residual against sigma, N.'
        tracking:
          type: string
          description: '`/v1/studies/{id}/figures/tracking.svg`: tracking error against sigma, m.'
