//! The OpenAPI 3.0 description of every endpoint, served at `/openapi.json`.
//!
//! Hand-written: the API is small and its job JSON is a contract, so the document is kept
//! next to the routes and a test checks that every route appears here.

use serde_json::{Value, json};

fn err(desc: &str) -> Value {
    json!({ "description": desc, "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Error" } } } })
}

fn job_ok(desc: &str) -> Value {
    json!({ "description": desc, "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Job" } } } })
}

fn id_param() -> Value {
    json!({ "name": "id", "in": "path", "required": true, "schema": { "type": "string" } })
}

fn artifact(summary: &str, mime: &str) -> Value {
    json!({ "get": {
        "summary": summary, "tags": ["jobs"], "parameters": [id_param()],
        "responses": {
            "200": { "description": "The artifact", "content": { mime: { "schema": { "type": "string", "format": "binary" } } } },
            "401": err("Missing or invalid API key"),
            "404": err("No such job, or the artifact does not exist (yet)"),
            "429": err("Rate limited")
        }
    }})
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
            "description": "Upload a selfie, follow the job while a robot arm draws the portrait, fetch the sketch, plan and drawing."
        },
        "servers": [{ "url": "/" }],
        "security": [{}, { "bearer": [] }],
        "tags": [{ "name": "jobs" }, { "name": "robots" }, { "name": "service" }],
        "paths": {
            "/v1/jobs": {
                "post": {
                    "summary": "Upload a photo; creates a queued job",
                    "tags": ["jobs"],
                    "description": "Send the photo as multipart field `image`, or as the raw request body. The face is detected at once: a photo without a usable face is refused with 422.",
                    "parameters": [{
                        "name": "Idempotency-Key", "in": "header", "required": false,
                        "description": "Retrying with the same key returns the same job (200) instead of creating another.",
                        "schema": { "type": "string", "maxLength": 200 }
                    }],
                    "requestBody": { "required": true, "content": {
                        "multipart/form-data": { "schema": { "type": "object", "required": ["image"], "properties": { "image": { "type": "string", "format": "binary" } } } },
                        "image/jpeg": { "schema": { "type": "string", "format": "binary" } },
                        "image/png": { "schema": { "type": "string", "format": "binary" } },
                        "image/webp": { "schema": { "type": "string", "format": "binary" } },
                        "application/octet-stream": { "schema": { "type": "string", "format": "binary" } }
                    }},
                    "responses": {
                        "202": { "description": "Job created", "headers": { "Location": { "schema": { "type": "string" } } },
                                 "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Job" } } } },
                        "200": job_ok("Same Idempotency-Key as an earlier upload: that job"),
                        "400": err("Malformed upload (no image field, empty body, bad Idempotency-Key)"),
                        "401": err("Missing or invalid API key"),
                        "413": err("Photo larger than the limit (code image_too_large)"),
                        "415": err("Not an image (code not_an_image)"),
                        "422": err("No usable face (codes no_face, face_too_small, corrupt_image, …)"),
                        "429": err("Rate limited; see Retry-After"),
                        "503": err("Too many jobs waiting, or shutting down")
                    }
                },
                "get": {
                    "summary": "List jobs, newest first",
                    "tags": ["jobs"],
                    "parameters": [
                        { "name": "state", "in": "query", "schema": { "type": "string", "enum": state_enum } },
                        { "name": "limit", "in": "query", "schema": { "type": "integer", "minimum": 1, "maximum": 100, "default": 20 } },
                        { "name": "cursor", "in": "query", "description": "next_cursor of the previous page", "schema": { "type": "string" } }
                    ],
                    "responses": {
                        "200": { "description": "A page of jobs", "content": { "application/json": { "schema": {
                            "type": "object", "required": ["jobs", "next_cursor"],
                            "properties": {
                                "jobs": { "type": "array", "items": { "$ref": "#/components/schemas/Job" } },
                                "next_cursor": { "type": "string", "nullable": true }
                            }
                        } } } },
                        "400": err("Bad state, limit or cursor"),
                        "401": err("Missing or invalid API key"),
                        "429": err("Rate limited")
                    }
                }
            },
            "/v1/jobs/{id}": {
                "get": {
                    "summary": "A job: state, timings, queue position, robot, progress, ETA, error, links",
                    "tags": ["jobs"], "parameters": [id_param()],
                    "responses": { "200": job_ok("The job"), "401": err("Missing or invalid API key"), "404": err("No such job"), "429": err("Rate limited") }
                }
            },
            "/v1/jobs/{id}/cancel": {
                "post": {
                    "summary": "Cancel a job in any non-final state (stops its robot when drawing)",
                    "tags": ["jobs"], "parameters": [id_param()],
                    "responses": {
                        "200": job_ok("Canceled"),
                        "401": err("Missing or invalid API key"),
                        "404": err("No such job"),
                        "409": err("Already final (code job_final)"),
                        "429": err("Rate limited")
                    }
                }
            },
            "/v1/jobs/{id}/events": {
                "get": {
                    "summary": "A job's history (created, sketched, dispatched, requeued, …)",
                    "tags": ["jobs"], "parameters": [id_param()],
                    "responses": {
                        "200": { "description": "Events, oldest first", "content": { "application/json": { "schema": {
                            "type": "object", "properties": { "events": { "type": "array", "items": { "$ref": "#/components/schemas/Event" } } }
                        } } } },
                        "401": err("Missing or invalid API key"),
                        "404": err("No such job")
                    }
                }
            },
            "/v1/jobs/{id}/sketch.png": artifact("The line sketch", "image/png"),
            "/v1/jobs/{id}/plan.svg": artifact("The ordered strokes on the canvas", "image/svg+xml"),
            "/v1/jobs/{id}/plan.json": artifact("The canvas plan (plan.json contract)", "application/json"),
            "/v1/jobs/{id}/drawing.png": artifact("What the robot drew (from its agent)", "image/png"),
            "/v1/robots": {
                "get": {
                    "summary": "The fleet: state, current job, health, canvas",
                    "tags": ["robots"],
                    "responses": {
                        "200": { "description": "Robots", "content": { "application/json": { "schema": {
                            "type": "object", "properties": { "robots": { "type": "array", "items": { "$ref": "#/components/schemas/Robot" } } }
                        } } } },
                        "401": err("Missing or invalid key"), "403": err("Not the admin key")
                    }
                },
                "post": {
                    "summary": "Register a robot agent",
                    "tags": ["robots"],
                    "requestBody": { "required": true, "content": { "application/json": { "schema": {
                        "type": "object", "required": ["address"],
                        "properties": {
                            "address": { "type": "string", "example": "127.0.0.1:50051" },
                            "token": { "type": "string", "description": "Bearer token the agent expects" },
                            "id": { "type": "string", "description": "Robot id (default: the agent's own id)" }
                        }
                    } } } },
                    "responses": {
                        "201": { "description": "Registered", "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Robot" } } } },
                        "200": { "description": "Already registered (token updated)", "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Robot" } } } },
                        "400": err("Bad address or body"),
                        "401": err("Missing or invalid key"), "403": err("Not the admin key")
                    }
                }
            },
            "/v1/robots/{id}": {
                "get": {
                    "summary": "One robot", "tags": ["robots"], "parameters": [id_param()],
                    "responses": {
                        "200": { "description": "The robot", "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Robot" } } } },
                        "401": err("Missing or invalid key"), "403": err("Not the admin key"), "404": err("No such robot")
                    }
                },
                "delete": {
                    "summary": "Unregister a robot", "tags": ["robots"], "parameters": [id_param()],
                    "responses": {
                        "204": { "description": "Removed" },
                        "401": err("Missing or invalid key"), "403": err("Not the admin key"),
                        "404": err("No such robot"), "409": err("The robot is drawing a job (code robot_busy)")
                    }
                }
            },
            "/v1/robots/{id}/reset": {
                "post": {
                    "summary": "Acknowledge a robot's fault and re-engage its arm (the agent's Reset)", "tags": ["robots"], "parameters": [id_param()],
                    "responses": {
                        "200": { "description": "Reset; the robot as checked right after", "content": { "application/json": { "schema": {
                            "type": "object", "properties": { "robot": { "$ref": "#/components/schemas/Robot" },
                                "previous_fault": { "type": "string", "nullable": true } } } } } },
                        "401": err("Missing or invalid key"), "403": err("Not the admin key"), "404": err("No such robot"),
                        "409": err("The robot is drawing (code robot_busy)"),
                        "502": err("The arm still cannot be engaged (robot_still_faulted) or the agent did not answer (robot_unreachable)")
                    }
                }
            },
            "/v1/queue": {
                "get": {
                    "summary": "Every job not yet final, oldest first, with its place in line (admin)", "tags": ["robots"],
                    "responses": {
                        "200": { "description": "The queue", "content": { "application/json": { "schema": {
                            "type": "object", "properties": { "jobs": { "type": "array", "items": { "$ref": "#/components/schemas/Job" } } } } } } },
                        "401": err("Missing or invalid key"), "403": err("Not the admin key")
                    }
                }
            },
            "/v1/stats": {
                "get": {
                    "summary": "Portraits done, median time to portrait and per stage, drawings per robot, since a moment (admin)", "tags": ["robots"],
                    "parameters": [{ "name": "since", "in": "query", "description": "RFC 3339; default midnight UTC today", "schema": { "type": "string", "format": "date-time" } }],
                    "responses": {
                        "200": { "description": "The numbers", "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Stats" } } } },
                        "400": err("since is not RFC 3339"),
                        "401": err("Missing or invalid key"), "403": err("Not the admin key")
                    }
                }
            },
            "/v1/jobs/{id}/retry": {
                "post": {
                    "summary": "Send a failed or canceled job round again, from its plan, sketch or face crop (admin)", "tags": ["jobs"], "parameters": [id_param()],
                    "responses": {
                        "200": job_ok("Back in the queue"),
                        "401": err("Missing or invalid key"), "403": err("Not the admin key"), "404": err("No such job"),
                        "409": err("Not failed or canceled (job_not_final), or nothing left to start from (inputs_gone)")
                    }
                }
            },
            "/healthz": { "get": { "summary": "Liveness and database check", "tags": ["service"], "security": [{}],
                "responses": { "200": { "description": "Healthy", "content": { "application/json": { "schema": { "type": "object" } } } },
                               "503": { "description": "Database unavailable", "content": { "application/json": { "schema": { "type": "object" } } } } } } },
            "/metrics": { "get": { "summary": "Prometheus metrics (OpenMetrics text)", "tags": ["service"], "security": [{}],
                "responses": { "200": { "description": "Metrics", "content": { "application/openmetrics-text": { "schema": { "type": "string" } } } } } } },
            "/openapi.json": { "get": { "summary": "This document", "tags": ["service"], "security": [{}],
                "responses": { "200": { "description": "OpenAPI 3 document", "content": { "application/json": { "schema": { "type": "object" } } } } } } },
            "/v1/config": { "get": { "summary": "Public settings the web client shows before an upload (consent wording)", "tags": ["service"], "security": [{}],
                "responses": { "200": { "description": "Settings", "content": { "application/json": { "schema": { "$ref": "#/components/schemas/PublicConfig" } } } } } } },
            "/": { "get": { "summary": "The web client", "tags": ["service"], "security": [{}],
                "responses": { "200": { "description": "HTML page", "content": { "text/html": { "schema": { "type": "string" } } } } } } },
            "/jobs/{id}": { "get": { "summary": "The web client following one job (a link a visitor can reopen)", "tags": ["service"], "security": [{}],
                "parameters": [id_param()],
                "responses": { "200": { "description": "HTML page", "content": { "text/html": { "schema": { "type": "string" } } } } } } },
            "/operator": { "get": { "summary": "The operator page (it asks for the admin key and calls the admin endpoints)", "tags": ["service"], "security": [{}],
                "responses": { "200": { "description": "HTML page", "content": { "text/html": { "schema": { "type": "string" } } } } } } }
        },
        "components": {
            "securitySchemes": { "bearer": { "type": "http", "scheme": "bearer", "description": "Client API key, or the admin key for /v1/robots" } },
            "schemas": {
                "Error": {
                    "type": "object", "required": ["error"],
                    "properties": { "error": { "type": "object", "required": ["code", "message"],
                        "properties": { "code": { "type": "string" }, "message": { "type": "string" } } } }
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
                        "error": { "type": "object", "nullable": true, "properties": { "code": { "type": "string" }, "message": { "type": "string" } } },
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
                    "required": ["sketch_backend", "photo_retention_s", "artifact_retention_s", "max_upload_bytes", "max_draw_attempts", "api_key_required"],
                    "properties": {
                        "sketch_backend": { "type": "string", "enum": ["gemini", "local"], "description": "gemini: face crops are sent to Google's Gemini API" },
                        "photo_retention_s": { "type": "integer", "description": "Seconds the photo and face crop are kept once the sketch exists (0: deleted at once)" },
                        "artifact_retention_s": { "type": "integer", "nullable": true, "description": "Seconds sketches, plans and drawings are kept; null: until an operator deletes them" },
                        "max_upload_bytes": { "type": "integer" },
                        "max_draw_attempts": { "type": "integer", "description": "Drawings started for one job before it fails" },
                        "api_key_required": { "type": "boolean" }
                    }
                },
                "Event": { "type": "object", "properties": {
                    "at": { "type": "string", "format": "date-time" }, "kind": { "type": "string" },
                    "robot_id": { "type": "string", "nullable": true }, "detail": { "type": "string", "nullable": true } } },
                "Robot": {
                    "type": "object", "required": ["id", "address", "state", "healthy"],
                    "properties": {
                        "id": { "type": "string" }, "address": { "type": "string" },
                        "state": { "type": "string", "enum": ["idle", "drawing", "busy", "fault", "unhealthy", "unknown"] },
                        "healthy": { "type": "boolean" },
                        "current_job": { "type": "string", "nullable": true },
                        "canvas": { "type": "object", "nullable": true, "properties": { "width_mm": { "type": "number" }, "height_mm": { "type": "number" } } },
                        "model": { "type": "string", "nullable": true }, "driver": { "type": "string", "nullable": true },
                        "agent_robot_id": { "type": "string", "nullable": true }, "calibrated": { "type": "boolean", "nullable": true },
                        "fault": { "type": "string", "nullable": true }, "last_seen_at": { "type": "string", "nullable": true },
                        "last_error": { "type": "string", "nullable": true }, "consecutive_failures": { "type": "integer" },
                        "source": { "type": "string", "enum": ["flag", "api"] }, "has_token": { "type": "boolean" },
                        "driven_here": { "type": "boolean", "description": "Only when instances share the fleet (PostgreSQL): whether this instance holds the robot's lease. When false, the other fields are the holder's last record of the robot." }
                    }
                }
            }
        }
    })
}
