//! Plans meant to tie an agent up: the oversized plans of a hostile client, and a large but
//! legal plan whose planning takes seconds (for cancellation tests).

use painter_proto::v1 as pb;

/// Zig-zag points across the A4 canvas: `n` points alternating between x = 5 and 205 mm,
/// creeping down 0.1 mm per point.
pub fn zigzag(n: usize, offset: usize) -> Vec<f64> {
    (0..n)
        .flat_map(|k| {
            let x = if k % 2 == 0 { 5.0 } else { 205.0 };
            [x, 5.0 + ((offset + k) % 2800) as f64 * 0.1]
        })
        .collect()
}

fn request(job_id: &str, strokes: Vec<pb::Stroke>) -> pb::DrawRequest {
    pb::DrawRequest {
        job_id: job_id.into(),
        plan: Some(pb::CanvasPlan {
            width_mm: 210.0,
            height_mm: 297.0,
            strokes,
            home_x_mm: 105.0,
            home_y_mm: 150.0,
        }),
        pen: None,
        first_stroke: 0,
        fence_token: 0,
    }
}

/// One 240,000-point stroke (3.8 MB, under the gRPC message limit): days of drawing.
pub fn one_huge_stroke(job_id: &str) -> pb::DrawRequest {
    request(job_id, vec![pb::Stroke { xy_mm: zigzag(240_000, 0) }])
}

/// 20,000 one-point strokes spread over the canvas: hours of lowering and lifting.
pub fn many_dots(job_id: &str) -> pb::DrawRequest {
    let dots = (0..20_000)
        .map(|k| pb::Stroke { xy_mm: vec![5.0 + (k % 200) as f64, 5.0 + (k / 200) as f64 * 2.8] })
        .collect();
    request(job_id, dots)
}

/// 200 zig-zag strokes of 100 points: legal under raised limits, and seconds of planning.
pub fn slow_to_plan(job_id: &str) -> pb::DrawRequest {
    let strokes = (0..200).map(|s| pb::Stroke { xy_mm: zigzag(100, s * 100) }).collect();
    request(job_id, strokes)
}
