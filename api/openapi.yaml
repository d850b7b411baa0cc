openapi: 3.1.0
info:
  title: motion-design
  version: 0.1.0
  summary: Smooth, energy-minimizing rigid-body motions through key poses.
  description: |
    A rigid body with feature points moves through key poses at given times;
    the service computes the motion that minimizes `e2 * E2 + e1 * E1` (seed,
    "Variational motion design") by a Riemannian Newton method and samples it.

    The job and result documents are exactly those of `motion-design solve`.

    Conventions:
    - A pose maps a body point `x0` to `R x0 + translation`.
    - Quaternions are `{"w", "x", "y", "z"}` with named fields. A norm within
      1e-3 of 1 (a quaternion rounded to 4 digits) is normalized, and the
      result's `warnings` says so; further off is an error. Rotation matrices
      likewise, replaced by the nearest rotation.
    - `null` for an optional member means the member is absent; only
      `solver.time_limit_ms: null` means something else ("no limit").
    - `velocity` and `acceleration` are those of the body frame's origin;
      `angular_velocity` and `angular_acceleration` are in the fixed (world)
      frame; all in the job's units of length and time.

    Every error is `application/problem+json` (RFC 9457). A route that exists
    but not with the method used answers 405 with an `Allow` header; an unknown
    route answers 404. A 500 means a bug.

    Connections: a response after which the server closes the connection
    (a body it did not read to its end: 413, 415, 408, ...) says
    `Connection: close`. A connection from an address that already holds
    `--max-connections-per-ip` connections is answered 429
    (`too-many-connections`) and closed. At the connection cap the
    connection that has waited longest for a request head is closed to
    make room, and a head arriving slower than `--min-header-rate` bytes a
    second is closed.

    A result document is streamed (`Transfer-Encoding: chunked`) as it is
    written.
  license:
    name: MIT OR Apache-2.0
servers:
  - url: http://127.0.0.1:8080
# With `--api-token` set every /v1 route needs `Authorization: Bearer`;
# unset, the API is open (for a trusted network only).
security:
  - bearer: []
  - {}
tags:
  - name: motions
    description: Solving jobs.
  - name: operations
    description: Health, readiness, metrics and this document.
  - name: viewer
    description: The viewer in the browser at `/`, and what it reads besides the jobs.
paths:
  /v1/motions:
    post:
      tags: [motions]
      operationId: solveMotion
      summary: Solve a job now and answer with its result.
      description: |
        The job goes through the bounded solver pool like any other. If the
        client disconnects, the job is cancelled. Its time limit is its own
        `solver.time_limit_ms`, capped by the server's maximum.

        The answer is the document the job's `output.format` names (the
        result, or its glTF animation) unless `Accept` prefers another:
        `application/json`, `model/gltf+json` or `image/svg+xml` (a picture
        of the motion). `*/*` or no `Accept` at all takes `output.format`.
      requestBody:
        $ref: '#/components/requestBodies/Job'
      responses:
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          $ref: '#/components/responses/Motion'
        '400':
          $ref: '#/components/responses/Malformed'
        '406':
          $ref: '#/components/responses/NotAcceptable'
        '408':
          $ref: '#/components/responses/BodyTimedOut'
        '413':
          $ref: '#/components/responses/TooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/InvalidJob'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/jobs:
    post:
      tags: [motions]
      operationId: submitJob
      summary: Queue a job; poll it at the returned Location.
      requestBody:
        $ref: '#/components/requestBodies/Job'
      responses:
        '401':
          $ref: '#/components/responses/Unauthorized'
        '202':
          description: The job is queued.
          headers:
            Location:
              description: Where to poll the job, `/v1/jobs/{id}`.
              schema:
                type: string
            x-request-id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Job'
        '400':
          $ref: '#/components/responses/Malformed'
        '408':
          $ref: '#/components/responses/BodyTimedOut'
        '413':
          $ref: '#/components/responses/TooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/InvalidJob'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/jobs/{id}:
    parameters:
      - $ref: '#/components/parameters/JobId'
    get:
      tags: [motions]
      operationId: getJob
      summary: A job's status, progress while running, result when done.
      responses:
        '401':
          $ref: '#/components/responses/Unauthorized'
        '503':
          $ref: '#/components/responses/Unavailable'
        '200':
          description: The job.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Job'
        '404':
          $ref: '#/components/responses/JobNotFound'
    delete:
      tags: [motions]
      operationId: deleteJob
      summary: Forget a job, cancelling it first if it has not finished.
      description: |
        The job is cancelled if it is queued or running (its solver stops
        within milliseconds, in any phase) and forgotten at once: from then on its id
        answers 404. To stop a job and still read it, use
        `POST /v1/jobs/{id}/cancel`.
      responses:
        '401':
          $ref: '#/components/responses/Unauthorized'
        '503':
          $ref: '#/components/responses/Unavailable'
        '204':
          description: The job is gone.
        '404':
          $ref: '#/components/responses/JobNotFound'
  /v1/jobs/{id}/cancel:
    parameters:
      - $ref: '#/components/parameters/JobId'
    post:
      tags: [motions]
      operationId: cancelJob
      summary: Cancel a queued or running job; it stays readable.
      description: |
        A queued job reads `cancelled` at once. A running job's solver stops
        within milliseconds, in any phase; the job then reads `cancelled`,
        with the finest grid's motion solved before the stop as its `result`
        (see `solver.time_limit_ms`). Both answer 202 with the job as
        it reads now. A job that had already finished is left as it is (200).
      responses:
        '401':
          $ref: '#/components/responses/Unauthorized'
        '503':
          $ref: '#/components/responses/Unavailable'
        '200':
          description: The job had already finished; nothing changed.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Job'
        '202':
          description: The job is cancelled, or its solver has been asked to stop.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Job'
        '404':
          $ref: '#/components/responses/JobNotFound'
  /v1/jobs/{id}/result:
    parameters:
      - $ref: '#/components/parameters/JobId'
    get:
      tags: [motions]
      operationId: getJobResult
      summary: A finished job's motion as a document of its own.
      description: |
        The document of the job's `output.format` (as in the job's `result`),
        or another if `Accept` prefers it, as for `POST /v1/motions`. A job
        cancelled mid-run answers with its best motion so far.
      responses:
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          $ref: '#/components/responses/Motion'
        '404':
          $ref: '#/components/responses/JobNotFound'
        '406':
          $ref: '#/components/responses/NotAcceptable'
        '409':
          $ref: '#/components/responses/NoMotionYet'
        '422':
          $ref: '#/components/responses/InvalidJob'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/jobs/{id}/plot.svg:
    parameters:
      - $ref: '#/components/parameters/JobId'
    get:
      tags: [motions]
      operationId: getJobPlot
      summary: A picture of a finished job's motion.
      description: |
        The body at every key pose and at a few poses between, the
        barycenter path, the path of the feature point `output.plot_point`
        (default the first) and the plain cubic spline through that point's
        key positions; an oblique 3D view with axes, a legend and the
        energies in the caption.
      responses:
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          description: The picture.
          content:
            image/svg+xml:
              schema:
                type: string
        '404':
          $ref: '#/components/responses/JobNotFound'
        '406':
          $ref: '#/components/responses/NotAcceptable'
        '409':
          $ref: '#/components/responses/NoMotionYet'
        '422':
          $ref: '#/components/responses/InvalidJob'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/jobs/{id}/scene:
    parameters:
      - $ref: '#/components/parameters/JobId'
    get:
      tags: [viewer]
      operationId: getJobScene
      summary: What a viewer draws of a finished job besides its result.
      description: |
        The body's feature points in body coordinates (as the solver used
        them, so a mass distribution has its six equivalent points) with
        their weights, the key poses of the job, whether the motion is
        closed, the energy's weights and `output.plot_point`. With the
        result's samples this is all the viewer at `/` needs to draw and
        animate the motion.
      responses:
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          description: The scene.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Scene'
        '404':
          $ref: '#/components/responses/JobNotFound'
        '409':
          $ref: '#/components/responses/NoMotionYet'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/examples:
    get:
      tags: [viewer]
      operationId: listExamples
      summary: The example jobs this server carries (the repository's examples directory).
      responses:
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          description: The examples, by name.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ExampleList'
  /v1/examples/{name}:
    parameters:
      - name: name
        in: path
        required: true
        description: An example's name, as `GET /v1/examples` lists it.
        schema:
          type: string
    get:
      tags: [viewer]
      operationId: getExample
      summary: One example job document, as its file has it.
      responses:
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          description: The job document.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobDocument'
        '404':
          description: No example of this name (`example-not-found`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /healthz:
    get:
      tags: [operations]
      operationId: healthz
      summary: Liveness; the process answers.
      security: []
      responses:
        '200':
          description: Alive.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Health'
  /readyz:
    get:
      tags: [operations]
      operationId: readyz
      summary: Readiness to take work; 503 once shutdown has begun or while the job store is out of reach.
      security: []
      responses:
        '200':
          description: Ready.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Readiness'
        '503':
          $ref: '#/components/responses/Unavailable'
  /metrics:
    get:
      tags: [operations]
      operationId: metrics
      summary: Prometheus metrics (text exposition format).
      description: |
        `motion_design_jobs_submitted_total{mode}`,
        `motion_design_jobs_rejected_total{reason}`,
        `motion_design_jobs_finished_total{mode,outcome}`,
        `motion_design_solve_seconds{outcome}` (histogram),
        `motion_design_queue_depth`, `motion_design_jobs_running`,
        `motion_design_workers`, `motion_design_queue_capacity`,
        `motion_design_http_requests_total{method,route,status}`,
        `motion_design_http_request_duration_seconds{method,route}` (histogram);
        with the Redis store `motion_design_store_queue_length`,
        `motion_design_store_events_total{event}`,
        `motion_design_redis_errors_total{command}`,
        `motion_design_redis_command_seconds{command}` (histogram).
        Open, unless the server has a `--metrics-token`.
      security:
        - metricsBearer: []
        - {}
      responses:
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          description: The metrics.
          content:
            text/plain:
              schema:
                type: string
  /v1/openapi.yaml:
    get:
      tags: [operations]
      operationId: openapi
      summary: This document.
      responses:
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          description: The OpenAPI description of the service.
          content:
            application/yaml:
              schema:
                type: string
  /:
    get:
      tags: [viewer]
      operationId: viewer
      summary: The viewer, a single page that edits, solves, animates and compares jobs.
      description: |
        Embedded in the binary with its scripts and style sheet (`/web/...`);
        it loads nothing from elsewhere, and its `Content-Security-Policy`
        allows no other origin. `/?job={id}` opens a job (`job` may be
        repeated, to compare). Open whatever the tokens; the page asks for
        the API token when the API needs one.
      security: []
      responses:
        '200':
          description: The page.
          content:
            text/html:
              schema:
                type: string
  /web/{name}:
    parameters:
      - name: name
        in: path
        required: true
        description: A file of the viewer, e.g. `main.js` or `viewer.css`.
        schema:
          type: string
    get:
      tags: [viewer]
      operationId: viewerFile
      summary: One of the viewer's scripts (JavaScript modules) or its style sheet.
      security: []
      responses:
        '200':
          description: The file.
          content:
            text/javascript:
              schema:
                type: string
            text/css:
              schema:
                type: string
        '404':
          description: The viewer has no file of this name (`asset-not-found`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
components:
  parameters:
    JobId:
      name: id
      in: path
      required: true
      description: The job's id (a random UUID).
      schema:
        type: string
  headers:
    RequestId:
      description: The request's id; the client's own when it sent one, else generated.
      schema:
        type: string
    RetryAfter:
      description: Seconds after which a retry may succeed.
      schema:
        type: integer
        minimum: 0
  requestBodies:
    Job:
      required: true
      description: A job document (the same as `motion-design solve` reads).
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/JobDocument'
          examples:
            threeKeys:
              summary: Three keys, the last one approximated.
              value:
                body:
                  points: [[0.6, 0, 0], [-0.6, 0, 0], [0, 0.25, 0], [0, 0, 0.9]]
                  weights: [1, 1, 1, 2]
                keys:
                  - time: 0.0
                    rotation: {w: 1, x: 0, y: 0, z: 0}
                    translation: [0, 0, 0]
                  - time: 1.0
                    rotation:
                      matrix: [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
                    translation: [1, 0, 0]
                  - time: 2.5
                    rotation: {axis: [0, 0, 1], angle: 1.2}
                    translation: [2, 1, 0]
                    weight: 50
                energy: {e2: 1.0, e1: 0.05}
                closed: false
                period: null
                discretization: {steps_per_interval: 32}
                samples: {count: 101}
                solver: {tolerance: 1.0e-10, max_iterations: 100, time_limit_ms: 30000}
                output: {nodes: false, feature_paths: false}
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
      description: One of the server's `--api-token` tokens (when it has any).
    metricsBearer:
      type: http
      scheme: bearer
      description: The `--metrics-token` of `/metrics` (when it has one).
  responses:
    Unauthorized:
      description: |
        The server requires a bearer token (`--api-token`) and the request
        had none, or not one of the server's (`unauthorized`).
      headers:
        WWW-Authenticate:
          schema:
            type: string
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    Motion:
      description: The solved motion, as the negotiated document.
      headers:
        x-request-id:
          $ref: '#/components/headers/RequestId'
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/MotionResult'
        model/gltf+json:
          schema:
            $ref: '#/components/schemas/Gltf'
        image/svg+xml:
          schema:
            type: string
    NotAcceptable:
      description: "`Accept` admits none of the documents the route answers with."
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    NoMotionYet:
      description: The job has no motion yet (queued or running), or never will (failed, cancelled before it ran).
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    Malformed:
      description: The body is not JSON (a JSON document that is not a valid job is a 422).
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    BodyTimedOut:
      description: >-
        The body did not arrive within the server's body read timeout
        (default 60 s from the request's head on); the connection is closed.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    TooLarge:
      description: The body is larger than the server's limit (default 8 MiB).
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    UnsupportedMediaType:
      description: The body is not sent as `application/json`.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    InvalidJob:
      description: |
        A well-formed but invalid job: `errors` lists every offending field
        with a JSON pointer (e.g. `/keys/2/rotation`): every unknown member,
        value of the wrong type and missing member at once (a missing one at
        the pointer it would have), and, when those are only unknown
        members, every finding of the validation too. Messages quote at most
        the first 100 characters of a value or key of the job (then `...`
        and its length); an unknown key longer than that is reported at its
        object's pointer. A job whose answer could be larger than the
        server's `--max-answer-bytes` (a bound computed from its samples,
        feature points, nodes and format before any work is done) is refused
        here too, at the member that makes it large (`/samples`,
        `/output/feature_paths`, `/output/nodes`, `/body`), with the numbers.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    JobNotFound:
      description: |
        No such job. The detail says which of three cases it is: the id was
        never issued by this server; it was issued before the server last
        (re)started (job ids are UUIDv7, so their time tells), and the
        embedded job store does not outlive the process; or the job finished
        and was forgotten after its retention time, or was deleted.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    Unavailable:
      description: |
        The solver queue is full (`overloaded`), the job's memory (its
        input, its solve, its answer) does not fit the server's memory
        budget now (`memory-budget`), the server is shutting down, or the
        shared job store (Redis) does not answer within `--redis-timeout`
        (`store-unavailable`).
      headers:
        Retry-After:
          $ref: '#/components/headers/RetryAfter'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    Internal:
      description: A bug in the server (never caused by any input).
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
  schemas:
    Vector3:
      type: array
      items:
        type: number
      minItems: 3
      maxItems: 3
    Matrix3:
      description: Row-major 3x3 matrix.
      type: array
      items:
        $ref: '#/components/schemas/Vector3'
      minItems: 3
      maxItems: 3
    Quaternion:
      description: A unit quaternion `w + x i + y j + z k`.
      type: object
      required: [w, x, y, z]
      additionalProperties: false
      properties:
        w: {type: number}
        x: {type: number}
        y: {type: number}
        z: {type: number}
    Rotation:
      description: |
        One of four forms: a unit quaternion `{w, x, y, z}` (norm within 1e-3
        of 1, normalized), a row-major rotation `{matrix}` (orthonormal with
        determinant +1 to within 1e-3, replaced by the nearest rotation),
        `{axis, angle}` (radians) or `{axis, degrees}`. Normalizing, and an
        `angle` beyond 2 pi (usually degrees meant), give a warning in the
        result. Any other form, an array `[x, y, z, w]` for one, is refused
        with a message naming these.
      type: object
      additionalProperties: false
      properties:
        w: {type: [number, 'null']}
        x: {type: [number, 'null']}
        y: {type: [number, 'null']}
        z: {type: [number, 'null']}
        matrix:
          oneOf:
            - $ref: '#/components/schemas/Matrix3'
            - type: 'null'
        axis:
          oneOf:
            - $ref: '#/components/schemas/Vector3'
            - type: 'null'
        angle:
          description: Radians.
          type: [number, 'null']
        degrees:
          type: [number, 'null']
      oneOf:
        - required: [w, x, y, z]
        - required: [matrix]
        - required: [axis, angle]
        - required: [axis, degrees]
    Body:
      description: |
        Feature points in body coordinates (optional positive weights,
        default 1), or the mass distribution directly. A body whose second
        moment has rank < 2 (points on one line) is refused.
      type: object
      additionalProperties: false
      properties:
        points:
          type: [array, 'null']
          items:
            $ref: '#/components/schemas/Vector3'
        weights:
          type: [array, 'null']
          items:
            type: number
        mass:
          type: [number, 'null']
        barycenter:
          oneOf:
            - $ref: '#/components/schemas/Vector3'
            - type: 'null'
        second_moment:
          description: "J = sum w (x - s)(x - s)^T: symmetric, positive semidefinite."
          oneOf:
            - $ref: '#/components/schemas/Matrix3'
            - type: 'null'
        radius:
          description: The radius (length units, >= 0, default 0) of the ball every feature point carries against `obstacles`. Only with `points`; not with `radii`.
          type: [number, 'null']
          minimum: 0
        radii:
          description: One ball radius per point instead of `radius` (422 at `/body/radii` when the count differs from the points').
          type: [array, 'null']
          items:
            type: number
            minimum: 0
      oneOf:
        - required: [points]
        - required: [mass, barycenter, second_moment]
    Key:
      type: object
      required: [time, rotation, translation]
      additionalProperties: false
      properties:
        time:
          type: number
          description: Strictly increasing along `keys`.
        rotation:
          $ref: '#/components/schemas/Rotation'
        translation:
          $ref: '#/components/schemas/Vector3'
        weight:
          description: When given (> 0), the key is approximated with this weight instead of interpolated.
          type: [number, 'null']
        velocity:
          description: >-
            With `angular_velocity` (both or neither), a prescribed velocity of
            the body frame's origin at this key, in the fixed frame: a
            constraint the motion meets exactly in its samples. Interpolated
            keys of a job with e2 > 0 or e3 > 0 only, with at least two grid
            steps on each side (three with e3 > 0). With e3 > 0 it may come
            with `acceleration` and `angular_acceleration`; without them the
            acceleration at the key is the minimizer's own.
          oneOf:
            - $ref: '#/components/schemas/Vector3'
            - type: 'null'
        angular_velocity:
          description: With `velocity`, the prescribed angular velocity at this key (fixed frame).
          oneOf:
            - $ref: '#/components/schemas/Vector3'
            - type: 'null'
        acceleration:
          description: >-
            With `angular_acceleration` (both or neither), a prescribed
            acceleration of the body frame's origin at this key, fixed frame:
            a constraint of minimum-jerk motions, met by the nodes to the
            discretization's order. Only with the key's velocity and
            angular_velocity, and only in a job with e3 > 0 (refused
            otherwise, 422, pointer at this field).
          oneOf:
            - $ref: '#/components/schemas/Vector3'
            - type: 'null'
        angular_acceleration:
          description: With `acceleration`, the prescribed angular acceleration at this key (the derivative of the fixed-frame angular velocity).
          oneOf:
            - $ref: '#/components/schemas/Vector3'
            - type: 'null'
    JobDocument:
      description: A motion-design job. Unknown fields are rejected.
      type: object
      required: [body]
      additionalProperties: false
      properties:
        body:
          $ref: '#/components/schemas/Body'
        keys:
          description: Key poses with strictly increasing times. Two or more in all, counting the lines of `key_stream`, with which they are merged by time (a key and a stream line may not share a time). Absent or null when the stream gives every key.
          type: [array, 'null']
          items:
            $ref: '#/components/schemas/Key'
        key_stream:
          description: |
            Approximated keys as a trajectory text: every pose line is a key
            with the weight `weight`, merged with `keys` by time. Refusals
            in the text point at `/key_stream/text` and name the line
            (numbered from 1, comments and blank lines included), e.g.
            "line 17: expected 8 numbers ..., got 7".
          type: [object, 'null']
          required: [format, text, weight]
          additionalProperties: false
          properties:
            format:
              description: |
                `tum`: the TUM RGB-D benchmark's trajectory format (evo's
                `tum`), one pose a line, `timestamp tx ty tz qx qy qz qw`
                separated by blanks, the quaternion's scalar part last;
                lines starting with `#` are comments, blank lines are
                skipped. Timestamps must strictly increase; a quaternion's
                norm must be within 1e-3 of 1 (it is then normalized, with
                one warning for the whole stream).
              type: string
              enum: [tum]
            text:
              description: The stream's lines, separated by newlines (CRLF too). The CLI's `solve --key-stream FILE` reads a file into it.
              type: string
            weight:
              description: The weight rho > 0 of every line's key (the fit adds rho d^2 for each).
              type: number
              exclusiveMinimum: 0
        fit:
          description: |
            How the approximated keys' fit counts a key's deviation d (its
            RMS feature-point distance, `keys[i].deviation` of the result):
            `least_squares` (default) adds `rho m d^2`; `huber` adds
            `rho m d^2` for d up to `scale` and `rho m (2 scale d - scale^2)`
            beyond (m the body's mass), so that outliers pull with a bounded
            force. Solved by iteratively reweighted least squares (weights
            `rho min(1, scale / d)`, until no weight changes by 1e-3
            relative, at most 20 rounds); the result's `fit` reports it.
          type: [object, 'null']
          additionalProperties: false
          properties:
            loss:
              type: [string, 'null']
              enum: [least_squares, huber, null]
            scale:
              description: Required for `huber` (refused otherwise); a positive length, in the units of a key's deviation.
              type: [number, 'null']
              exclusiveMinimum: 0
        energy:
          description: "Weights of the objective e3 * E3 + e2 * E2 + e1 * E1: non-negative, not all zero. Default e3 = 0, e2 = 1, e1 = 0; a weight left out of a given object is 0. E3 (minimum jerk) allows at most 2048 grid steps between interpolated keys (512 with obstacles), and alone (e2 = e1 = 0, open) at least three conditions (keys, velocities, accelerations)."
          type: [object, 'null']
          additionalProperties: false
          properties:
            e3: {type: [number, 'null']}
            e2: {type: [number, 'null']}
            e1: {type: [number, 'null']}
        closed:
          description: A cyclic motion that returns to the first key at `t_first + period`. Default false.
          type: [boolean, 'null']
        period:
          description: Required when `closed`; longer than the keys' time span.
          type: [number, 'null']
        discretization:
          description: "Default `{steps_per_interval: 32}`."
          type: [object, 'null']
          additionalProperties: false
          properties:
            steps_per_interval:
              description: "Steps in every key interval. In every mode no node step is shorter than 2^-22 of the motion's time span: an interval that would be split finer gets fewer steps (at least one), with a warning at its key's time."
              type: [integer, 'null']
              minimum: 1
            max_step:
              description: "The grid of the step alone (time units): nodes at the interpolated keys and at the first and last key (the first only, for a closed motion), each interval between them split into the fewest equal steps no longer than this. Approximated keys fall between nodes wherever their times are: their fit takes the motion at the key's time on the chord between the two neighboring nodes, `(1 - a) X_k + a X_{k+1}`. So a dense stream of 10^5 lines can be fitted on 2 10^4 nodes."
              type: [number, 'null']
            accuracy:
              description: The relative accuracy asked of the objective of the continuous minimizer, between 1e-14 and 1. The solver halves the steps from 4 per key interval, each grid starting from the one before, until the Richardson estimate of the extrapolated objective meets it; the answer has the extrapolated energies and the finest grid's motion. At the node cap it stops, with a warning at /discretization/accuracy; a grid whose run ends at `max_iterations` is answered as it stands, with its own energies and no estimate.
              type: [number, 'null']
              exclusiveMinimum: 0
              exclusiveMaximum: 1
          oneOf:
            - type: 'null'
            - required: [steps_per_interval]
            - required: [max_step]
            - required: [accuracy]
        samples:
          description: |
            Default `{count: 101}`. Consecutive sample quaternions lie in one
            hemisphere (sign-continuous, for interpolation), so the last
            sample of a closed motion may be `-q` where the first key is `q`:
            the same rotation. Compare rotations, not quaternions, to check
            that a motion closes.
          type: [object, 'null']
          additionalProperties: false
          properties:
            count: {type: [integer, 'null'], minimum: 0}
            rate: {type: [number, 'null']}
            times:
              type: [array, 'null']
              items: {type: number}
          oneOf:
            - type: 'null'
            - required: [count]
            - required: [rate]
            - required: [times]
        solver:
          type: [object, 'null']
          additionalProperties: false
          properties:
            tolerance:
              description: Converged when a full Newton step rotates no node by more than this (radians), or when the motion is at its rounding floor (a step whose predicted gain the objective cannot tell, or one below its last digit at `relative_imbalance` 1e-13 or less). Default 1e-10.
              type: [number, 'null']
            max_iterations:
              description: Default 100.
              type: [integer, 'null']
              minimum: 0
              maximum: 10000
            refine_collisions:
              description: "With obstacles: after the solve, the motion's clearance at the sample times; wherever it dips into an obstacle deeper than this (length units, > 0), the intervals between interpolated keys holding those times get twice the steps and the job is solved again, until none dips that deep, after 6 rounds, or when the grid would pass 16 times its first nodes or the node cap. The result's `clearance.refinements` and `clearance.sample_minimum` report it. Not with `discretization.accuracy`."
              type: [number, 'null']
            time_limit_ms:
              description: >-
                Default 30000 (also when absent); null for none. Capped by the
                server's maximum either way. Like a cancellation it takes
                effect within milliseconds in any phase of the run; the
                answer is then the finest grid's motion solved before the
                stop (`discretization.nodes` says which), or, stopped before
                any, the motion on the keys' own grid (one step per key
                interval) from the initial guess.
              type: [number, 'null']
              minimum: 0
        obstacles:
          description: |
            What the body's feature points, balls of `body.radius` (or
            `body.radii`), must keep clear of at every grid node: the answer
            is the constrained minimizer of the same objective, a KKT point
            with active clearances 0 to rounding (see `clearance` in the
            result). At most 64 obstacles. Each is exactly one of `sphere`,
            `box` (its exact Euclidean distance outside, no smoothing) or
            `half_space` (the body stays on the side the normal points to).
            Refused: a non-positive radius or half extent, a zero normal, an
            interpolated key whose pose collides (422 at `/keys/i`, naming
            the obstacle, the point and the depth), a body given as a mass
            distribution, and grids finer than 2000 steps between
            interpolated keys.
          type: [array, 'null']
          maxItems: 64
          items:
            $ref: '#/components/schemas/Obstacle'
        output:
          type: [object, 'null']
          additionalProperties: false
          properties:
            nodes: {type: [boolean, 'null']}
            feature_paths: {type: [boolean, 'null']}
            sample_clearance:
              description: With `obstacles`, report each sample's smallest clearance and where (`sample_clearance` in the result); 422 without obstacles.
              type: [boolean, 'null']
            format:
              description: "The document the job answers with: `json` (the result, default) or `gltf` (a glTF 2.0 animation of the samples)."
              type: [string, 'null']
              enum: [json, gltf, null]
            plot_point:
              description: The feature point (index into `body.points`, or into a mass distribution's six equivalent points) whose path a picture draws. Default 0.
              type: [integer, 'null']
              minimum: 0
            gltf:
              description: How a glTF answer is written, whether `format` or `Accept` chose glTF.
              type: [object, 'null']
              additionalProperties: false
              properties:
                time:
                  description: |
                    `relative` (default): animation time 0 is the first key's time, recorded in `asset.extras.time_offset`. `absolute`: the animation times are the job's times (`asset.extras.time_offset` is 0), so that a tool playing at `fps` frames per second shows job time `t` at frame `t * fps`; the sample times must then be non-negative (422 at `/output/gltf/time`).
                  type: [string, 'null']
                  enum: [relative, absolute, null]
                interpolation:
                  description: |
                    `linear` (default): LINEAR samplers with a key at every sample, which every importer reads alike (Blender included). `cubicspline`: CUBICSPLINE samplers (glTF 2.0, Appendix C) whose key values and tangents are the motion's exact poses and time derivatives, on the fewest keys (kept greedily from the samples) for which the Hermite curves, rotations normalized, stay within `tolerance` of every sample; for three.js, Babylon.js and other engines that follow the spec. A single sample is written LINEAR, since CUBICSPLINE needs two keys.
                  type: [string, 'null']
                  enum: [linear, cubicspline, null]
                tolerance:
                  description: For `cubicspline`, the largest deviation of the curves from the samples, in radians (rotation angle) and in length units (translation). Default 1e-4; must be positive (422 at `/output/gltf/tolerance`). Not used by `linear`.
                  type: [number, 'null']
                  exclusiveMinimum: 0
    Pose:
      type: object
      required: [time, rotation, translation]
      additionalProperties: false
      properties:
        time: {type: number}
        rotation:
          $ref: '#/components/schemas/Quaternion'
        translation:
          $ref: '#/components/schemas/Vector3'
    Sample:
      description: |
        The motion at one sample time. Consecutive quaternions share a
        hemisphere (sign-continuous), so a closed motion's last sample may be
        `-q` where its first key is `q`, the same rotation. Between grid
        nodes the motion is C2 (a cubic spline through the node barycenters,
        and one through the node quaternions, normalized), so that no
        velocity or acceleration jumps across a node; at node times the
        samples are the node poses. A pure E1 motion (`e2 = 0`) is splined
        key interval by key interval: its velocity jumps at each key, as the
        free motions on either side differ.
      type: object
      required: [time, rotation, translation, velocity, angular_velocity, acceleration, angular_acceleration]
      additionalProperties: false
      properties:
        time: {type: number}
        rotation:
          $ref: '#/components/schemas/Quaternion'
        translation:
          $ref: '#/components/schemas/Vector3'
        velocity:
          $ref: '#/components/schemas/Vector3'
        angular_velocity:
          $ref: '#/components/schemas/Vector3'
        acceleration:
          description: Acceleration of the body frame's origin (world frame).
          $ref: '#/components/schemas/Vector3'
        angular_acceleration:
          description: |
            Angular acceleration in the fixed (world) frame: the time
            derivative of `angular_velocity`.
          $ref: '#/components/schemas/Vector3'
    Obstacle:
      type: object
      additionalProperties: false
      properties:
        sphere:
          type: [object, 'null']
          required: [center, radius]
          additionalProperties: false
          properties:
            center: {$ref: '#/components/schemas/Vector3'}
            radius: {type: number, exclusiveMinimum: 0}
        box:
          type: [object, 'null']
          required: [center, half_extents]
          additionalProperties: false
          properties:
            center: {$ref: '#/components/schemas/Vector3'}
            half_extents:
              description: Half the box's sides along its own axes, each > 0.
              $ref: '#/components/schemas/Vector3'
            rotation:
              description: Box frame to world, any rotation form; absent or null for none.
              oneOf:
                - $ref: '#/components/schemas/Rotation'
                - type: 'null'
        half_space:
          type: [object, 'null']
          required: [point, normal]
          additionalProperties: false
          properties:
            point: {$ref: '#/components/schemas/Vector3'}
            normal:
              description: Non-zero, any length; points to the side the body stays on.
              $ref: '#/components/schemas/Vector3'
      oneOf:
        - required: [sphere]
        - required: [box]
        - required: [half_space]
    Contact:
      description: The smallest clearance (length units, negative inside) at one time, of feature point `point` from obstacle `obstacle`.
      type: object
      required: [time, clearance, point, obstacle]
      additionalProperties: false
      properties:
        time: {type: number}
        clearance: {type: number}
        point: {type: integer, minimum: 0}
        obstacle: {type: integer, minimum: 0}
    ConvergenceReason:
      description: "`infeasible`: with obstacles, the motion could not be pushed clear of every obstacle."
      type: string
      enum: [tolerance, max_iterations, time_limit, cancelled, infeasible]
    MotionResult:
      description: The solved motion (the same document `motion-design solve` writes).
      type: object
      required: [samples, energy, keys, convergence, discretization, warnings]
      additionalProperties: false
      properties:
        samples:
          description: At the job's sample times; sign-continuous quaternions (see `Sample`).
          type: array
          items:
            $ref: '#/components/schemas/Sample'
        warnings:
          description: |
            What was changed in the job, or looks like a mistake in it, each
            at its pointer into the job: a quaternion normalized, a matrix
            replaced by the nearest rotation, an `angle` beyond 2 pi. Always
            present; empty when the job was taken as written.
          type: array
          items:
            $ref: '#/components/schemas/FieldError'
        energy:
          type: object
          required: [objective, e1, e2, e2_barycentric, e2_rotational, e3, e3_barycentric, e3_rotational, fit]
          additionalProperties: false
          properties:
            objective: {type: number}
            e1: {type: number}
            e2: {type: number}
            e2_barycentric: {type: number}
            e2_rotational: {type: number}
            e3:
              description: The discrete E3 of the nodes (README, "The method"); 0 for a job without E3.
              type: number
            e3_barycentric: {type: number}
            e3_rotational: {type: number}
            fit: {type: number}
        fit:
          description: Only for a job with `fit.loss` `huber`. `energy.fit` and `energy.objective` are then the Huber loss's (at the answer's deviations), while `convergence.history` is the last reweighted least-squares round's.
          type: object
          required: [loss, scale, outliers, rounds, settled]
          additionalProperties: false
          properties:
            loss:
              type: string
              enum: [huber]
            scale: {type: number}
            outliers:
              description: The approximated keys whose deviation exceeds `scale`, those treated as outliers.
              type: integer
              minimum: 0
            rounds:
              description: The reweighted least-squares rounds solved, the first (plain least squares) included; at most 20.
              type: integer
              minimum: 0
            settled:
              description: Whether the weights settled (no change beyond 1e-3 relative) before the round cap or a stop.
              type: boolean
        keys:
          description: One entry per key in time order (the job's keys and the stream's lines, merged by time).
          type: array
          items:
            type: object
            required: [time, deviation]
            additionalProperties: false
            properties:
              time: {type: number}
              deviation:
                description: RMS feature-point distance from the key.
                type: number
        convergence:
          type: object
          required: [converged, reason, iterations, coarse_iterations, gradient_norm, max_imbalance, relative_imbalance, constraint_violation, solve_ms, history]
          additionalProperties: false
          properties:
            converged: {type: boolean}
            reason:
              $ref: '#/components/schemas/ConvergenceReason'
            iterations:
              description: Newton iterations on the job's own grid (those in `history`).
              type: integer
              minimum: 0
            coarse_iterations:
              description: Newton iterations first spent on coarser grids, whose solution started the job's own grid. They are those of the grid of half the steps (whose solution also gives `discretization.estimated_error`), grid sequencing below it for more than a few thousand steps per key interval, and in the accuracy mode every grid before the finest.
              type: integer
              minimum: 0
            gradient_norm: {type: number}
            max_imbalance:
              description: The largest moment of the discrete force system at a free node (seed, Theorems 1 and 3), per unit time, in the job's units (it scales with them, and on fine grids its rounding floor grows like eps |X| / h^4).
              type: number
            relative_imbalance:
              description: The largest, over the free nodes, net moment of the force system divided by the sum of the magnitudes of the moments that net out there (one per coupled node, and the approximated key's pull). Dimensionless and the same in any units; at most 1e-9 for a converged job on grids up to the node cap (1.3e-10 measured at 10^6 nodes), except where neighboring nodes differ by less than about 1e-7 rad (keys far closer in time than the others), where the stored rotations' rounding sets a floor of about 1e-13 / angle. The certificate of optimality.
              type: number
              minimum: 0
            constraint_violation: {type: number}
            solve_ms: {type: number}
            history:
              description: Each iteration's whole objective (the same as `energy.objective` at the end), its gradient norm and step.
              type: array
              items:
                type: object
                required: [iteration, objective, gradient_norm, step]
                additionalProperties: false
                properties:
                  iteration: {type: integer, minimum: 0}
                  objective: {type: number}
                  gradient_norm: {type: number}
                  step: {type: number}
        discretization:
          type: object
          required: [nodes]
          additionalProperties: false
          properties:
            nodes: {type: integer, minimum: 0}
            estimated_error:
              description: The answer's distance from the continuous minimizer, estimated by Richardson from the solution on the grid of half the steps (twice the steps where an interval has one), with a safety factor so as never to be overconfident. Absent only where no second grid is possible, where the run was stopped (cancelled or timed out) before it had one, or where the answer's run ended at `max_iterations` (an estimate is the difference of two optima, and of two unconverged runs it would measure where they stopped, not the discretization). An answer whose half grid's run ended at the cap is estimated from the half grid solved again from the answer.
              type: object
              required: [objective, rotation, translation]
              additionalProperties: false
              properties:
                objective:
                  description: Of `energy.objective`, relative (in accuracy mode, of the extrapolated objective).
                  type: number
                  minimum: 0
                rotation:
                  description: The largest angle (radians) between the motion and the continuous one, over the nodes of the coarser grid.
                  type: number
                  minimum: 0
                translation:
                  description: The largest distance of the body frame's origin from the continuous motion's, in length units.
                  type: number
                  minimum: 0
        nodes:
          description: Only when `output.nodes`; one period for a closed motion.
          type: array
          items:
            $ref: '#/components/schemas/Pose'
        feature_paths:
          description: Only when `output.feature_paths`; one path per feature point, at the sample times.
          type: array
          items:
            type: array
            items:
              $ref: '#/components/schemas/Vector3'
        clearance:
          description: |
            Only for a job with `obstacles`. A clearance is a feature point
            ball's signed distance from an obstacle (length units, negative
            inside).
          type: object
          required: [minimum, time, point, obstacle, between_nodes, active_constraints, max_multiplier, min_multiplier, kkt_residual, feasible, refinements]
          additionalProperties: false
          properties:
            minimum:
              description: The smallest clearance over the nodes (0 to rounding where a constraint is active), at node time `time`, of `point` (index into `body.points`) from `obstacle` (index into `obstacles`).
              type: number
            time: {type: number}
            point: {type: integer, minimum: 0}
            obstacle: {type: integer, minimum: 0}
            between_nodes:
              description: How far the motion between nodes dips below the clearance of the nodes around it, measured at the middle of every node interval (0 if nowhere); it shrinks like the square of the step.
              type: number
              minimum: 0
            active_constraints:
              description: Constraints (node, point, obstacle) held at equality.
              type: integer
              minimum: 0
            max_multiplier:
              description: The largest multiplier of an active constraint (objective per length unit); 0 with none.
              type: number
            min_multiplier:
              description: The smallest; >= 0 at a KKT point, 0 with none active.
              type: number
            kkt_residual:
              description: The Lagrangian's gradient norm relative to the objective's gradient, the constraint forces and the objective (about 1e-12 or less at a KKT point).
              type: number
              minimum: 0
            feasible:
              description: False when the motion could not be pushed clear of every obstacle (`convergence.reason` is then `infeasible`).
              type: boolean
            refinements:
              description: Rounds of refinement (`solver.refine_collisions`) where the motion dipped into an obstacle too deep at a sample time; 0 without the check.
              type: integer
              minimum: 0
            sample_minimum:
              description: With `solver.refine_collisions`, the smallest clearance at the sample times after the last round.
              type: [number, 'null']
        sample_clearance:
          description: Only when `output.sample_clearance`; one per sample, in the samples' order.
          type: array
          items:
            $ref: '#/components/schemas/Contact'
    JobStatus:
      type: string
      enum: [queued, running, succeeded, failed, cancelled]
    Progress:
      description: |
        What a running job last reported, from its first milliseconds on.
        `phase` is `setup` while a grid's problem is built and its
        barycenter path solved, `coarse` while iterating on a grid coarser
        than the answer's (grid sequencing, the error estimate's grid of
        half the steps), `newton` while iterating on the answer's grid (in
        the accuracy mode, on each grid that may be the answer).
        `grid_nodes` is the grid's size; `iteration`, `objective` and
        `gradient_norm` are on that grid (the last two absent in `setup`;
        iteration 0 is the grid's start, its first motion).
      type: object
      required: [phase, grid_nodes, iteration]
      additionalProperties: false
      properties:
        phase: {type: string, enum: [setup, coarse, newton]}
        grid_nodes: {type: integer, minimum: 1}
        iteration: {type: integer, minimum: 0}
        objective: {type: number}
        gradient_norm: {type: number}
    Job:
      description: An asynchronous job.
      type: object
      required: [id, status, nodes, created_at]
      additionalProperties: false
      properties:
        id:
          type: string
          format: uuid
        status:
          $ref: '#/components/schemas/JobStatus'
        nodes:
          description: Grid nodes of the job, a measure of its size.
          type: integer
          minimum: 0
        created_at:
          type: string
          format: date-time
        started_at:
          type: string
          format: date-time
        finished_at:
          type: string
          format: date-time
        progress:
          description: Only while running.
          allOf:
            - $ref: '#/components/schemas/Progress'
        result:
          description: When succeeded; when cancelled mid-run, the best motion found so far. The document of the job's `output.format`.
          oneOf:
            - $ref: '#/components/schemas/MotionResult'
            - $ref: '#/components/schemas/Gltf'
        error:
          description: When failed.
          allOf:
            - $ref: '#/components/schemas/Problem'
    Gltf:
      description: |
        A glTF 2.0 document (see the Khronos specification for its full
        schema): one node `body` whose mesh marks the feature points, carrying
        the animation `motion` with translation and rotation channels
        (quaternions `[x, y, z, w]`, sign-continuous): LINEAR at the sample
        times, or CUBICSPLINE on thinned keys (see
        `output.gltf.interpolation`), and a node drawing the barycenter path. Everything is written in
        glTF's own y-up frame: a job vector `(x, y, z)` (z up) is written
        `(x, z, -y)`, and the poses are conjugated by that turn, with no
        parent node. One buffer, embedded as a base64 `data:` URI.
        `asset.extras` holds the job time of animation time 0 (see
        `output.gltf.time`), whether the motion is closed, and the energies.
      type: object
      required: [asset, scene, scenes, nodes, meshes, animations, accessors, bufferViews, buffers]
      properties:
        asset:
          type: object
          required: [version]
          properties:
            version:
              type: string
              enum: ['2.0']
        scene: {type: integer, minimum: 0}
        scenes: {type: array}
        nodes: {type: array}
        meshes: {type: array}
        materials: {type: array}
        animations: {type: array, minItems: 1}
        accessors: {type: array}
        bufferViews: {type: array}
        buffers: {type: array, minItems: 1, maxItems: 1}
    FieldError:
      type: object
      required: [pointer, message]
      additionalProperties: false
      properties:
        pointer:
          description: RFC 6901 JSON pointer into the job, e.g. `/keys/2/rotation`; empty for the whole job.
          type: string
        message:
          type: string
    Problem:
      description: An RFC 9457 problem document.
      type: object
      required: [type, title, status, detail]
      additionalProperties: false
      properties:
        type:
          type: string
          format: uri
        title:
          type: string
        status:
          type: integer
          minimum: 400
          maximum: 599
        detail:
          type: string
        errors:
          description: For invalid jobs, every offending field.
          type: array
          items:
            $ref: '#/components/schemas/FieldError'
    Scene:
      description: What the viewer draws of a finished job besides its result.
      type: object
      required: [points, weights, plot_point, energy, closed, period, keys, barycenter]
      additionalProperties: false
      properties:
        points:
          description: The feature points, body coordinates.
          type: array
          items:
            $ref: '#/components/schemas/Vector3'
        weights:
          description: One positive weight per point.
          type: array
          items:
            type: number
        plot_point:
          description: The feature point whose path is drawn (`output.plot_point`, default 0).
          type: integer
          minimum: 0
        energy:
          type: object
          required: [e3, e2, e1]
          additionalProperties: false
          properties:
            e3: {type: number}
            e2: {type: number}
            e1: {type: number}
        closed:
          type: boolean
        period:
          description: The period of a closed motion; null for an open one.
          type: [number, 'null']
        keys:
          description: The job's key poses, in its order.
          type: array
          items:
            type: object
            required: [time, rotation, translation, weight]
            additionalProperties: false
            properties:
              time: {type: number}
              rotation:
                $ref: '#/components/schemas/Quaternion'
              translation:
                $ref: '#/components/schemas/Vector3'
              weight:
                description: The weight of an approximated key; null for an interpolated one.
                type: [number, 'null']
        barycenter:
          description: The barycenter, body coordinates.
          $ref: '#/components/schemas/Vector3'
    ExampleList:
      type: object
      required: [examples]
      additionalProperties: false
      properties:
        examples:
          type: array
          items:
            type: object
            required: [name, href]
            additionalProperties: false
            properties:
              name: {type: string}
              href:
                description: Where the example is, `/v1/examples/{name}`.
                type: string
    Health:
      type: object
      required: [status]
      additionalProperties: false
      properties:
        status:
          type: string
          enum: [ok]
    Readiness:
      type: object
      required: [status, store, workers, queue_capacity, queued, running]
      additionalProperties: false
      properties:
        status:
          type: string
          enum: [ready]
        store:
          type: string
          enum: [memory, redis]
        workers: {type: integer, minimum: 1}
        queue_capacity: {type: integer, minimum: 0}
        queued: {type: integer, minimum: 0}
        running: {type: integer, minimum: 0}
