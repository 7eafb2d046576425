//! Structural checks of a Draw request: what the planner would otherwise see as garbage. The
//! planner checks the rest (canvas bounds, reach, limits).

use painter_proto::v1 as pb;

use super::status::AgentError;
use crate::motion::PenOverrides;

/// A Draw request's plan in the planner's terms.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct DrawInput {
    pub strokes: Vec<Vec<[f64; 2]>>,
    pub home_mm: [f64; 2],
    pub pen: PenOverrides,
}

/// Structural checks the planner would otherwise see as garbage; the planner does the rest.
pub(super) fn validate_request(
    req: &pb::DrawRequest,
    canvas: [f64; 2],
) -> Result<DrawInput, AgentError> {
    let id = &req.job_id;
    if id.trim().is_empty() {
        return Err(AgentError::BadRequest(String::from("job_id is empty")));
    }
    if id.len() > 200 || id.chars().any(|c| c.is_control()) {
        return Err(AgentError::BadRequest(String::from(
            "job_id must be at most 200 printable characters",
        )));
    }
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
    for (i, s) in plan.strokes.iter().enumerate() {
        if s.xy_mm.len() % 2 != 0 {
            return Err(AgentError::BadRequest(format!(
                "stroke {i} has an odd number of coordinates ({}); expected x,y pairs",
                s.xy_mm.len()
            )));
        }
        if let Some(k) = s.xy_mm.iter().position(|v| !v.is_finite()) {
            return Err(AgentError::BadRequest(format!(
                "stroke {i} point {} has a non-finite coordinate",
                k / 2
            )));
        }
    }
    let home = [plan.home_x_mm, plan.home_y_mm];
    if home.iter().any(|v| !v.is_finite()) {
        return Err(AgentError::BadRequest(String::from("home position is not finite")));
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
    Ok(DrawInput { strokes: plan.stroke_points(), home_mm: home, pen })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::Status;

    /// The checks as the client sees them.
    fn validate_request(req: &pb::DrawRequest, canvas: [f64; 2]) -> Result<DrawInput, Status> {
        super::validate_request(req, canvas).map_err(Status::from)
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
        }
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
