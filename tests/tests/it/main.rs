//! Whole-system tests in one binary: the real `portrait-service` and `robot-agent` binaries,
//! real SQLite and PostgreSQL, real gRPC and the Gemini mock; `painter_system_tests` (the crate's library)
//! is the support code.

mod faults;
mod fleet;
mod flow;
mod hold;
