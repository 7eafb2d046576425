//! `robot-agent plan`: motion planning offline for one canvas plan; writes `trajectory.json`
//! (a contract) and `drawing.png` (what the pen would draw).

use crate::config::MotionArgs;
use crate::motion::{BoardFrame, MotionPlanner, PenOverrides, Trajectory};
use crate::render::render_trajectory;
use anyhow::{Context, bail};
use painter_proto::plan::CanvasPlan;
use serde::Serialize;
use std::path::PathBuf;

#[derive(Debug, Clone, clap::Args)]
pub struct PlanArgs {
    /// plan.json written by the portrait-service.
    pub plan: PathBuf,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub motion: MotionArgs,
}

/// `trajectory.json` (contract): field names are relied on by scripts; add, never rename.
#[derive(Debug, Serialize)]
pub struct TrajectoryJson<'a> {
    pub model: &'a str,
    pub dt_s: f64,
    pub joints: &'a [[f64; 6]],
    pub tcp: &'a [[f64; 3]],
    pub pen_down: &'a [bool],
    pub duration_s: f64,
    pub lower_bound_s: f64,
    pub stop_and_go_s: f64,
    pub board: BoardFrame,
    pub pen_down_s: f64,
    pub pen_down_mm: f64,
    pub pen_up_mm: f64,
    pub stroke_spans: &'a [(usize, usize)],
    pub canvas_mm: [f64; 2],
    pub calibrated: bool,
    pub calibration_source: String,
    pub branch: u8,
    pub planning_ms: f64,
    pub ik_ms: f64,
}

impl<'a> TrajectoryJson<'a> {
    pub fn new(planner: &MotionPlanner, t: &'a Trajectory) -> Self {
        TrajectoryJson {
            model: &t.model,
            dt_s: t.dt_s,
            joints: &t.joints,
            tcp: &t.tcp,
            pen_down: &t.pen_down,
            duration_s: t.duration_s,
            lower_bound_s: t.lower_bound_s,
            stop_and_go_s: t.stop_and_go_s,
            board: t.board,
            pen_down_s: t.pen_down_s,
            pen_down_mm: t.pen_down_mm,
            pen_up_mm: t.pen_up_mm,
            stroke_spans: &t.stroke_spans,
            canvas_mm: planner.canvas_mm(),
            calibrated: planner.calibrated(),
            calibration_source: planner.calibration_source(),
            branch: t.branch,
            planning_ms: t.planning_ms,
            ik_ms: t.ik_ms,
        }
    }
}

pub fn plan_command(args: PlanArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.plan)
        .with_context(|| format!("reading {}", args.plan.display()))?;
    let plan = CanvasPlan::from_json(&text)
        .with_context(|| format!("parsing {} as a canvas plan", args.plan.display()))?;
    let planner =
        MotionPlanner::from_args(&args.motion).context("setting up the motion planner")?;
    let [w, h] = planner.canvas_mm();
    if plan.canvas.width_mm > w + 1e-6 || plan.canvas.height_mm > h + 1e-6 {
        bail!(
            "the plan's canvas {} × {} mm does not fit the robot's {} × {} mm board ({})",
            plan.canvas.width_mm,
            plan.canvas.height_mm,
            w,
            h,
            planner.calibration_source()
        );
    }
    let traj = planner
        .plan(&plan.strokes, plan.home_mm, &PenOverrides::default())
        .with_context(|| format!("planning {}", args.plan.display()))?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let canvas = render_trajectory(&planner, &traj);
    let png = args.out.join("drawing.png");
    std::fs::write(&png, canvas.to_png()).with_context(|| format!("writing {}", png.display()))?;
    let json = args.out.join("trajectory.json");
    let body = serde_json::to_vec(&TrajectoryJson::new(&planner, &traj))
        .context("serialising the trajectory")?;
    std::fs::write(&json, body).with_context(|| format!("writing {}", json.display()))?;
    tracing::info!(
        samples = traj.joints.len(),
        duration_s = traj.duration_s,
        lower_bound_s = traj.lower_bound_s,
        stop_and_go_s = traj.stop_and_go_s,
        planning_ms = traj.planning_ms,
        out = %args.out.display(),
        "trajectory written"
    );
    Ok(())
}
