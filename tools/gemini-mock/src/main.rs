//! `gemini-mock` binary: serves the mock on a loopback port.
fn main() {}
