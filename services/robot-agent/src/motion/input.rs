//! What a plan asks for, checked before any planning: the strokes on the canvas and the pen
//! settings within their ranges. Refusals are [`MotionError::InvalidPlan`] naming the stroke and
//! point.

use super::{MotionError, MotionPlanner, PenOverrides};
use crate::calibration::SPRING_TRAVEL_MM;

/// Points may lie this far outside the canvas (mm) before they are refused (rounding).
const CANVAS_SLACK_MM: f64 = 1e-6;

/// The pen settings of one drawing with the planner's defaults filled in.
#[derive(Debug, Clone, Copy)]
pub(super) struct Settings {
    /// Pen-down speed (m/s).
    pub draw: f64,
    /// Pen-up speed (m/s).
    pub travel: f64,
    pub lift_mm: f64,
    pub press_mm: f64,
    pub blend_mm: f64,
    /// Least clearance of a hop between near strokes (mm), at most `lift_mm`.
    pub hop_mm: f64,
}

impl MotionPlanner {
    pub(super) fn settings(&self, pen: &PenOverrides) -> Result<Settings, MotionError> {
        let cap = self.limits.tool_speed_mm_s;
        let speed = |name: &str, v: Option<f64>| -> Result<f64, MotionError> {
            match v {
                None => Ok(self.tool_speed),
                Some(v) if v.is_finite() && v > 0.0 && v <= cap + 1e-9 => Ok(v * 1e-3),
                Some(v) => Err(MotionError::InvalidPlan {
                    stroke: None,
                    point: None,
                    reason: format!("{name} {v} mm/s must be in (0, {cap}] (the tool-speed cap)"),
                }),
            }
        };
        let draw = speed("draw_speed_mm_s", pen.draw_speed_mm_s)?;
        let travel = speed("travel_speed_mm_s", pen.travel_speed_mm_s)?;
        let lift_mm = pen.lift_mm.unwrap_or(self.board.lift_mm);
        let press_mm = pen.press_mm.unwrap_or(self.board.press_mm);
        if !(lift_mm.is_finite() && lift_mm > 0.0 && lift_mm <= 100.0) {
            return Err(MotionError::InvalidPlan {
                stroke: None,
                point: None,
                reason: format!("lift_mm {lift_mm} must be in (0, 100]"),
            });
        }
        if !(press_mm.is_finite() && (0.0..SPRING_TRAVEL_MM).contains(&press_mm)) {
            return Err(MotionError::InvalidPlan {
                stroke: None,
                point: None,
                reason: format!(
                    "press_mm {press_mm} must be in [0, {}) (the pen holder's spring travel)",
                    SPRING_TRAVEL_MM
                ),
            });
        }
        let hop_mm = self.hop_mm.min(lift_mm);
        Ok(Settings { draw, travel, lift_mm, press_mm, blend_mm: self.blend_mm, hop_mm })
    }

    pub(super) fn validate_input(
        &self,
        strokes: &[Vec<[f64; 2]>],
        home_mm: [f64; 2],
    ) -> Result<(), MotionError> {
        let [w, h] = self.canvas_mm();
        let bad =
            |stroke, point, reason: String| MotionError::InvalidPlan { stroke, point, reason };
        if strokes.is_empty() {
            return Err(bad(None, None, "the plan has no strokes".into()));
        }
        let inside = |p: [f64; 2]| {
            p[0] >= -CANVAS_SLACK_MM
                && p[0] <= w + CANVAS_SLACK_MM
                && p[1] >= -CANVAS_SLACK_MM
                && p[1] <= h + CANVAS_SLACK_MM
        };
        if !(home_mm[0].is_finite() && home_mm[1].is_finite() && inside(home_mm)) {
            return Err(bad(
                None,
                None,
                format!(
                    "home point ({}, {}) mm is not on the {w} × {h} mm canvas",
                    home_mm[0], home_mm[1]
                ),
            ));
        }
        for (si, s) in strokes.iter().enumerate() {
            if s.is_empty() {
                return Err(bad(Some(si), None, "stroke has no points".into()));
            }
            for (pi, p) in s.iter().enumerate() {
                if !(p[0].is_finite() && p[1].is_finite()) {
                    return Err(bad(
                        Some(si),
                        Some(pi),
                        format!("coordinate ({}, {}) is not a finite number", p[0], p[1]),
                    ));
                }
                if !inside(*p) {
                    return Err(bad(
                        Some(si),
                        Some(pi),
                        format!("({:.3}, {:.3}) mm is outside the {w} × {h} mm canvas", p[0], p[1]),
                    ));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::MotionConfig;

    fn planner() -> MotionPlanner {
        MotionPlanner::new(&MotionConfig::default()).unwrap()
    }

    fn reason(e: MotionError) -> (Option<usize>, Option<usize>, String) {
        match e {
            MotionError::InvalidPlan { stroke, point, reason } => (stroke, point, reason),
            other => panic!("not an invalid plan: {other}"),
        }
    }

    #[test]
    fn defaults_fill_unset_pen_fields() {
        let p = planner();
        let s = p.settings(&PenOverrides::default()).unwrap();
        assert_eq!(s.draw, p.tool_speed);
        assert_eq!(s.lift_mm, p.board.lift_mm);
        let s = p.settings(&PenOverrides { draw_speed_mm_s: Some(50.0), ..Default::default() });
        assert!((s.unwrap().draw - 0.05).abs() < 1e-12);
    }

    #[test]
    fn pen_fields_out_of_range_are_refused() {
        let p = planner();
        for pen in [
            PenOverrides { draw_speed_mm_s: Some(1000.0), ..Default::default() },
            PenOverrides { travel_speed_mm_s: Some(-1.0), ..Default::default() },
            PenOverrides { lift_mm: Some(150.0), ..Default::default() },
            PenOverrides { press_mm: Some(SPRING_TRAVEL_MM), ..Default::default() },
        ] {
            let (stroke, _, why) = reason(p.settings(&pen).unwrap_err());
            assert_eq!(stroke, None, "{why}");
        }
    }

    #[test]
    fn input_checks_name_the_stroke_and_point() {
        let p = planner();
        let (s, _, why) = reason(p.validate_input(&[], [0.0, 0.0]).unwrap_err());
        assert_eq!(s, None);
        assert!(why.contains("no strokes"), "{why}");
        let strokes = vec![vec![[1.0, 1.0]], vec![]];
        assert_eq!(reason(p.validate_input(&strokes, [0.0, 0.0]).unwrap_err()).0, Some(1));
        let strokes = vec![vec![[1.0, 1.0], [1.0, 1e6]]];
        let (s, pt, _) = reason(p.validate_input(&strokes, [0.0, 0.0]).unwrap_err());
        assert_eq!((s, pt), (Some(0), Some(1)));
        let strokes = vec![vec![[1.0, 1.0]]];
        assert!(p.validate_input(&strokes, [-5.0, 0.0]).is_err(), "home off the canvas");
        assert!(p.validate_input(&strokes, [0.0, 0.0]).is_ok());
    }
}
