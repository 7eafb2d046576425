//! The ARM-95's Motorcortex controller driver — not part of this build.
//!
//! Talking to Motorcortex needs a WebSocket + TLS + protobuf client for its parameter tree
//! (`root/ManipulatorControl/...`) that no Rust crate provides yet; that
//! client is a later issue. Until then selecting this driver fails at start with a clear error
//! instead of pretending to draw.

use std::time::Instant;

use super::{Driver, DriverError, DriverKind, Feedback};
use crate::model::Joints;

/// Placeholder for the Motorcortex link; [`MotorcortexDriver::connect`] always refuses.
#[derive(Debug)]
pub struct MotorcortexDriver {
    _private: (),
}

fn not_available() -> DriverError {
    DriverError::NotAvailable(
        "driver motorcortex is not available in this build (the Motorcortex \
         WebSocket/protobuf link is not implemented yet); use --driver sim"
            .to_string(),
    )
}

impl MotorcortexDriver {
    pub fn connect() -> Result<Self, DriverError> {
        Err(not_available())
    }
}

impl Driver for MotorcortexDriver {
    fn kind(&self) -> DriverKind {
        DriverKind::Motorcortex
    }
    fn engage(&mut self, _cycle_s: f64, _deadline: Instant) -> Result<Joints, DriverError> {
        Err(not_available())
    }
    fn command(&mut self, _seq: u64, _q: &Joints, _deadline: Instant) -> Result<(), DriverError> {
        Err(not_available())
    }
    fn feedback(
        &mut self,
        _out: &mut Vec<Feedback>,
        _deadline: Option<Instant>,
    ) -> Result<(), DriverError> {
        Err(not_available())
    }
    fn stop(&mut self) {}
    fn last_actual(&self) -> Option<Joints> {
        None
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn connect_refuses_with_a_clear_message() {
        let err = super::MotorcortexDriver::connect().unwrap_err();
        assert_eq!(err.code(), "driver_not_available");
        assert!(err.to_string().contains("not available in this build"), "{err}");
    }
}
