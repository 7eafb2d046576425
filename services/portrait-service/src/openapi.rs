//! The OpenAPI 3.0 description of every endpoint, served at `/openapi.json`.
//!
//! Hand-written: the API is small and its job JSON is a contract, so the document is kept
//! next to the routes. The error answers are generated from [`ErrorCode`]: each operation
//! names the codes it can return, they are grouped by the status each code carries, and each
//! error response's schema allows exactly those codes, so a schema fuzzer catches a handler
//! answering a code (or status) the document does not promise. Tests check that every route
//! and every code of the API appears here.

use serde_json::{Map, Value, json};

use crate::model::ErrorCode::{self, *};

/// What any request can get, whatever the route: the header check runs before routing.
const ANY: &[ErrorCode] = &[HeadersTooLarge];
/// The client endpoints' auth and rate-limit layer, and the database behind them.
const CLIENT: &[ErrorCode] = &[Unauthorized, RateLimited, Internal];
/// The fleet endpoints' auth layer.
const ADMIN: &[ErrorCode] = &[Unauthorized, Forbidden, RateLimited];
/// An `{id}` path segment that is not UTF-8 once percent-decoded.
const PATH_ID: &[ErrorCode] = &[BadRequest];

fn reason(status: u16) -> &'static str {
    match status {
        400 => "Bad request",
        401 => "Missing or invalid API key",
        403 => "Not allowed for this key",
        404 => "Not found",
        405 => "Method not allowed on this path",
        408 => "The request body did not arrive in time",
        409 => "Conflicts with the current state",
        413 => "Body too large",
        415 => "Unsupported media type",
        422 => "Not a usable photo",
        429 => "Rate limited; see Retry-After",
        431 => "Request headers too large",
        500 => "Internal error",
        502 => "The robot agent refused or did not answer",
        503 => "No capacity now, or shutting down; see Retry-After",
        _ => "Error",
    }
}

/// The error responses for `groups` of codes, one per status, each restricted to its codes.
fn errors(groups: &[&[ErrorCode]]) -> Map<String, Value> {
    let mut by_status: std::collections::BTreeMap<u16, Vec<&'static str>> = Default::default();
    for code in ANY.iter().chain(groups.iter().flat_map(|g| g.iter())) {
        let codes = by_status.entry(code.http_status()).or_default();
        if !codes.contains(&code.as_str()) {
            codes.push(code.as_str());
        }
    }
    by_status
        .into_iter()
        .map(|(status, codes)| {
            let list = codes.iter().map(|c| format!("`{c}`")).collect::<Vec<_>>().join(", ");
            let mut resp = json!({
                "description": format!("{} ({list})", reason(status)),
                "content": { "application/json": { "schema": { "allOf": [
                    { "$ref": "#/components/schemas/Error" },
                    { "properties": { "error": { "properties": { "code": { "enum": codes } } } } }
                ] } } }
            });
            if matches!(status, 429 | 503) {
                resp["headers"] = json!({ "Retry-After": {
                    "description": "Seconds to wait", "schema": { "type": "integer" } } });
            }
            (status.to_string(), resp)
        })
        .collect()
}

/// An operation's `responses`: the successes in `ok`, then the errors of `groups`.
fn responses(ok: Value, groups: &[&[ErrorCode]]) -> Value {
    let mut map = match ok {
        Value::Object(m) => m,
        _ => Map::new(),
    };
    map.extend(errors(groups));
    Value::Object(map)
}

fn json_ok(desc: &str, schema: Value) -> Value {
    json!({ "description": desc, "content": { "application/json": { "schema": schema } } })
}

fn job_ok(desc: &str) -> Value {
    json_ok(desc, json!({ "$ref": "#/components/schemas/Job" }))
}

fn robot_ok(desc: &str) -> Value {
    json_ok(desc, json!({ "$ref": "#/components/schemas/Robot" }))
}

fn id_param() -> Value {
    json!({ "name": "id", "in": "path", "required": true, "schema": { "type": "string" } })
}

fn artifact(summary: &str, mime: &str) -> Value {
    let schema = if mime == "application/json" {
        json!({ "type": "object" })
    } else {
        json!({ "type": "string", "format": "binary" })
    };
    json!({ "get": {
        "summary": summary, "tags": ["jobs"], "parameters": [id_param()],
        "responses": responses(
            json!({ "200": { "description": "The artifact",
                "content": { mime: { "schema": schema } } } }),
            &[CLIENT, PATH_ID, &[NotFound, ArtifactsExpired]],
        )
    }})
}

/// A page or file of the web client (always open).
fn static_file(summary: &str, mime: &str) -> Value {
    json!({ "get": { "summary": summary, "tags": ["service"], "security": [{}],
        "responses": responses(
            json!({ "200": { "description": summary, "content": { mime: { "schema": { "type": "string" } } } } }),
            &[],
        ) } })
}

/// The document.
pub fn document() -> Value {
    let state_enum = json!([
        "queued",
        "sketching",
        "planning",
        "ready",
        "drawing",
        "done",
        "failed",
        "canceled"
    ]);
    json!({
        "openapi": "3.0.3",
        "info": {
            "title": "GeminiPainter portrait-service",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Upload a selfie, follow the job while a robot arm draws the portrait, fetch the sketch, plan and drawing. Every error is JSON `{\"error\": {\"code\", \"message\"}}`; each response lists the codes it can carry. A method a path does not have is 405 `method_not_allowed` with `Allow`."
        },
        "servers": [{ "url": "/" }],
        "security": [{}, { "bearer": [] }],
        "tags": [{ "name": "jobs" }, { "name": "robots" }, { "name": "service" }],
        "paths": paths(&state_enum),
        "components": components(&state_enum),
    })
}

fn paths(state_enum: &Value) -> Value {
    let mut paths = job_paths(state_enum);
    for more in [fleet_paths(), hold_paths(), service_paths()] {
        if let (Value::Object(p), Value::Object(m)) = (&mut paths, more) {
            p.extend(m);
        }
    }
    paths
}

fn job_paths(state_enum: &Value) -> Value {
    let upload_codes: &[ErrorCode] = &[
        BadIdempotencyKey,
        BadMultipart,
        MissingImage,
        EmptyUpload,
        UploadInterrupted,
        RequestTimeout,
        IdempotencyConflict,
        ImageTooLarge,
        ImageTooSmall,
        NotAnImage,
        UnsupportedImage,
        CorruptImage,
        NoFace,
        FaceTooSmall,
        NoCapacity,
        ShuttingDown,
    ];
    json!({
            "/v1/jobs": {
                "post": {
                    "summary": "Upload a photo; creates a queued job",
                    "tags": ["jobs"],
                    "description": "Send the photo as multipart field `image`, or as the raw request body. The face is detected at once: a photo without a usable face is refused with 422.",
                    "parameters": [{
                        "name": "Idempotency-Key", "in": "header", "required": false,
                        "description": "Retrying with the same key and photo returns the same job (200) instead of creating another; another photo under the key is 409 idempotency_conflict.",
                        "schema": { "type": "string", "minLength": 1, "maxLength": 200 }
                    }],
                    "requestBody": { "required": true, "content": {
                        "multipart/form-data": { "schema": { "type": "object", "required": ["image"], "properties": { "image": { "type": "string", "format": "binary" } } } },
                        "image/jpeg": { "schema": { "type": "string", "format": "binary" } },
                        "image/png": { "schema": { "type": "string", "format": "binary" } },
                        "image/webp": { "schema": { "type": "string", "format": "binary" } },
                        "application/octet-stream": { "schema": { "type": "string", "format": "binary" } }
                    }},
                    "responses": responses(json!({
                        "202": { "description": "Job created", "headers": { "Location": { "schema": { "type": "string" } } },
                                 "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Job" } } } },
                        "200": job_ok("Same Idempotency-Key and photo as an earlier upload: that job")
                    }), &[CLIENT, upload_codes])
                },
                "get": {
                    "summary": "List jobs, newest first (your own; the admin sees all; with keys off, admin only)",
                    "tags": ["jobs"],
                    "parameters": [
                        { "name": "state", "in": "query", "schema": { "type": "string", "enum": state_enum } },
                        { "name": "limit", "in": "query", "schema": { "type": "integer", "minimum": 1, "maximum": 100, "default": 20 } },
                        { "name": "cursor", "in": "query", "description": "next_cursor of the previous page", "schema": { "type": "string" } }
                    ],
                    "responses": responses(json!({
                        "200": json_ok("A page of jobs", json!({
                            "type": "object", "required": ["jobs", "next_cursor"],
                            "properties": {
                                "jobs": { "type": "array", "items": { "$ref": "#/components/schemas/Job" } },
                                "next_cursor": { "type": "string", "nullable": true }
                            }
                        }))
                    }), &[CLIENT, &[Forbidden, BadRequest, BadState, BadLimit, BadCursor]])
                }
            },
            "/v1/jobs/{id}": {
                "get": {
                    "summary": "A job: state, timings, queue position, robot, progress, ETA, error, links",
                    "tags": ["jobs"], "parameters": [id_param()],
                    "responses": responses(json!({ "200": job_ok("The job") }), &[CLIENT, PATH_ID, &[NotFound]])
                }
            },
            "/v1/jobs/{id}/cancel": {
                "post": {
                    "summary": "Cancel a job in any non-final state (stops its robot when drawing)",
                    "tags": ["jobs"], "parameters": [id_param()],
                    "responses": responses(json!({ "200": job_ok("Canceled") }), &[CLIENT, PATH_ID, &[NotFound, JobFinal]])
                }
            },
            "/v1/jobs/{id}/events": {
                "get": {
                    "summary": "A job's history (created, sketched, dispatched, requeued, …)",
                    "tags": ["jobs"], "parameters": [id_param()],
                    "responses": responses(json!({
                        "200": json_ok("Events, oldest first", json!({
                            "type": "object", "required": ["events"],
                            "properties": { "events": { "type": "array", "items": { "$ref": "#/components/schemas/Event" } } }
                        }))
                    }), &[CLIENT, PATH_ID, &[NotFound]])
                }
            },
            "/v1/jobs/{id}/sketch.png": artifact("The line sketch", "image/png"),
            "/v1/jobs/{id}/plan.svg": artifact("The ordered strokes on the canvas", "image/svg+xml"),
            "/v1/jobs/{id}/plan.json": artifact("The canvas plan (plan.json contract)", "application/json"),
            "/v1/jobs/{id}/drawing.png": artifact("What the robot drew (from its agent)", "image/png")
    })
}

fn fleet_paths() -> Value {
    json!({
            "/v1/robots": {
                "get": {
                    "summary": "The fleet: state, current job, health, canvas (admin)",
                    "tags": ["robots"],
                    "responses": responses(json!({
                        "200": json_ok("Robots", json!({
                            "type": "object", "required": ["robots"],
                            "properties": { "robots": { "type": "array", "items": { "$ref": "#/components/schemas/Robot" } } }
                        }))
                    }), &[ADMIN])
                },
                "post": {
                    "summary": "Register a robot agent (admin)",
                    "tags": ["robots"],
                    "requestBody": { "required": true, "content": { "application/json": { "schema": {
                        "type": "object", "required": ["address"], "additionalProperties": false,
                        "properties": {
                            "address": { "type": "string", "example": "127.0.0.1:50051",
                                "description": "host:port or an http/https URL without user:password; every resolved address on loopback or a --robot-network" },
                            "token": { "type": "string", "pattern": "^[!-~]{0,1024}$", "description": "Bearer token the agent expects (visible ASCII)" },
                            "id": { "type": "string", "pattern": "^[A-Za-z0-9_-]{1,64}$", "description": "Robot id (default: the agent's own id)" }
                        }
                    } } } },
                    "responses": responses(json!({
                        "201": robot_ok("Registered"),
                        "200": robot_ok("Already registered at this address (token updated)")
                    }), &[ADMIN, &[BadRequest, BadAddress, BadRobotId, RobotExists, BodyTooLarge, NotJson, RequestTimeout, Internal]])
                }
            },
            "/v1/robots/{id}": {
                "get": {
                    "summary": "One robot (admin)", "tags": ["robots"], "parameters": [id_param()],
                    "responses": responses(json!({ "200": robot_ok("The robot") }), &[ADMIN, PATH_ID, &[NotFound, Internal]])
                },
                "delete": {
                    "summary": "Unregister a robot (admin)", "tags": ["robots"], "parameters": [id_param()],
                    "responses": responses(json!({ "204": { "description": "Removed" } }),
                        &[ADMIN, PATH_ID, &[NotFound, RobotBusy, Internal]])
                }
            },
            "/v1/robots/{id}/reset": {
                "post": {
                    "summary": "Acknowledge a robot's fault and re-engage its arm (the agent's Reset; admin)", "tags": ["robots"], "parameters": [id_param()],
                    "responses": responses(json!({
                        "200": json_ok("Reset; the robot as checked right after", json!({
                            "type": "object", "required": ["robot", "previous_fault"],
                            "properties": { "robot": { "$ref": "#/components/schemas/Robot" },
                                "previous_fault": { "type": "string", "nullable": true } } }))
                    }), &[ADMIN, PATH_ID, &[NotFound, RobotBusy, RobotStillFaulted, RobotUnreachable]])
                }
            },
            "/v1/robots/{id}/sheet": {
                "post": {
                    "summary": "The operator put a fresh sheet on the robot's board: it takes new jobs again (the agent's SheetChanged; admin)", "tags": ["robots"], "parameters": [id_param()],
                    "responses": responses(json!({
                        "200": json_ok("Confirmed; the robot as checked right after", json!({
                            "type": "object", "required": ["robot", "was_used", "previous_job"],
                            "properties": { "robot": { "$ref": "#/components/schemas/Robot" },
                                "was_used": { "type": "boolean", "description": "false: the sheet was already fresh" },
                                "previous_job": { "type": "string", "nullable": true, "description": "The job whose drawing was taken off" } } }))
                    }), &[ADMIN, PATH_ID, &[NotFound, RobotBusy, RobotUnreachable]])
                }
            },
            "/v1/robots/{id}/test": {
                "post": {
                    "summary": "Draw the calibration test pattern on a free robot with a fresh sheet: a frame 10 mm inside the canvas, a centre cross, a circle and a 100 mm scale bar (admin). Answers at once; the robot's `test` record follows the drawing", "tags": ["robots"], "parameters": [id_param()],
                    "responses": responses(json!({
                        "202": json_ok("Started", json!({
                            "type": "object", "required": ["test"],
                            "properties": { "test": { "$ref": "#/components/schemas/TestPattern" } } }))
                    }), &[ADMIN, PATH_ID, &[NotFound, RobotBusy]])
                }
            },
            "/v1/robots/{id}/test.png": {
                "get": {
                    "summary": "What the robot drew of its last test pattern (from its agent; admin)", "tags": ["robots"], "parameters": [id_param()],
                    "responses": responses(json!({
                        "200": { "description": "The drawing", "content": { "image/png": { "schema": { "type": "string", "format": "binary" } } } }
                    }), &[ADMIN, PATH_ID, &[NotFound, RobotBusy, RobotUnreachable]])
                }
            },
            "/v1/queue": {
                "get": {
                    "summary": "Every job not yet final, oldest first, with its place in line (admin)", "tags": ["robots"],
                    "responses": responses(json!({
                        "200": json_ok("The queue", json!({
                            "type": "object", "required": ["jobs"],
                            "properties": { "jobs": { "type": "array", "items": { "$ref": "#/components/schemas/Job" } } } }))
                    }), &[ADMIN, &[Internal]])
                }
            },
            "/v1/stats": {
                "get": {
                    "summary": "Portraits done, median time to portrait and per stage, drawings per robot, since a moment (admin)", "tags": ["robots"],
                    "parameters": [{ "name": "since", "in": "query", "description": "RFC 3339; default midnight UTC today", "schema": { "type": "string", "format": "date-time" } }],
                    "responses": responses(json!({
                        "200": json_ok("The numbers", json!({ "$ref": "#/components/schemas/Stats" }))
                    }), &[ADMIN, &[BadRequest, Internal]])
                }
            },
            "/v1/jobs/{id}/retry": {
                "post": {
                    "summary": "Send a failed or canceled job round again, from its plan, sketch or face crop (admin)", "tags": ["jobs"], "parameters": [id_param()],
                    "responses": responses(json!({ "200": job_ok("Back in the queue") }),
                        &[ADMIN, PATH_ID, &[NotFound, JobNotFinal, InputsGone, Internal]])
                }
            }
    })
}

/// The operator's pause, resume and restart of a drawing.
fn hold_paths() -> Value {
    json!({
            "/v1/jobs/{id}/pause": {
                "post": {
                    "summary": "Pause a drawing: controlled stop, pen up, the arm holds (admin)", "tags": ["jobs"], "parameters": [id_param()],
                    "responses": responses(json!({ "200": job_ok("Paused (the job's paused field is set)") }),
                        &[ADMIN, PATH_ID, &[NotFound, JobNotDrawing, RobotUnreachable, Internal]])
                }
            },
            "/v1/jobs/{id}/resume": {
                "post": {
                    "summary": "Resume a paused drawing from the interrupted stroke, after the robot's start-pose check (admin)", "tags": ["jobs"], "parameters": [id_param()],
                    "responses": responses(json!({ "200": job_ok("Drawing again") }),
                        &[ADMIN, PATH_ID, &[NotFound, JobNotDrawing, JobNotPaused, ResumeRefused, RobotUnreachable, Internal]])
                }
            },
            "/v1/jobs/{id}/restart": {
                "post": {
                    "summary": "Continue a failed or canceled drawing on its robot from a stroke (admin)", "tags": ["jobs"], "parameters": [id_param()],
                    "requestBody": { "required": true, "content": { "application/json": { "schema": {
                        "type": "object", "required": ["from_stroke"], "additionalProperties": false,
                        "properties": { "from_stroke": { "type": "integer", "minimum": 0, "description": "0-based stroke of the plan to draw first" } } } } } },
                    "responses": responses(json!({ "200": job_ok("Back in the queue for its robot") }),
                        &[ADMIN, PATH_ID, &[BadRequest, BadStroke, NotFound, JobNotRestartable, InputsGone, BodyTooLarge, NotJson, RequestTimeout, Internal]])
                }
            }
    })
}

fn service_paths() -> Value {
    json!({
            "/healthz": { "get": { "summary": "Liveness and database check", "tags": ["service"], "security": [{}],
                "responses": responses(json!({
                    "200": json_ok("Healthy", json!({ "$ref": "#/components/schemas/Health" })),
                    "503": json_ok("Database unavailable", json!({ "$ref": "#/components/schemas/Health" }))
                }), &[]) } },
            "/metrics": { "get": { "summary": "Prometheus metrics (OpenMetrics text)", "tags": ["service"], "security": [{}],
                "responses": responses(json!({
                    "200": { "description": "Metrics", "content": { "application/openmetrics-text": { "schema": { "type": "string" } } } }
                }), &[&[Internal]]) } },
            "/openapi.json": { "get": { "summary": "This document", "tags": ["service"], "security": [{}],
                "responses": responses(json!({ "200": json_ok("OpenAPI 3 document", json!({ "type": "object" })) }), &[]) } },
            "/v1/config": { "get": { "summary": "Public settings the web client shows before an upload (consent wording)", "tags": ["service"], "security": [{}],
                "responses": responses(json!({ "200": json_ok("Settings", json!({ "$ref": "#/components/schemas/PublicConfig" })) }), &[]) } },
            "/": static_file("The web client (HTML)", "text/html"),
            "/jobs/{id}": { "get": { "summary": "The web client following one job (a link a visitor can reopen)", "tags": ["service"], "security": [{}],
                "parameters": [id_param()],
                "responses": responses(json!({
                    "200": { "description": "HTML page", "content": { "text/html": { "schema": { "type": "string" } } } }
                }), &[]) } },
            "/operator": static_file("The operator page (it asks for the admin key and calls the admin endpoints)", "text/html"),
            "/app.js": static_file("The web client's script", "text/javascript"),
            "/operator.js": static_file("The operator page's script", "text/javascript"),
            "/app.css": static_file("The pages' style sheet", "text/css"),
            "/favicon.svg": static_file("The icon", "image/svg+xml"),
            "/favicon.ico": static_file("The icon (SVG, for browsers that ask for this name)", "image/svg+xml")
    })
}

fn components(state_enum: &Value) -> Value {
    let all_codes: Vec<&str> = ErrorCode::ALL.iter().map(|c| c.as_str()).collect();
    json!({
            "securitySchemes": { "bearer": { "type": "http", "scheme": "bearer", "description": "Client API key, or the admin key for /v1/robots" } },
            "schemas": {
                "Error": {
                    "type": "object", "required": ["error"],
                    "properties": { "error": { "type": "object", "required": ["code", "message"],
                        "properties": { "code": { "$ref": "#/components/schemas/ErrorCode" }, "message": { "type": "string" } } } }
                },
                "ErrorCode": { "type": "string", "enum": all_codes,
                    "description": "Every code the service uses, in API errors and in a failed or canceled job's `error.code`" },
                "Health": {
                    "type": "object", "required": ["status", "database", "robots", "accepting_jobs"],
                    "properties": {
                        "status": { "type": "string", "enum": ["ok", "degraded"] },
                        "database": { "type": "string", "enum": ["ok", "unavailable"] },
                        "robots": { "type": "object", "required": ["total", "healthy", "idle", "drawing"], "properties": {
                            "total": { "type": "integer" },
                            "healthy": { "type": "integer", "description": "answering health checks (also a faulted robot, or one waiting for fresh paper)" },
                            "idle": { "type": "integer", "description": "able to take a job now" },
                            "drawing": { "type": "integer" } } },
                        "accepting_jobs": { "type": "boolean" }
                    }
                },
                "Job": {
                    "type": "object",
                    "required": ["id", "state", "created_at", "updated_at", "timings_ms", "robot_id", "progress", "error", "links"],
                    "properties": {
                        "id": { "type": "string" },
                        "state": { "type": "string", "enum": state_enum },
                        "created_at": { "type": "string", "format": "date-time" },
                        "updated_at": { "type": "string", "format": "date-time" },
                        "timings_ms": { "type": "object", "properties": {
                            "face": { "type": "number", "nullable": true }, "sketch": { "type": "number", "nullable": true },
                            "strokes": { "type": "number", "nullable": true }, "planning": { "type": "number", "nullable": true },
                            "ik": { "type": "number", "nullable": true } } },
                        "robot_id": { "type": "string", "nullable": true },
                        "progress": { "type": "object", "required": ["strokes_done", "strokes_total"], "properties": {
                            "strokes_done": { "type": "integer" }, "strokes_total": { "type": "integer" } } },
                        "queue_position": { "type": "integer", "nullable": true, "description": "1-based among jobs not yet drawing" },
                        "eta_s": { "type": "number", "nullable": true, "description": "Seconds of drawing left" },
                        "attempts": { "type": "integer", "description": "Drawings started" },
                        "sketch_backend": { "type": "string", "nullable": true },
                        "fallback_reason": { "type": "string", "nullable": true, "description": "Why the local generator replaced Gemini" },
                        "error": { "type": "object", "nullable": true, "required": ["code", "message"], "properties": {
                            "code": { "$ref": "#/components/schemas/ErrorCode" }, "message": { "type": "string" } } },
                        "paused": { "type": "object", "nullable": true, "description": "Set while an operator has paused the drawing",
                            "properties": { "since": { "type": "string", "format": "date-time" }, "stroke": { "type": "integer", "description": "The stroke it continues with (0-based)" } } },
                        "first_stroke": { "type": "integer", "description": "The stroke the drawing started from (0, or an operator's restart)" },
                        "artifacts_expired_at": { "type": "string", "format": "date-time", "nullable": true, "description": "When the sketch, plan and drawing were deleted by the expiry setting" },
                        "links": { "type": "object", "required": ["self"], "properties": {
                            "self": { "type": "string" }, "cancel": { "type": "string" }, "sketch": { "type": "string" },
                            "plan": { "type": "string" }, "plan_json": { "type": "string" }, "drawing": { "type": "string" } } }
                    }
                },
                "Stats": {
                    "type": "object",
                    "properties": {
                        "since": { "type": "string", "format": "date-time" },
                        "portraits_done": { "type": "integer" }, "failed": { "type": "integer" }, "canceled": { "type": "integer" },
                        "waiting": { "type": "integer", "description": "Jobs queued … ready now" },
                        "drawing": { "type": "integer", "description": "Jobs drawing now" },
                        "median_time_to_portrait_s": { "type": "number", "nullable": true, "description": "Upload to finished drawing" },
                        "stage_median_ms": { "type": "object", "additionalProperties": { "type": "number" },
                            "description": "face, sketch, strokes, planning, ik, draw" },
                        "drawings_by_robot": { "type": "object", "additionalProperties": { "type": "integer" } }
                    }
                },
                "PublicConfig": {
                    "type": "object",
                    "required": ["sketch_backend", "photo_retention_s", "artifact_retention_s", "max_upload_bytes", "max_draw_attempts", "api_key_required", "admin_key_required"],
                    "properties": {
                        "sketch_backend": { "type": "string", "enum": ["gemini", "local"], "description": "gemini: face crops are sent to Google's Gemini API" },
                        "photo_retention_s": { "type": "integer", "description": "Seconds the photo and face crop are kept once the sketch exists (0: deleted at once)" },
                        "artifact_retention_s": { "type": "integer", "nullable": true, "description": "Seconds sketches, plans and drawings are kept; null: until an operator deletes them" },
                        "max_upload_bytes": { "type": "integer" },
                        "max_draw_attempts": { "type": "integer", "description": "Drawings started for one job before it fails" },
                        "api_key_required": { "type": "boolean" },
                        "admin_key_required": { "type": "boolean", "description": "false: no admin key is configured, and the fleet endpoints answer this machine's own tools and pages without one" }
                    }
                },
                "Event": { "type": "object", "properties": {
                    "at": { "type": "string", "format": "date-time" }, "kind": { "type": "string" },
                    "robot_id": { "type": "string", "nullable": true }, "detail": { "type": "string", "nullable": true } } },
                "TestPattern": {
                    "type": "object", "required": ["id", "state", "strokes_done", "strokes_total", "started_at"],
                    "properties": {
                        "id": { "type": "string" },
                        "state": { "type": "string", "enum": ["drawing", "done", "aborted", "failed"] },
                        "strokes_done": { "type": "integer" }, "strokes_total": { "type": "integer" },
                        "error": { "type": "string", "nullable": true }, "started_at": { "type": "string" }
                    }
                },
                "Robot": {
                    "type": "object", "required": ["id", "address", "state", "healthy"],
                    "properties": {
                        "id": { "type": "string" }, "address": { "type": "string" },
                        "state": { "type": "string", "enum": ["idle", "needs_sheet", "drawing", "busy", "fault", "unhealthy", "unknown"], "description": "needs_sheet: idle, but the sheet on its board has a drawing on it; it takes new jobs once the operator confirms a fresh sheet (POST /v1/robots/{id}/sheet)" },
                        "healthy": { "type": "boolean" },
                        "current_job": { "type": "string", "nullable": true },
                        "canvas": { "type": "object", "nullable": true, "properties": { "width_mm": { "type": "number" }, "height_mm": { "type": "number" } } },
                        "model": { "type": "string", "nullable": true }, "driver": { "type": "string", "nullable": true },
                        "agent_robot_id": { "type": "string", "nullable": true }, "calibrated": { "type": "boolean", "nullable": true },
                        "fault": { "type": "string", "nullable": true }, "last_seen_at": { "type": "string", "nullable": true },
                        "sheet_used": { "type": "boolean", "description": "The sheet on the board was drawn on and not changed yet (agents started with --sheet-change operator, the default for a real arm)" },
                        "sheet_job": { "type": "string", "nullable": true, "description": "The job whose drawing is on that sheet; null when the sheet was not confirmed since the agent started" },
                        "test": { "allOf": [{ "$ref": "#/components/schemas/TestPattern" }], "nullable": true, "description": "The last test pattern this instance drew on it (POST /v1/robots/{id}/test)" },
                        "last_error": { "type": "string", "nullable": true }, "consecutive_failures": { "type": "integer" },
                        "source": { "type": "string", "enum": ["flag", "api"] }, "has_token": { "type": "boolean" },
                        "calibration_source": { "type": "string", "nullable": true, "description": "The agent's board calibration (a file, or the built-in default)" },
                        "driven_here": { "type": "boolean", "description": "Only when instances share the fleet (PostgreSQL): whether this instance holds the robot's lease. When false, the other fields are the holder's last record of the robot." }
                    }
                }
            }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every `(path, method, status, code)` the document's operations promise.
    fn promised(doc: &Value) -> Vec<(String, String, u16, String)> {
        let mut out = Vec::new();
        for (path, ops) in doc["paths"].as_object().unwrap() {
            for (method, op) in ops.as_object().unwrap() {
                for (status, resp) in op["responses"].as_object().unwrap() {
                    let schema = &resp["content"]["application/json"]["schema"];
                    let Some(parts) = schema["allOf"].as_array() else { continue };
                    for code in parts[1]["properties"]["error"]["properties"]["code"]["enum"]
                        .as_array()
                        .unwrap()
                    {
                        out.push((
                            path.clone(),
                            method.clone(),
                            status.parse().unwrap(),
                            code.as_str().unwrap().to_string(),
                        ));
                    }
                }
            }
        }
        out
    }

    #[test]
    fn every_error_code_is_in_the_document() {
        let doc = document();
        let listed: Vec<&str> = doc["components"]["schemas"]["ErrorCode"]["enum"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        for code in ErrorCode::ALL {
            assert!(listed.contains(&code.as_str()), "{code} missing from the ErrorCode schema");
        }
        assert_eq!(listed.len(), ErrorCode::ALL.len());
    }

    /// A code the API answers with (a status other than 500, or `internal` itself) is
    /// promised by at least one operation, under the status it carries; the codes only failed
    /// jobs carry are in the `ErrorCode` schema (above) and nowhere else.
    #[test]
    fn every_api_code_is_promised_by_an_operation_under_its_status() {
        let doc = document();
        let promised = promised(&doc);
        for code in ErrorCode::ALL {
            // `method_not_allowed` answers the methods no operation has (said in `info`).
            let api = (code.http_status() != 500 || *code == ErrorCode::Internal)
                && *code != ErrorCode::MethodNotAllowed;
            let ops: Vec<_> = promised.iter().filter(|p| p.3 == code.as_str()).collect();
            if api {
                assert!(!ops.is_empty(), "no operation answers {code}");
            } else {
                assert!(ops.is_empty(), "{code} is a job's code, not an API answer: {ops:?}");
            }
            for (path, method, status, _) in ops {
                assert_eq!(*status, code.http_status(), "{method} {path} lists {code}");
            }
        }
        // Every operation can be refused for its headers, before routing.
        let ops = doc["paths"].as_object().unwrap().values().flat_map(|o| o.as_object().unwrap());
        for (method, op) in ops {
            assert!(op["responses"]["431"].is_object(), "{method} without 431");
        }
    }

    /// Each `.route(path, get(..).post(..))` of the router is documented, read from the
    /// router's source so a new route cannot be forgotten here.
    #[test]
    fn every_route_of_the_router_is_documented() {
        let doc = document();
        let src = include_str!("api/mod.rs");
        let mut seen = 0;
        for chunk in src.split(".route(\"").skip(1) {
            let path = &chunk[..chunk.find('"').unwrap()];
            let call = &chunk[..chunk.find("))").map_or(chunk.len(), |i| i + 2)];
            for method in ["get", "post", "delete", "put", "patch"] {
                let used = call.match_indices(&format!("{method}(")).any(|(i, _)| {
                    i == 0
                        || !call.as_bytes()[i - 1].is_ascii_alphanumeric()
                            && call.as_bytes()[i - 1] != b'_'
                });
                if used {
                    seen += 1;
                    assert!(
                        doc["paths"][path][method].is_object(),
                        "{method} {path} not documented"
                    );
                }
            }
        }
        assert!(seen >= 20, "only {seen} routes found in the router's source");
    }
}
