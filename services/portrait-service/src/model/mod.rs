//! The service's vocabulary, below everything else: job states, artifact kinds, error codes,
//! the store clock and how timestamps are written. Plain data; imports nothing of the crate.

mod codes;
mod places;
mod text;

pub use codes::ErrorCode;
pub use places::{Place, Places};
pub use text::{MAX_FOREIGN_TEXT, clean_text, valid_robot_id};

use serde::Serialize;

/// Job states (**contract**: the `state` of the job JSON and the `jobs.state` column).
///
/// Decoding a row with any other value is an error, never a silent default: the CHECK
/// constraint keeps the column inside this set, and a value outside it means the database
/// was written by something else.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, sqlx::Type)]
#[serde(rename_all = "lowercase")]
#[sqlx(type_name = "TEXT", rename_all = "lowercase")]
pub enum JobState {
    Queued,
    Sketching,
    Planning,
    Ready,
    Drawing,
    Done,
    Failed,
    Canceled,
}

impl JobState {
    pub const ALL: [JobState; 8] = [
        JobState::Queued,
        JobState::Sketching,
        JobState::Planning,
        JobState::Ready,
        JobState::Drawing,
        JobState::Done,
        JobState::Failed,
        JobState::Canceled,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Sketching => "sketching",
            JobState::Planning => "planning",
            JobState::Ready => "ready",
            JobState::Drawing => "drawing",
            JobState::Done => "done",
            JobState::Failed => "failed",
            JobState::Canceled => "canceled",
        }
    }

    pub fn parse(s: &str) -> Option<JobState> {
        JobState::ALL.into_iter().find(|st| st.as_str() == s)
    }

    /// Final states never change again.
    pub fn is_final(self) -> bool {
        matches!(self, JobState::Done | JobState::Failed | JobState::Canceled)
    }

    /// Waiting for a robot (queued … ready): these have a queue position.
    pub fn is_waiting(self) -> bool {
        matches!(
            self,
            JobState::Queued | JobState::Sketching | JobState::Planning | JobState::Ready
        )
    }
}

impl std::fmt::Display for JobState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Artifact kinds kept per job (the `artifacts.kind` column).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, sqlx::Type)]
#[serde(rename_all = "snake_case")]
#[sqlx(type_name = "TEXT", rename_all = "snake_case")]
pub enum ArtifactKind {
    /// The uploaded photo, deleted once the sketch exists (privacy).
    Photo,
    /// The face crop (PNG), deleted with the photo.
    Face,
    Sketch,
    PlanSvg,
    PlanJson,
    Drawing,
}

impl ArtifactKind {
    pub fn as_str(self) -> &'static str {
        match self {
            ArtifactKind::Photo => "photo",
            ArtifactKind::Face => "face",
            ArtifactKind::Sketch => "sketch",
            ArtifactKind::PlanSvg => "plan_svg",
            ArtifactKind::PlanJson => "plan_json",
            ArtifactKind::Drawing => "drawing",
        }
    }
}

impl std::fmt::Display for ArtifactKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Whether a drawing that did not finish counts against the job's attempt limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Attempt {
    /// The robot drew (part of) it: one attempt used.
    Counts,
    /// The robot never started, or a graceful shutdown interrupted it: the attempt is given back.
    Free,
}

/// Which sketch generator the workers (and `plan`) use: one enum for the command line, the
/// configuration and the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum SketchBackendChoice {
    /// Gemini when `GEMINI_API_KEY` is set, else the local generator.
    #[default]
    Auto,
    /// Always the local generator (offline).
    Local,
    /// Gemini, required: setup fails without `GEMINI_API_KEY`. A failed call falls back to the
    /// local generator, like `auto`, with the reason recorded in `fallback_reason`.
    Gemini,
}

impl std::str::FromStr for SketchBackendChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" | "" => Ok(Self::Auto),
            "local" => Ok(Self::Local),
            "gemini" => Ok(Self::Gemini),
            other => {
                Err(format!("unknown sketch backend {other:?} (expected auto, local or gemini)"))
            }
        }
    }
}

/// Which face detector finds the face: one enum for the command line, the configuration and
/// the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum FaceDetectorChoice {
    /// BlazeFace (learned), confirmed by the face mesh.
    #[default]
    Learned,
    /// The paper's OpenCV Haar cascade.
    Haar,
}

impl std::str::FromStr for FaceDetectorChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "learned" | "blazeface" | "" => Ok(Self::Learned),
            "haar" => Ok(Self::Haar),
            other => Err(format!("unknown face detector {other:?} (expected learned or haar)")),
        }
    }
}

/// Milliseconds since the Unix epoch, the store's clock.
pub fn now_ms() -> i64 {
    let now =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    now.as_millis() as i64
}

/// RFC 3339 UTC timestamp of store milliseconds (how every time leaves the service).
pub fn rfc3339(ms: i64) -> String {
    let t = time::OffsetDateTime::from_unix_timestamp_nanos(ms as i128 * 1_000_000)
        .unwrap_or(time::OffsetDateTime::UNIX_EPOCH);
    // Always three fractional digits: a fixed width sorts as text in time order, which
    // `.1Z` beside `.05Z` would not.
    const MS: &[time::format_description::BorrowedFormatItem<'static>] = time::macros::format_description!(
        "[year]-[month]-[day]T[hour]:[minute]:[second].[subsecond digits:3]Z"
    );
    t.format(MS).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamps_have_a_fixed_width_and_sort_as_text() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(rfc3339(1_766_660_400_100), "2025-12-25T11:00:00.100Z");
        let a = rfc3339(1_766_660_400_050);
        let b = rfc3339(1_766_660_400_100);
        assert!(a < b, "{a} < {b}");
        let parsed =
            time::OffsetDateTime::parse(&b, &time::format_description::well_known::Rfc3339);
        assert_eq!(parsed.unwrap().unix_timestamp_nanos(), 1_766_660_400_100 * 1_000_000);
    }

    #[test]
    fn states_round_trip_through_their_names() {
        for st in JobState::ALL {
            assert_eq!(JobState::parse(st.as_str()), Some(st));
        }
        assert_eq!(JobState::parse("lost"), None);
    }

    #[test]
    fn rfc3339_is_utc() {
        assert_eq!(rfc3339(1_500), "1970-01-01T00:00:01.500Z");
    }
}
