-- Portrait-service job store. Times are milliseconds since the Unix epoch (UTC).

CREATE TABLE jobs (
    -- Insertion order: the queue order (oldest first) and the list cursor (newest first).
    seq              INTEGER PRIMARY KEY AUTOINCREMENT,
    id               TEXT    NOT NULL UNIQUE,
    state            TEXT    NOT NULL CHECK (state IN ('queued','sketching','planning','ready','drawing','done','failed','canceled')),
    created_at       INTEGER NOT NULL,
    updated_at       INTEGER NOT NULL,
    -- Who uploaded it (hash of the API key, or "anonymous"); idempotency keys are per client.
    client           TEXT    NOT NULL,
    idempotency_key  TEXT,
    -- Lease: the worker that holds the job and until when. NULL when nobody does.
    lease_owner      TEXT,
    lease_until      INTEGER,
    -- Drawing attempts so far (a lost robot costs one; bounded by the service's max).
    attempts         INTEGER NOT NULL DEFAULT 0,
    robot_id         TEXT,
    -- The robot that last lost or refused this job; the dispatcher prefers another one.
    avoid_robot_id   TEXT,
    strokes_done     INTEGER NOT NULL DEFAULT 0,
    strokes_total    INTEGER NOT NULL DEFAULT 0,
    estimated_draw_s REAL,
    draw_started_at  INTEGER,
    plan_width_mm    REAL,
    plan_height_mm   REAL,
    face_ms          REAL,
    sketch_ms        REAL,
    strokes_ms       REAL,
    planning_ms      REAL,
    ik_ms            REAL,
    sketch_backend   TEXT,
    fallback_reason  TEXT,
    error_code       TEXT,
    error_message    TEXT
);

CREATE UNIQUE INDEX jobs_idempotency ON jobs (client, idempotency_key) WHERE idempotency_key IS NOT NULL;
-- Claims and queue positions scan one state in queue order.
CREATE INDEX jobs_state_seq ON jobs (state, seq);
CREATE INDEX jobs_lease ON jobs (lease_until) WHERE lease_owner IS NOT NULL;

-- Append-only history: every transition, dispatch, robot loss and recovery.
CREATE TABLE events (
    id       INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id   TEXT    NOT NULL,
    at       INTEGER NOT NULL,
    kind     TEXT    NOT NULL,
    robot_id TEXT,
    detail   TEXT
);
CREATE INDEX events_job ON events (job_id, id);

-- Blobs live in SQLite so a job and its files commit (and vanish) together.
CREATE TABLE artifacts (
    job_id       TEXT    NOT NULL,
    kind         TEXT    NOT NULL,
    content_type TEXT    NOT NULL,
    data         BLOB    NOT NULL,
    created_at   INTEGER NOT NULL,
    PRIMARY KEY (job_id, kind)
) WITHOUT ROWID;

CREATE TABLE robots (
    id         TEXT    PRIMARY KEY,
    address    TEXT    NOT NULL UNIQUE,
    token      TEXT,
    -- "flag" (from --robot, re-registered at every start) or "api" (POST /v1/robots).
    source     TEXT    NOT NULL,
    created_at INTEGER NOT NULL
);
