//! The real stages: OpenCV Haar face detection, Gemini/local sketching, the strokes planner.

use super::stages::Stages;
use crate::config::Config;

/// Builds the production stages from the configuration.
pub fn real_stages(_config: &Config) -> anyhow::Result<Stages> {
    anyhow::bail!("the image pipeline has not been merged into this build yet")
}
