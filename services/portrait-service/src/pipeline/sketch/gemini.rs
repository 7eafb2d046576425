//! Gemini client (placeholder while local is built).
use super::{Sketch, SketchBackend, SketchError};
use std::sync::Arc;
pub const PAPER_PROMPT: &str = "";
#[derive(Debug, Clone)]
pub struct GeminiConfig {}
impl GeminiConfig {
    pub fn from_env() -> Option<Self> {
        None
    }
}
#[derive(Debug, Default)]
pub struct GeminiStats {}
pub struct GeminiSketcher {
    stats: Arc<GeminiStats>,
}
impl GeminiSketcher {
    pub fn new(_cfg: GeminiConfig) -> Result<Self, SketchError> {
        Ok(Self { stats: Arc::default() })
    }
    pub fn stats_handle(&self) -> Arc<GeminiStats> {
        self.stats.clone()
    }
}
#[async_trait::async_trait]
impl SketchBackend for GeminiSketcher {
    fn name(&self) -> &'static str {
        "gemini"
    }
    async fn sketch(&self, _face: &image::GrayImage) -> Result<Sketch, SketchError> {
        Err(SketchError::Config("x".into()))
    }
}
