//! Every error code the service emits, in one place (**contract**: API error bodies and a
//! job's `error.code`), with the HTTP status an API error of that code carries.

/// Declares the enum and [`ErrorCode::ALL`] from one list, so `ALL` (and everything built
/// from it: the OpenAPI document, its test) cannot miss a variant.
macro_rules! error_codes {
    ($($(#[$meta:meta])* $variant:ident,)*) => {
        /// A stable machine-readable error code.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
        #[serde(rename_all = "snake_case")]
        pub enum ErrorCode {
            $($(#[$meta])* $variant,)*
        }

        impl ErrorCode {
            /// Every code, in declaration order.
            pub const ALL: &[ErrorCode] = &[$(ErrorCode::$variant,)*];
        }
    };
}

error_codes! {
    // Request refused by the API (4xx)
    BadRequest,
    BadAddress,
    BadCursor,
    BadIdempotencyKey,
    BadLimit,
    BadMultipart,
    BadRobotId,
    BadState,
    EmptyUpload,
    MissingImage,
    UploadInterrupted,
    Unauthorized,
    Forbidden,
    NotFound,
    JobFinal,
    /// Retry of a job that has not ended.
    JobNotFinal,
    /// Retry of a job whose inputs were deleted (nothing to start again from).
    InputsGone,
    RobotBusy,
    /// A robot's Reset was refused: the arm still cannot be engaged.
    RobotStillFaulted,
    /// A robot did not answer an operator's call.
    RobotUnreachable,
    RobotExists,
    /// Pause of a job that is not drawing.
    JobNotDrawing,
    /// Resume of a job that is not paused.
    JobNotPaused,
    /// The robot refused to resume (the arm was moved while paused, or the rest cannot start).
    ResumeRefused,
    /// Restart from a stroke of a job that is not a failed or canceled drawing.
    JobNotRestartable,
    /// Restart from a stroke the plan does not have.
    BadStroke,
    /// The job's sketch, plan and drawing were deleted by the expiry setting.
    ArtifactsExpired,
    IdempotencyConflict,
    HeadersTooLarge,
    RequestTimeout,
    /// A request body over the endpoint's limit (uploads have `image_too_large`).
    BodyTooLarge,
    /// A JSON endpoint sent a body that does not say `Content-Type: application/json`.
    NotJson,
    /// A route that exists, asked with a method it does not have.
    MethodNotAllowed,
    RateLimited,
    // The service cannot take the job now (503)
    NoCapacity,
    ShuttingDown,
    // The upload itself (decoding, face detection)
    ImageTooLarge,
    /// A photo with a side too short to hold a face the sketch can be drawn from.
    ImageTooSmall,
    NotAnImage,
    UnsupportedImage,
    CorruptImage,
    NoFace,
    FaceTooSmall,
    FaceDetectorUnavailable,
    FaceDetectionFailed,
    // A job's `error.code` once it was accepted: stages
    Internal,
    Canceled,
    InputMissing,
    EmptySketch,
    InvalidCanvas,
    StrokesFailed,
    SketchConfig,
    LocalFailed,
    GeminiNoImage,
    GeminiImageSafety,
    GeminiBlocked,
    GeminiTextOnly,
    GeminiFinish,
    GeminiAuth,
    GeminiQuota,
    GeminiHttp,
    GeminiTransport,
    GeminiTimeout,
    GeminiBadResponse,
    // A job's `error.code`: drawing (the dispatcher and recovery)
    PlanRejected,
    PlanOutOfReach,
    RobotAuth,
    RobotLost,
    RobotRemoved,
    RobotStalled,
    DrawingAborted,
    RobotFailed,
    Interrupted,
}

impl ErrorCode {
    pub fn as_str(self) -> &'static str {
        match self {
            ErrorCode::BadRequest => "bad_request",
            ErrorCode::BadAddress => "bad_address",
            ErrorCode::BadCursor => "bad_cursor",
            ErrorCode::BadIdempotencyKey => "bad_idempotency_key",
            ErrorCode::BadLimit => "bad_limit",
            ErrorCode::BadMultipart => "bad_multipart",
            ErrorCode::BadRobotId => "bad_robot_id",
            ErrorCode::BadState => "bad_state",
            ErrorCode::EmptyUpload => "empty_upload",
            ErrorCode::MissingImage => "missing_image",
            ErrorCode::UploadInterrupted => "upload_interrupted",
            ErrorCode::Unauthorized => "unauthorized",
            ErrorCode::Forbidden => "forbidden",
            ErrorCode::NotFound => "not_found",
            ErrorCode::JobFinal => "job_final",
            ErrorCode::JobNotFinal => "job_not_final",
            ErrorCode::InputsGone => "inputs_gone",
            ErrorCode::RobotBusy => "robot_busy",
            ErrorCode::RobotStillFaulted => "robot_still_faulted",
            ErrorCode::RobotUnreachable => "robot_unreachable",
            ErrorCode::RobotExists => "robot_exists",
            ErrorCode::JobNotDrawing => "job_not_drawing",
            ErrorCode::JobNotPaused => "job_not_paused",
            ErrorCode::ResumeRefused => "resume_refused",
            ErrorCode::JobNotRestartable => "job_not_restartable",
            ErrorCode::BadStroke => "bad_stroke",
            ErrorCode::ArtifactsExpired => "artifacts_expired",
            ErrorCode::IdempotencyConflict => "idempotency_conflict",
            ErrorCode::HeadersTooLarge => "headers_too_large",
            ErrorCode::RequestTimeout => "request_timeout",
            ErrorCode::BodyTooLarge => "body_too_large",
            ErrorCode::NotJson => "not_json",
            ErrorCode::MethodNotAllowed => "method_not_allowed",
            ErrorCode::RateLimited => "rate_limited",
            ErrorCode::NoCapacity => "no_capacity",
            ErrorCode::ShuttingDown => "shutting_down",
            ErrorCode::ImageTooLarge => "image_too_large",
            ErrorCode::ImageTooSmall => "image_too_small",
            ErrorCode::NotAnImage => "not_an_image",
            ErrorCode::UnsupportedImage => "unsupported_image",
            ErrorCode::CorruptImage => "corrupt_image",
            ErrorCode::NoFace => "no_face",
            ErrorCode::FaceTooSmall => "face_too_small",
            ErrorCode::FaceDetectorUnavailable => "face_detector_unavailable",
            ErrorCode::FaceDetectionFailed => "face_detection_failed",
            ErrorCode::Internal => "internal",
            ErrorCode::Canceled => "canceled",
            ErrorCode::InputMissing => "input_missing",
            ErrorCode::EmptySketch => "empty_sketch",
            ErrorCode::InvalidCanvas => "invalid_canvas",
            ErrorCode::StrokesFailed => "strokes_failed",
            ErrorCode::SketchConfig => "sketch_config",
            ErrorCode::LocalFailed => "local_failed",
            ErrorCode::GeminiNoImage => "gemini_no_image",
            ErrorCode::GeminiImageSafety => "gemini_image_safety",
            ErrorCode::GeminiBlocked => "gemini_blocked",
            ErrorCode::GeminiTextOnly => "gemini_text_only",
            ErrorCode::GeminiFinish => "gemini_finish",
            ErrorCode::GeminiAuth => "gemini_auth",
            ErrorCode::GeminiQuota => "gemini_quota",
            ErrorCode::GeminiHttp => "gemini_http",
            ErrorCode::GeminiTransport => "gemini_transport",
            ErrorCode::GeminiTimeout => "gemini_timeout",
            ErrorCode::GeminiBadResponse => "gemini_bad_response",
            ErrorCode::PlanRejected => "plan_rejected",
            ErrorCode::PlanOutOfReach => "plan_out_of_reach",
            ErrorCode::RobotAuth => "robot_auth",
            ErrorCode::RobotLost => "robot_lost",
            ErrorCode::RobotRemoved => "robot_removed",
            ErrorCode::RobotStalled => "robot_stalled",
            ErrorCode::DrawingAborted => "drawing_aborted",
            ErrorCode::RobotFailed => "robot_failed",
            ErrorCode::Interrupted => "interrupted",
        }
    }

    /// The HTTP status of an API error with this code: 500 for codes only failed jobs carry
    /// and for our own failures (the API answers those as `internal`).
    pub fn http_status(self) -> u16 {
        use ErrorCode::*;
        match self {
            BadRequest | BadAddress | BadCursor | BadIdempotencyKey | BadLimit | BadMultipart
            | BadRobotId | BadState | EmptyUpload | MissingImage | UploadInterrupted
            | BadStroke => 400,
            Unauthorized => 401,
            Forbidden => 403,
            NotFound => 404,
            JobFinal | JobNotFinal | InputsGone | RobotBusy | RobotExists | IdempotencyConflict
            | JobNotDrawing | JobNotPaused | ResumeRefused | JobNotRestartable => 409,
            ArtifactsExpired => 410,
            RobotStillFaulted | RobotUnreachable => 502,
            HeadersTooLarge => 431,
            RequestTimeout => 408,
            ImageTooLarge | BodyTooLarge => 413,
            MethodNotAllowed => 405,
            NotAnImage | UnsupportedImage | NotJson => 415,
            ImageTooSmall | CorruptImage | NoFace | FaceTooSmall => 422,
            RateLimited => 429,
            NoCapacity | ShuttingDown => 503,
            _ => 500,
        }
    }
}

impl std::fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl PartialEq<&str> for ErrorCode {
    fn eq(&self, other: &&str) -> bool {
        self.as_str() == *other
    }
}

impl PartialEq<ErrorCode> for &str {
    fn eq(&self, other: &ErrorCode) -> bool {
        *self == other.as_str()
    }
}

#[cfg(test)]
mod tests {
    use super::ErrorCode;

    #[test]
    fn codes_are_distinct_snake_case_and_serialize_as_named() {
        let mut seen = std::collections::HashSet::new();
        for c in ErrorCode::ALL {
            assert!(seen.insert(c.as_str()), "{c} twice");
            assert!(c.as_str().chars().all(|ch| ch.is_ascii_lowercase() || ch == '_'));
            assert_eq!(serde_json::to_value(c).unwrap(), serde_json::json!(c.as_str()));
        }
        assert_eq!(ErrorCode::NotFound.http_status(), 404);
        assert_eq!(ErrorCode::RobotLost.http_status(), 500);
    }
}
