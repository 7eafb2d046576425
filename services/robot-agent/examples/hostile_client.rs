//! Sends the oversized plans of a hostile client to a running agent and reports how long each
//! refusal took and with which status. Run the agent under `/usr/bin/time -v` to read its peak
//! memory; `docs/benchmarks.md` (Agent: hostile plans) has the procedure and the numbers.
//!
//! `cargo run --release -p robot-agent --example hostile_client -- http://127.0.0.1:50051 [TOKEN]`

use std::time::Instant;

use painter_proto::v1 as pb;
use painter_proto::v1::robot_agent_client::RobotAgentClient;
use tonic::metadata::MetadataValue;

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

/// One 240,000-point zig-zag stroke across the A4 canvas (3.8 MB).
fn one_huge_stroke() -> pb::DrawRequest {
    let xy_mm = (0..240_000)
        .flat_map(|k| [if k % 2 == 0 { 5.0 } else { 205.0 }, 5.0 + (k % 2800) as f64 * 0.1])
        .collect();
    request("huge", vec![pb::Stroke { xy_mm }])
}

/// 20,000 one-point strokes spread over the canvas.
fn many_dots() -> pb::DrawRequest {
    let dots = (0..20_000)
        .map(|k| pb::Stroke { xy_mm: vec![5.0 + (k % 200) as f64, 5.0 + (k / 200) as f64 * 2.8] })
        .collect();
    request("dots", dots)
}

#[tokio::main(flavor = "current_thread")]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let url = args.next().unwrap_or_else(|| "http://127.0.0.1:50051".into());
    let token: Option<MetadataValue<_>> =
        args.next().map(|t| format!("Bearer {t}").parse()).transpose()?;
    let channel = tonic::transport::Endpoint::from_shared(url)?.connect().await?;
    let mut client =
        RobotAgentClient::with_interceptor(channel, move |mut r: tonic::Request<()>| {
            if let Some(t) = &token {
                r.metadata_mut().insert("authorization", t.clone());
            }
            Ok(r)
        });
    for (name, req) in [("240k-point stroke", one_huge_stroke()), ("20k dots", many_dots())] {
        let t0 = Instant::now();
        let answer = client.draw(req).await;
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        match answer {
            Ok(_) => eprintln!("{name}: ACCEPTED after {ms:.1} ms"),
            Err(s) => eprintln!("{name}: {:?} after {ms:.1} ms: {}", s.code(), s.message()),
        }
    }
    Ok(())
}
