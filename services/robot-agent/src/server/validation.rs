//! Checks of every client input before it costs anything: a Draw's identity, its plan's size
//! (strokes, points, canvas), a cheap lower bound of its duration, and the pen settings; job ids
//! and free text of the other calls. The planner checks the rest (canvas bounds, reach, limits)
//! within the same bounds.

use painter_proto::v1 as pb;

use super::config::PlanLimits;
use super::status::AgentError;
use crate::motion::PenOverrides;

/// Longest job id accepted (bytes; ids are ASCII).
pub(super) const MAX_JOB_ID_LEN: usize = 128;
/// Longest free text (an abort reason) passed on or logged, in characters.
pub(super) const MAX_TEXT_CHARS: usize = 200;

/// What a plan is checked against: this robot's canvas and speeds, and the configured limits.
#[derive(Debug, Clone, Copy)]
pub(super) struct PlanBounds {
    pub canvas_mm: [f64; 2],
    /// The tool-speed cap (mm/s): no part of the drawing can go faster.
    pub speed_cap_mm_s: f64,
    /// Default pen lift (mm), lowered and raised once per stroke.
    pub lift_mm: f64,
    /// Controller period (s).
    pub dt_s: f64,
    pub limits: PlanLimits,
}

/// A Draw request's plan in the planner's terms.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct DrawInput {
    pub job_id: String,
    pub strokes: Vec<Vec<[f64; 2]>>,
    pub home_mm: [f64; 2],
    pub pen: PenOverrides,
    /// Lower bound of the drawing's duration (s).
    pub min_duration_s: f64,
    /// The stroke to start with (a restart part-way); `< strokes.len()`.
    pub first_stroke: u32,
}

/// A job id: 1–128 characters of `A-Z a-z 0-9 . _ : ~ -`, so it is safe in logs, metrics and
/// file names, and unambiguous in messages.
pub(super) fn validate_job_id(id: &str) -> Result<(), AgentError> {
    if id.is_empty() {
        return Err(AgentError::BadRequest(String::from("job_id is empty")));
    }
    let ok = |c: char| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | ':' | '~' | '-');
    if id.len() > MAX_JOB_ID_LEN || !id.chars().all(ok) {
        return Err(AgentError::BadRequest(format!(
            "job_id must be 1 to {MAX_JOB_ID_LEN} characters of A-Z, a-z, 0-9 and . _ : ~ - \
             (got {} bytes starting {:?})",
            id.len(),
            clean_text(id, 32)
        )));
    }
    Ok(())
}

/// Client text made safe to log and pass on: control characters (newlines, escapes, bidi
/// overrides) become spaces, runs of whitespace collapse, and the result is at most `max`
/// characters (an ellipsis marks a cut).
pub(super) fn clean_text(s: &str, max: usize) -> String {
    let words = s
        .split(|c: char| c.is_whitespace() || c.is_control() || is_format_char(c))
        .filter(|w| !w.is_empty());
    let mut out = String::new();
    let mut n = 0;
    for w in words {
        let sep = usize::from(!out.is_empty());
        let len = w.chars().count();
        if n + sep + len > max {
            if sep == 1 && n + 1 < max {
                out.push(' ');
                n += 1;
            }
            let room = max.saturating_sub(n);
            out.extend(w.chars().take(room));
            // The ellipsis takes the last place when the cut filled it.
            if len >= room {
                out.pop();
            }
            out.push('…');
            break;
        }
        if sep == 1 {
            out.push(' ');
        }
        out.push_str(w);
        n += sep + len;
    }
    out
}

/// Invisible formatting characters that reorder or hide text in a terminal or a browser.
fn is_format_char(c: char) -> bool {
    matches!(c, '\u{200B}'..='\u{200F}' | '\u{202A}'..='\u{202E}' | '\u{2066}'..='\u{2069}' | '\u{FEFF}')
}

/// Within the canvas, with the planner's rounding slack.
fn on_canvas(p: [f64; 2], canvas: [f64; 2]) -> bool {
    const SLACK_MM: f64 = 1e-6;
    (-SLACK_MM..=canvas[0] + SLACK_MM).contains(&p[0])
        && (-SLACK_MM..=canvas[1] + SLACK_MM).contains(&p[1])
}

fn too_many(what: &str, n: usize, limit: usize, flag: &str) -> AgentError {
    AgentError::BadRequest(format!(
        "the plan has {n} {what}; this agent accepts at most {limit} (--{flag})"
    ))
}

/// Every check a Draw gets before the arm is claimed, cheapest first; no allocation grows with
/// the plan until its counts are within the limits.
pub(super) fn validate_request(
    req: &pb::DrawRequest,
    bounds: &PlanBounds,
) -> Result<DrawInput, AgentError> {
    let limits = &bounds.limits;
    let canvas = bounds.canvas_mm;
    let job_id = req.job_id.trim();
    validate_job_id(job_id)?;
    let plan =
        req.plan.as_ref().ok_or_else(|| AgentError::BadRequest(String::from("plan is missing")))?;
    for (name, v) in [("width_mm", plan.width_mm), ("height_mm", plan.height_mm)] {
        if !v.is_finite() || v < 0.0 {
            return Err(AgentError::BadRequest(format!(
                "plan {name} is {v}; expected a size in mm"
            )));
        }
    }
    // A plan made for a bigger sheet than this robot's would be drawn cropped or scaled:
    // neither is what the sender asked for.
    if plan.width_mm > canvas[0] + 1e-6 || plan.height_mm > canvas[1] + 1e-6 {
        return Err(AgentError::CanvasTooBig(format!(
            "plan canvas {:.1}×{:.1} mm does not fit this robot's canvas {:.1}×{:.1} mm",
            plan.width_mm, plan.height_mm, canvas[0], canvas[1]
        )));
    }
    if plan.strokes.len() > limits.max_strokes {
        return Err(too_many("strokes", plan.strokes.len(), limits.max_strokes, "max-strokes"));
    }
    let mut total = 0usize;
    for (i, s) in plan.strokes.iter().enumerate() {
        if s.xy_mm.len() % 2 != 0 {
            return Err(AgentError::BadRequest(format!(
                "stroke {i} has an odd number of coordinates ({}); expected x,y pairs",
                s.xy_mm.len()
            )));
        }
        let n = s.xy_mm.len() / 2;
        if n > limits.max_points_per_stroke {
            return Err(AgentError::BadRequest(format!(
                "stroke {i} has {n} points; this agent accepts at most {} per stroke \
                 (--max-points-per-stroke)",
                limits.max_points_per_stroke
            )));
        }
        total += n;
        if total > limits.max_points {
            let all: usize = plan.strokes.iter().map(|s| s.xy_mm.len() / 2).sum();
            return Err(too_many("points", all, limits.max_points, "max-points"));
        }
        if let Some(k) = s.xy_mm.iter().position(|v| !v.is_finite()) {
            return Err(AgentError::BadRequest(format!(
                "stroke {i} point {} has a non-finite coordinate",
                k / 2
            )));
        }
        // Off-canvas points would also make the duration bound meaningless (1e300 mm away).
        if let Some(k) = s.xy_mm.chunks_exact(2).position(|p| !on_canvas([p[0], p[1]], canvas)) {
            let p = &s.xy_mm[2 * k..2 * k + 2];
            return Err(AgentError::BadRequest(format!(
                "stroke {i} point {k} ({:.3}, {:.3}) mm is outside this robot's {:.1}×{:.1} mm canvas",
                p[0], p[1], canvas[0], canvas[1]
            )));
        }
    }
    if req.first_stroke as usize >= plan.strokes.len() && req.first_stroke > 0 {
        return Err(AgentError::BadRequest(format!(
            "first_stroke is {}, but the plan has {} strokes (0-based: at most {})",
            req.first_stroke,
            plan.strokes.len(),
            plan.strokes.len().saturating_sub(1)
        )));
    }
    let home = [plan.home_x_mm, plan.home_y_mm];
    if home.iter().any(|v| !v.is_finite()) {
        return Err(AgentError::BadRequest(String::from("home position is not finite")));
    }
    if !on_canvas(home, canvas) {
        return Err(AgentError::BadRequest(format!(
            "home ({:.3}, {:.3}) mm is outside this robot's {:.1}×{:.1} mm canvas",
            home[0], home[1], canvas[0], canvas[1]
        )));
    }
    let pen = req.pen.unwrap_or_default();
    let field = |name: &str, v: f64| -> Result<Option<f64>, AgentError> {
        if !v.is_finite() || v < 0.0 {
            return Err(AgentError::BadRequest(format!(
                "pen {name} is {v}; expected a positive value or 0 for the default"
            )));
        }
        Ok((v > 0.0).then_some(v))
    };
    let pen = PenOverrides {
        draw_speed_mm_s: field("draw_speed_mm_s", pen.draw_speed_mm_s)?,
        travel_speed_mm_s: field("travel_speed_mm_s", pen.travel_speed_mm_s)?,
        lift_mm: field("lift_mm", pen.lift_mm)?,
        press_mm: field("press_mm", pen.press_mm)?,
    };
    let min_duration_s = min_duration_s(plan, home, &pen, bounds);
    if min_duration_s > limits.max_duration_s {
        return Err(AgentError::TooLong(format!(
            "the drawing would take at least {min_duration_s:.0} s at the tool-speed cap; this \
             agent draws at most {:.0} s (--max-drawing-s)",
            limits.max_duration_s
        )));
    }
    let min_samples = min_duration_s / bounds.dt_s;
    if min_samples > limits.max_samples as f64 {
        return Err(AgentError::TooLong(format!(
            "the drawing would need at least {min_samples:.0} controller samples; this agent \
             plans at most {} (--max-samples)",
            limits.max_samples
        )));
    }
    Ok(DrawInput {
        job_id: job_id.to_string(),
        strokes: plan.stroke_points(),
        home_mm: home,
        pen,
        min_duration_s,
        first_stroke: req.first_stroke,
    })
}

/// A lower bound of the drawing's duration from lengths alone: every pen-down path at the
/// drawing speed, every pen-up move (home → strokes → home, and the lift and lowering of each
/// stroke) at the travel speed, none above the tool-speed cap; no corner, acceleration or
/// approach slows it. Linear in the points, no allocation.
fn min_duration_s(
    plan: &pb::CanvasPlan,
    home: [f64; 2],
    pen: &PenOverrides,
    bounds: &PlanBounds,
) -> f64 {
    let cap = bounds.speed_cap_mm_s;
    let draw = pen.draw_speed_mm_s.unwrap_or(cap).min(cap);
    let travel = pen.travel_speed_mm_s.unwrap_or(cap).min(cap);
    let lift = pen.lift_mm.unwrap_or(bounds.lift_mm);
    let dist = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    let (mut down, mut up) = (0.0, 0.0);
    let mut at = home;
    for s in &plan.strokes {
        let mut pts = s.xy_mm.chunks_exact(2).map(|p| [p[0], p[1]]);
        let Some(first) = pts.next() else { continue };
        up += dist(at, first) + 2.0 * lift;
        at = first;
        for p in pts {
            down += dist(at, p);
            at = p;
        }
    }
    up += dist(at, home);
    down / draw + up / travel
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::Status;

    fn bounds(canvas_mm: [f64; 2]) -> PlanBounds {
        PlanBounds {
            canvas_mm,
            speed_cap_mm_s: 250.0,
            lift_mm: 10.0,
            dt_s: 0.004,
            limits: PlanLimits::default(),
        }
    }

    /// The checks as the client sees them.
    fn validate_request(req: &pb::DrawRequest, canvas: [f64; 2]) -> Result<DrawInput, Status> {
        super::validate_request(req, &bounds(canvas)).map_err(Status::from)
    }

    fn validate_with(req: &pb::DrawRequest, limits: PlanLimits) -> Result<DrawInput, Status> {
        let b = PlanBounds { limits, ..bounds([200.0, 200.0]) };
        super::validate_request(req, &b).map_err(Status::from)
    }

    #[test]
    fn counts_over_the_limits_are_invalid_and_name_the_limit() {
        let limits = PlanLimits {
            max_strokes: 3,
            max_points_per_stroke: 4,
            max_points: 6,
            ..PlanLimits::default()
        };
        let e = validate_with(&req(vec![vec![1.0, 1.0]; 4]), limits).unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(
            e.message().contains("4 strokes") && e.message().contains("at most 3"),
            "{}",
            e.message()
        );
        let e = validate_with(&req(vec![vec![1.0; 10]]), limits).unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(
            e.message().contains("stroke 0 has 5 points") && e.message().contains("at most 4"),
            "{}",
            e.message()
        );
        let e = validate_with(&req(vec![vec![1.0; 8], vec![1.0; 8]]), limits).unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(
            e.message().contains("8 points") && e.message().contains("at most 6"),
            "{}",
            e.message()
        );
        assert!(validate_with(&req(vec![vec![1.0; 6], vec![1.0; 6]]), limits).is_ok());
    }

    #[test]
    fn a_drawing_longer_than_the_limit_is_out_of_range() {
        // 20 strokes across a 200 mm canvas and back: ≥ 20 × 400 mm of pen path at 250 mm/s.
        let zigzag: Vec<Vec<f64>> = (0..20).map(|_| vec![0.0, 0.0, 200.0, 0.0, 0.0, 0.0]).collect();
        let limits = PlanLimits { max_duration_s: 10.0, ..PlanLimits::default() };
        let input = validate_with(&req(zigzag.clone()), PlanLimits::default()).unwrap();
        assert!(input.min_duration_s > 32.0, "{}", input.min_duration_s);
        let e = validate_with(&req(zigzag.clone()), limits).unwrap_err();
        assert_eq!(e.code(), tonic::Code::OutOfRange);
        assert!(e.message().contains("at most 10 s"), "{}", e.message());
        let limits = PlanLimits { max_samples: 1000, ..PlanLimits::default() };
        let e = validate_with(&req(zigzag), limits).unwrap_err();
        assert_eq!(e.code(), tonic::Code::OutOfRange);
        assert!(e.message().contains("at most 1000"), "{}", e.message());
    }

    #[test]
    fn the_duration_bound_counts_travel_lifts_and_slower_pens() {
        let b = bounds([200.0, 200.0]);
        let plan = req(vec![vec![100.0, 0.0], vec![100.0, 0.0, 100.0, 100.0]]).plan.unwrap();
        let pen = PenOverrides::default();
        // Home (0,0) → (100,0) → dot; lower/lift twice; 100 mm down; (100,100) → home.
        let up = 100.0 + 0.0 + 4.0 * 10.0 + 100.0 * 2f64.sqrt();
        let want = 100.0 / 250.0 + up / 250.0;
        assert!((min_duration_s(&plan, [0.0, 0.0], &pen, &b) - want).abs() < 1e-9);
        let slow = PenOverrides { draw_speed_mm_s: Some(10.0), ..Default::default() };
        assert!((min_duration_s(&plan, [0.0, 0.0], &slow, &b) - (10.0 + up / 250.0)).abs() < 1e-9);
    }

    #[test]
    fn points_and_home_off_the_canvas_are_invalid_before_any_estimate() {
        let e =
            validate_request(&req(vec![vec![1.0, 1.0, 1e300, 5.0]]), [200.0, 200.0]).unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(e.message().contains("stroke 0 point 1"), "{}", e.message());
        let mut r = req(vec![vec![1.0, 1.0]]);
        r.plan.as_mut().unwrap().home_y_mm = -3.0;
        let e = validate_request(&r, [200.0, 200.0]).unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(e.message().starts_with("home (0.000, -3.000) mm is outside"), "{}", e.message());
    }

    #[test]
    fn job_ids_are_a_safe_alphabet_of_bounded_length() {
        for ok in ["j1", "job-1", "01J9Z:ab_c.d~e", &"a".repeat(MAX_JOB_ID_LEN)] {
            assert!(validate_job_id(ok).is_ok(), "{ok}");
        }
        for bad in ["", "a b", "j\n1", "j1\u{202E}", "ü", &"a".repeat(MAX_JOB_ID_LEN + 1), "a/b"] {
            let e = Status::from(validate_job_id(bad).unwrap_err());
            assert_eq!(e.code(), tonic::Code::InvalidArgument, "{bad:?}");
            assert!(!e.message().contains('\n'), "{}", e.message());
        }
    }

    #[test]
    fn clean_text_strips_controls_and_bounds_the_length() {
        assert_eq!(clean_text("visitor left", 200), "visitor left");
        assert_eq!(
            clean_text("ok\n2026-01-01 INFO forged line\r\x1b[31m", 200),
            "ok 2026-01-01 INFO forged line [31m"
        );
        assert_eq!(clean_text("a\u{202E}b\u{200B}c", 200), "a b c");
        assert_eq!(clean_text("  \t\n ", 200), "");
        assert_eq!(clean_text("abcdef", 4), "abc…");
        assert_eq!(clean_text("ab cdef", 4), "ab …");
        assert_eq!(clean_text("abc de", 4), "abc…");
        assert_eq!(clean_text("abcd", 4), "abcd");
        let long = "é".repeat(10_000);
        let c = clean_text(&long, MAX_TEXT_CHARS);
        assert_eq!(c.chars().count(), MAX_TEXT_CHARS);
        assert!(c.ends_with('…'));
    }

    fn req(strokes: Vec<Vec<f64>>) -> pb::DrawRequest {
        pb::DrawRequest {
            job_id: "j1".into(),
            plan: Some(pb::CanvasPlan {
                width_mm: 100.0,
                height_mm: 100.0,
                strokes: strokes.into_iter().map(|xy_mm| pb::Stroke { xy_mm }).collect(),
                home_x_mm: 0.0,
                home_y_mm: 0.0,
            }),
            pen: None,
            first_stroke: 0,
            fence_token: 0,
        }
    }

    #[test]
    fn first_stroke_must_be_in_the_plan() {
        let mut r = req(vec![vec![1.0, 2.0, 3.0, 4.0], vec![5.0, 6.0]]);
        r.first_stroke = 1;
        assert_eq!(validate_request(&r, [200.0, 200.0]).unwrap().first_stroke, 1);
        r.first_stroke = 2;
        let e = validate_request(&r, [200.0, 200.0]).unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(e.message().contains("first_stroke is 2") && e.message().contains("2 strokes"));
    }

    #[test]
    fn validation_names_the_bad_stroke() {
        let e = validate_request(&req(vec![vec![1.0, 2.0], vec![1.0, 2.0, 3.0]]), [200.0, 200.0])
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(e.message().contains("stroke 1"), "{}", e.message());
        let e = validate_request(&req(vec![vec![1.0, f64::NAN]]), [200.0, 200.0]).unwrap_err();
        assert!(e.message().contains("stroke 0 point 0"), "{}", e.message());
    }

    #[test]
    fn a_bigger_canvas_is_out_of_range() {
        let e = validate_request(&req(vec![]), [50.0, 200.0]).unwrap_err();
        assert_eq!(e.code(), tonic::Code::OutOfRange);
    }

    #[test]
    fn zero_pen_fields_mean_default_and_negative_is_refused() {
        let DrawInput { pen, .. } = validate_request(&req(vec![]), [200.0, 200.0]).unwrap();
        assert!(pen.lift_mm.is_none() && pen.draw_speed_mm_s.is_none());
        let mut r = req(vec![]);
        r.pen = Some(pb::PenSettings { draw_speed_mm_s: -1.0, ..Default::default() });
        assert_eq!(
            validate_request(&r, [200.0, 200.0]).unwrap_err().code(),
            tonic::Code::InvalidArgument
        );
        let mut r = req(vec![]);
        r.job_id = " ".into();
        assert_eq!(
            validate_request(&r, [200.0, 200.0]).unwrap_err().code(),
            tonic::Code::InvalidArgument
        );
    }
}

/// Property tests: random requests never panic, whatever is accepted is within the limits,
/// every refusal has the code the rules give, and the duration bound never exceeds what the
/// planner then plans.
#[cfg(test)]
mod properties {
    use proptest::prelude::*;
    use tonic::{Code, Status};

    use super::*;
    use crate::motion::{MotionConfig, MotionPlanner};

    const LIMITS: PlanLimits = PlanLimits {
        max_strokes: 6,
        max_points_per_stroke: 8,
        max_points: 30,
        max_duration_s: 60.0,
        max_samples: 10_000,
    };
    const CANVAS: [f64; 2] = [210.0, 297.0];

    fn bounds() -> PlanBounds {
        PlanBounds {
            canvas_mm: CANVAS,
            speed_cap_mm_s: 250.0,
            lift_mm: 10.0,
            dt_s: 0.004,
            limits: LIMITS,
        }
    }

    fn coord() -> impl Strategy<Value = f64> {
        prop_oneof![
            300 => 0.0..210.0f64,
            10 => -50.0..400.0f64,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(-0.0),
        ]
    }

    fn job_id() -> impl Strategy<Value = String> {
        let safe = prop::sample::select(vec!['a', 'Z', '7', '-', '_', '.', ':', '~']);
        let any = prop::sample::select(vec!['a', '7', '-', ' ', '\n', 'é', '/', '\u{202e}']);
        prop_oneof![
            4 => prop::collection::vec(safe, 1..12).prop_map(|v| v.into_iter().collect()),
            2 => prop::collection::vec(any, 0..12).prop_map(|v| v.into_iter().collect()),
            1 => Just("j".repeat(MAX_JOB_ID_LEN + 1)),
        ]
    }

    fn pen_value() -> impl Strategy<Value = f64> {
        prop_oneof![12 => Just(0.0), 4 => 0.1..300.0f64, 1 => Just(-1.0), 1 => Just(f64::NAN)]
    }

    prop_compose! {
        fn request()(
            job_id in job_id(),
            has_plan in prop::bool::weighted(0.95),
            w in prop_oneof![8 => 0.0..260.0f64, 1 => Just(-1.0), 1 => Just(f64::NAN)],
            h in prop_oneof![8 => 0.0..320.0f64, 1 => Just(f64::INFINITY)],
            strokes in prop::collection::vec(prop_oneof![
                // Mostly x,y pairs; sometimes any number of coordinates.
                6 => prop::collection::vec((coord(), coord()), 0..11)
                    .prop_map(|v| v.into_iter().flat_map(|(x, y)| [x, y]).collect::<Vec<_>>()),
                1 => prop::collection::vec(coord(), 0..22),
            ], 0..8),
            home in (coord(), coord()),
            pen in (pen_value(), pen_value(), pen_value(), pen_value()),
        ) -> pb::DrawRequest {
            pb::DrawRequest {
                job_id,
                plan: has_plan.then(|| pb::CanvasPlan {
                    width_mm: w,
                    height_mm: h,
                    strokes: strokes.into_iter().map(|xy_mm| pb::Stroke { xy_mm }).collect(),
                    home_x_mm: home.0,
                    home_y_mm: home.1,
                }),
                pen: Some(pb::PenSettings {
                    draw_speed_mm_s: pen.0,
                    travel_speed_mm_s: pen.1,
                    lift_mm: pen.2,
                    press_mm: pen.3,
                }),
                first_stroke: 0,
                fence_token: 0,
            }
        }
    }

    /// The code the rules give a request, in the order they are checked (None: accepted).
    fn expected(req: &pb::DrawRequest) -> Option<Code> {
        let id = req.job_id.trim();
        let id_ok = !id.is_empty()
            && id.len() <= MAX_JOB_ID_LEN
            && id.chars().all(|c| c.is_ascii_alphanumeric() || "._:~-".contains(c));
        let Some(plan) = req.plan.as_ref().filter(|_| id_ok) else {
            return Some(Code::InvalidArgument);
        };
        let size_ok = |v: f64| v.is_finite() && v >= 0.0;
        if !size_ok(plan.width_mm) || !size_ok(plan.height_mm) {
            return Some(Code::InvalidArgument);
        }
        if plan.width_mm > CANVAS[0] + 1e-6 || plan.height_mm > CANVAS[1] + 1e-6 {
            return Some(Code::OutOfRange);
        }
        let pen = req.pen.unwrap_or_default();
        let pens = [pen.draw_speed_mm_s, pen.travel_speed_mm_s, pen.lift_mm, pen.press_mm];
        let points: usize = plan.strokes.iter().map(|s| s.xy_mm.len() / 2).sum();
        if plan.strokes.len() > LIMITS.max_strokes
            || plan.strokes.iter().any(|s| s.xy_mm.len() % 2 == 1)
            || plan.strokes.iter().any(|s| s.xy_mm.len() / 2 > LIMITS.max_points_per_stroke)
            || points > LIMITS.max_points
            || plan.strokes.iter().flat_map(|s| &s.xy_mm).any(|v| !v.is_finite())
            || plan.strokes.iter().flat_map(|s| s.xy_mm.chunks_exact(2)).any(|p| {
                !(-1e-6..=CANVAS[0] + 1e-6).contains(&p[0])
                    || !(-1e-6..=CANVAS[1] + 1e-6).contains(&p[1])
            })
            || !(-1e-6..=CANVAS[0] + 1e-6).contains(&plan.home_x_mm)
            || !(-1e-6..=CANVAS[1] + 1e-6).contains(&plan.home_y_mm)
            || pens.iter().any(|v| !size_ok(*v))
        {
            return Some(Code::InvalidArgument);
        }
        None
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

        #[test]
        fn random_requests_are_accepted_within_the_limits_or_refused_precisely(req in request()) {
            let got = validate_request(&req, &bounds());
            match (got, expected(&req)) {
                (Ok(input), None) => {
                    prop_assert!(validate_job_id(&input.job_id).is_ok());
                    prop_assert!(input.strokes.len() <= LIMITS.max_strokes);
                    let n: usize = input.strokes.iter().map(Vec::len).sum();
                    prop_assert!(n <= LIMITS.max_points);
                    prop_assert!(input.strokes.iter().all(|s| s.len() <= LIMITS.max_points_per_stroke));
                    prop_assert!(input.strokes.iter().flatten().flatten().all(|v| v.is_finite()));
                    prop_assert!(input.strokes.iter().flatten().all(|p| on_canvas(*p, CANVAS)));
                    prop_assert!(input.min_duration_s <= LIMITS.max_duration_s);
                    prop_assert!(input.min_duration_s / 0.004 <= LIMITS.max_samples as f64);
                }
                // Structurally fine: only the duration bound may still refuse it.
                (Err(e), None) => {
                    let s = Status::from(e);
                    prop_assert_eq!(s.code(), Code::OutOfRange, "{}", s.message());
                    prop_assert!(s.message().contains("(--max-drawing-s)") || s.message().contains("(--max-samples)"), "{}", s.message());
                }
                (Err(e), Some(code)) => {
                    let s = Status::from(e);
                    prop_assert_eq!(s.code(), code, "{}", s.message());
                    prop_assert!(!s.message().is_empty() && !s.message().contains('\n'), "{:?}", s.message());
                    if s.message().contains("accepts at most") {
                        prop_assert!(s.message().contains("(--max-"), "{}", s.message());
                    }
                }
                (Ok(_), Some(code)) => prop_assert!(false, "accepted, expected {code:?}: {req:?}"),
            }
        }

        #[test]
        fn clean_text_is_bounded_and_free_of_control_characters(s in any::<String>(), max in 1usize..40) {
            let c = clean_text(&s, max);
            prop_assert!(c.chars().count() <= max);
            prop_assert!(!c.chars().any(|ch| ch.is_control() || is_format_char(ch)));
            prop_assert!(!c.starts_with(' ') && !c.ends_with(' '));
        }
    }

    proptest! {
           // Each case plans a drawing: few cases.
           #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

        #[test]
        fn the_duration_bound_never_exceeds_the_planned_duration(
            strokes in prop::collection::vec(
                prop::collection::vec((20.0..190.0f64, 20.0..270.0f64), 1..6), 1..5),
            draw in prop_oneof![Just(0.0), 20.0..250.0f64],
        ) {
            let planner = MotionPlanner::new(&MotionConfig::default()).unwrap();
            let b = PlanBounds {
                canvas_mm: planner.canvas_mm(),
                speed_cap_mm_s: planner.limits().tool_speed_mm_s,
                lift_mm: planner.board().lift_mm,
                dt_s: planner.dt_s(),
                limits: PlanLimits::default(),
            };
            let req = pb::DrawRequest {
                job_id: "prop".into(),
                plan: Some(pb::CanvasPlan {
                    width_mm: 210.0,
                    height_mm: 297.0,
                    strokes: strokes
                        .iter()
                        .map(|s| pb::Stroke { xy_mm: s.iter().flat_map(|p| [p.0, p.1]).collect() })
                        .collect(),
                    home_x_mm: 105.0,
                    home_y_mm: 150.0,
                }),
                pen: Some(pb::PenSettings { draw_speed_mm_s: draw, ..Default::default() }),
                first_stroke: 0,
                fence_token: 0,
            };
            let input = validate_request(&req, &b).unwrap();
            if let Ok(t) = planner.plan(&input.strokes, input.home_mm, &input.pen) {
                prop_assert!(input.min_duration_s <= t.duration_s + 1e-6,
                    "bound {} > planned {}", input.min_duration_s, t.duration_s);
                prop_assert!(input.min_duration_s > 0.0);
            }
        }
    }
}
