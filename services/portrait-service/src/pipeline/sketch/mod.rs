//! Sketch generation: face crop → black-on-white line portrait, by Gemini (the paper's stage) or
//! by an offline classical generator, behind one trait so either can be swapped in.

use crate::model::ErrorCode;
pub use crate::model::SketchBackendChoice;
use std::{fmt, sync::Arc};

use image::GrayImage;

pub mod gemini;
pub mod local;

pub use gemini::{GeminiConfig, GeminiSketcher, GeminiStats, PAPER_PROMPT};
pub use local::{LocalSketchConfig, LocalSketcher, local_sketch};

/// A generated line portrait.
#[derive(Clone)]
pub struct Sketch {
    /// Black lines (≈0) on white (255).
    pub image: GrayImage,
    /// Backend that drew it: "gemini" or "local".
    pub backend: String,
    /// Set when the primary backend failed and this came from the fallback: the primary's error.
    pub fallback_reason: Option<String>,
}

impl fmt::Debug for Sketch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Sketch")
            .field("image", &format_args!("{}×{}", self.image.width(), self.image.height()))
            .field("backend", &self.backend)
            .field("fallback_reason", &self.fallback_reason)
            .finish()
    }
}

/// Something that turns a face crop into a line sketch.
#[async_trait::async_trait]
pub trait SketchBackend: Send + Sync {
    fn name(&self) -> &'static str;
    async fn sketch(&self, face: &GrayImage) -> Result<Sketch, SketchError>;
}

/// Why a sketch could not be produced. Messages never contain the API key.
#[derive(Debug, Clone, thiserror::Error)]
pub enum SketchError {
    #[error("Gemini returned no image (finishReason {finish_reason}){}", opt_msg(.message))]
    GeminiNoImage { finish_reason: String, message: Option<String> },
    #[error("Gemini's safety filter withheld the image{}", opt_msg(.message))]
    GeminiImageSafety { message: Option<String> },
    #[error("Gemini blocked the request (blockReason {reason}){}", opt_msg(.message))]
    GeminiBlocked { reason: String, message: Option<String> },
    #[error("Gemini answered with text instead of an image: {text}")]
    GeminiTextOnly { text: String },
    #[error("Gemini stopped without an image (finishReason {reason}){}", opt_msg(.message))]
    GeminiFinish { reason: String, message: Option<String> },
    #[error("Gemini rejected the API key (HTTP {status} {api_status}): {message}")]
    GeminiAuth { status: u16, api_status: String, message: String },
    #[error("Gemini quota exhausted (HTTP 429): {message}")]
    GeminiQuota { message: String },
    #[error(
        "Gemini request failed (HTTP {status} {api_status}) after {attempts} attempt(s): {message}"
    )]
    GeminiHttp { status: u16, api_status: String, message: String, attempts: u32 },
    #[error("Gemini could not be reached after {attempts} attempt(s): {message}")]
    GeminiTransport { message: String, attempts: u32 },
    #[error("Gemini did not answer within {seconds:.1} s")]
    GeminiTimeout { seconds: f64 },
    #[error("Gemini's answer could not be used: {0}")]
    GeminiBadResponse(String),
    #[error("Sketch backend misconfigured: {0}")]
    Config(String),
    #[error("The local sketch generator failed: {0}")]
    LocalFailed(String),
}

fn opt_msg(m: &Option<String>) -> String {
    m.as_ref().map(|m| format!(": {m}")).unwrap_or_default()
}

impl SketchError {
    /// Stable machine-readable code for API error bodies and metrics labels.
    pub fn code(&self) -> &'static str {
        self.error_code().as_str()
    }

    /// The code as the typed [`ErrorCode`].
    pub fn error_code(&self) -> ErrorCode {
        match self {
            SketchError::GeminiNoImage { .. } => ErrorCode::GeminiNoImage,
            SketchError::GeminiImageSafety { .. } => ErrorCode::GeminiImageSafety,
            SketchError::GeminiBlocked { .. } => ErrorCode::GeminiBlocked,
            SketchError::GeminiTextOnly { .. } => ErrorCode::GeminiTextOnly,
            SketchError::GeminiFinish { .. } => ErrorCode::GeminiFinish,
            SketchError::GeminiAuth { .. } => ErrorCode::GeminiAuth,
            SketchError::GeminiQuota { .. } => ErrorCode::GeminiQuota,
            SketchError::GeminiHttp { .. } => ErrorCode::GeminiHttp,
            SketchError::GeminiTransport { .. } => ErrorCode::GeminiTransport,
            SketchError::GeminiTimeout { .. } => ErrorCode::GeminiTimeout,
            SketchError::GeminiBadResponse(_) => ErrorCode::GeminiBadResponse,
            SketchError::Config(_) => ErrorCode::SketchConfig,
            SketchError::LocalFailed(_) => ErrorCode::LocalFailed,
        }
    }
}

/// Predicate deciding which primary failures fall back.
pub type FallbackFilter = Arc<dyn Fn(&SketchError) -> bool + Send + Sync>;

/// Tries `primary`; on a failure accepted by the filter (all, by default) returns `fallback`'s
/// sketch with the primary's error as `fallback_reason`.
#[derive(Clone)]
pub struct FallbackSketcher {
    pub primary: Arc<dyn SketchBackend>,
    pub fallback: Arc<dyn SketchBackend>,
    filter: FallbackFilter,
}

impl fmt::Debug for FallbackSketcher {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FallbackSketcher")
            .field("primary", &self.primary.name())
            .field("fallback", &self.fallback.name())
            .finish_non_exhaustive()
    }
}

impl FallbackSketcher {
    pub fn new(primary: Arc<dyn SketchBackend>, fallback: Arc<dyn SketchBackend>) -> Self {
        Self { primary, fallback, filter: Arc::new(|_| true) }
    }

    /// Falls back only on errors for which `filter` returns true; others are returned as is.
    pub fn with_filter(
        mut self,
        filter: impl Fn(&SketchError) -> bool + Send + Sync + 'static,
    ) -> Self {
        self.filter = Arc::new(filter);
        self
    }
}

#[async_trait::async_trait]
impl SketchBackend for FallbackSketcher {
    fn name(&self) -> &'static str {
        self.primary.name()
    }

    async fn sketch(&self, face: &GrayImage) -> Result<Sketch, SketchError> {
        match self.primary.sketch(face).await {
            Ok(s) => Ok(s),
            Err(e) if (self.filter)(&e) => {
                tracing::warn!(
                    primary = self.primary.name(),
                    fallback = self.fallback.name(),
                    code = %e.code(),
                    error = %e,
                    "sketch backend failed, using fallback"
                );
                let mut s = self.fallback.sketch(face).await?;
                s.fallback_reason = Some(format!("{}: {e}", e.code()));
                Ok(s)
            }
            Err(e) => Err(e),
        }
    }
}

/// A ready sketch backend plus the Gemini counters when Gemini is in use (for `/metrics`).
#[derive(Clone)]
pub struct SketchSetup {
    pub backend: Arc<dyn SketchBackend>,
    pub gemini_stats: Option<Arc<GeminiStats>>,
}

impl fmt::Debug for SketchSetup {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SketchSetup")
            .field("backend", &self.backend.name())
            .field("gemini", &self.gemini_stats.is_some())
            .finish()
    }
}

/// Builds the backend from the environment (`GEMINI_API_KEY`, `GOOGLE_GEMINI_BASE_URL`, …).
pub fn sketch_backend_from_env(
    choice: SketchBackendChoice,
    local: LocalSketchConfig,
) -> Result<SketchSetup, SketchError> {
    sketch_backend(choice, GeminiConfig::from_env(), local)
}

/// Same as [`sketch_backend_from_env`] with an explicit Gemini configuration (`None` = no key).
pub fn sketch_backend(
    choice: SketchBackendChoice,
    gemini: Option<GeminiConfig>,
    local: LocalSketchConfig,
) -> Result<SketchSetup, SketchError> {
    let local: Arc<dyn SketchBackend> = Arc::new(LocalSketcher::new(local));
    match (choice, gemini) {
        (SketchBackendChoice::Local, _) | (SketchBackendChoice::Auto, None) => {
            Ok(SketchSetup { backend: local, gemini_stats: None })
        }
        (SketchBackendChoice::Gemini, None) => {
            Err(SketchError::Config("the gemini backend needs GEMINI_API_KEY".into()))
        }
        // `gemini` and `auto` differ only without a key: a failed Gemini call falls back to
        // the local generator either way, so a visitor always gets a portrait.
        (SketchBackendChoice::Auto | SketchBackendChoice::Gemini, Some(cfg)) => {
            let g = Arc::new(GeminiSketcher::new(cfg)?);
            let stats = g.stats_handle();
            let backend: Arc<dyn SketchBackend> = Arc::new(FallbackSketcher::new(g, local));
            Ok(SketchSetup { backend, gemini_stats: Some(stats) })
        }
    }
}
