//! `robot-agent plan`: motion planning offline for one canvas plan; writes `trajectory.json`
//! (a contract) and `drawing.png` (what the pen would draw).

use std::path::{Path, PathBuf};

use painter_proto::plan::CanvasPlan;
use serde::Serialize;

use crate::model::{BoardFrame, Trajectory};
use crate::motion::{
    MotionConfig, MotionError, MotionPlanner, PenOverrides, PlanBudget, PlanLimits,
};
use crate::render::render_trajectory;

/// One offline planning run.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanJob {
    /// plan.json written by the portrait-service.
    pub plan: PathBuf,
    /// Output directory (created if missing).
    pub out: PathBuf,
    pub motion: MotionConfig,
    /// The bounds `serve` holds a Draw to, so that a plan checked here is one it would take.
    pub limits: PlanLimits,
}

/// Why an offline plan failed; each names the file or step.
#[derive(Debug, thiserror::Error)]
pub enum OfflineError {
    #[error("reading {}", .0.display())]
    Read(PathBuf, #[source] std::io::Error),
    #[error("parsing {} as a canvas plan", .0.display())]
    Parse(PathBuf, #[source] serde_json::Error),
    #[error("setting up the motion planner")]
    Planner(#[source] MotionError),
    #[error(
        "the plan's canvas {} × {} mm does not fit the robot's {} × {} mm board ({board_source})",
        plan_mm[0], plan_mm[1], board_mm[0], board_mm[1]
    )]
    CanvasTooBig { plan_mm: [f64; 2], board_mm: [f64; 2], board_source: String },
    #[error("the plan has {what} {count}, more than the {limit} allowed (--{flag}, as for serve)")]
    TooMany { what: &'static str, count: usize, limit: usize, flag: &'static str },
    #[error("planning {}", .0.display())]
    Plan(PathBuf, #[source] MotionError),
    #[error("creating {}", .0.display())]
    CreateDir(PathBuf, #[source] std::io::Error),
    #[error("writing {}", .0.display())]
    Write(PathBuf, #[source] std::io::Error),
    #[error("serialising the trajectory")]
    Serialise(#[source] serde_json::Error),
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
    pub lower_bound_full_lift_s: f64,
    pub accel_bound_s: f64,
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
    pub deviation_max_mm: f64,
    pub deviation_rms_mm: f64,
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
            lower_bound_full_lift_s: t.lower_bound_full_lift_s,
            accel_bound_s: t.accel_bound_s,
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
            deviation_max_mm: t.deviation_max_mm,
            deviation_rms_mm: t.deviation_rms_mm,
        }
    }
}

/// Plans `job.plan` and writes `trajectory.json` and `drawing.png` into `job.out`.
pub fn plan_command(job: &PlanJob) -> Result<(), OfflineError> {
    let text =
        std::fs::read_to_string(&job.plan).map_err(|e| OfflineError::Read(job.plan.clone(), e))?;
    let plan =
        CanvasPlan::from_json(&text).map_err(|e| OfflineError::Parse(job.plan.clone(), e))?;
    let planner = MotionPlanner::new(&job.motion).map_err(OfflineError::Planner)?;
    let [w, h] = planner.canvas_mm();
    if plan.canvas.width_mm > w + 1e-6 || plan.canvas.height_mm > h + 1e-6 {
        return Err(OfflineError::CanvasTooBig {
            plan_mm: [plan.canvas.width_mm, plan.canvas.height_mm],
            board_mm: [w, h],
            board_source: planner.calibration_source(),
        });
    }
    check_counts(&plan.strokes, &job.limits)?;
    let budget = PlanBudget {
        max_duration_s: job.limits.max_duration_s,
        max_samples: job.limits.max_samples,
        ..PlanBudget::UNLIMITED
    };
    let traj = planner
        .plan_within(&plan.strokes, plan.home_mm, &PenOverrides::default(), &budget)
        .map_err(|e| OfflineError::Plan(job.plan.clone(), e))?;
    std::fs::create_dir_all(&job.out).map_err(|e| OfflineError::CreateDir(job.out.clone(), e))?;
    let canvas = render_trajectory(&planner, &traj);
    write(&job.out.join("drawing.png"), &canvas.to_png())?;
    let body = serde_json::to_vec(&TrajectoryJson::new(&planner, &traj))
        .map_err(OfflineError::Serialise)?;
    write(&job.out.join("trajectory.json"), &body)?;
    tracing::info!(
        samples = traj.joints.len(),
        duration_s = traj.duration_s,
        lower_bound_s = traj.lower_bound_s,
        stop_and_go_s = traj.stop_and_go_s,
        deviation_max_mm = traj.deviation_max_mm,
        deviation_rms_mm = traj.deviation_rms_mm,
        planning_ms = traj.planning_ms,
        out = %job.out.display(),
        "trajectory written"
    );
    Ok(())
}

/// The counts `serve` refuses a Draw over, before any planning work.
fn check_counts(strokes: &[Vec<[f64; 2]>], limits: &PlanLimits) -> Result<(), OfflineError> {
    let over = |what, count, limit, flag| {
        (count > limit).then_some(OfflineError::TooMany { what, count, limit, flag })
    };
    let longest = strokes.iter().map(Vec::len).max().unwrap_or(0);
    let points: usize = strokes.iter().map(Vec::len).sum();
    let first = over("strokes:", strokes.len(), limits.max_strokes, "max-strokes")
        .or_else(|| {
            over(
                "a stroke of points:",
                longest,
                limits.max_points_per_stroke,
                "max-points-per-stroke",
            )
        })
        .or_else(|| over("points:", points, limits.max_points, "max-points"));
    first.map_or(Ok(()), Err)
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), OfflineError> {
    std::fs::write(path, bytes).map_err(|e| OfflineError::Write(path.to_path_buf(), e))
}
