//! Helpers shared by the whole-system tests: start real binaries, wait for readiness.
