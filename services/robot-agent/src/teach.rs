//! `robot-agent teach`: one corner of the board calibration from the arm itself. The operator
//! jogs the pen tip onto a corner of the sheet; this reads the live joints from the controller,
//! puts the tip where the planner's own kinematics and pen length say it is into the
//! calibration file, and once all four corners are there checks the board as the agent will
//! load it. Teaching through the same model that later drives the arm keeps a tool frame set on
//! the controller, or a pendant showing the flange instead of the tip, out of the calibration.

use std::path::{Path, PathBuf};

use crate::calibration::{
    Corner, TOOL_OFFSET_TOLERANCE_MM, calibration_template, taught_corners, taught_tool_offset,
    with_corner, with_tool_offset,
};
use crate::drivers::motorcortex::McConfig;
use crate::drivers::motorcortex::probe::{ReadJointsError, read_joints_at_rest};
use crate::model::Joints;
use crate::motion::{MotionConfig, MotionError, MotionPlanner};

/// Two corners closer than this (mm) are the same pose taught twice, not a sheet.
pub const MIN_CORNER_GAP_MM: f64 = 10.0;

/// One corner to teach.
#[derive(Debug, Clone)]
pub struct TeachJob {
    pub controller: McConfig,
    pub corner: Corner,
    /// The calibration file; created when missing.
    pub calibration: PathBuf,
    /// Robot model and pen length the tip is computed with; the rest checks the board.
    pub motion: MotionConfig,
    /// Sheet size written into a new file (mm).
    pub canvas_mm: [f64; 2],
}

/// What teaching a corner did.
#[derive(Debug, Clone, PartialEq)]
pub struct TeachReport {
    pub corner: Corner,
    pub joints: Joints,
    /// The pen tip, robot base frame (m).
    pub tip: [f64; 3],
    /// The pen length it was computed with, written into the file (mm).
    pub tool_offset_mm: f64,
    /// The file did not exist before.
    pub created: bool,
    /// Corners still to teach.
    pub missing: Vec<Corner>,
    /// With all four corners: the board as the agent will load it.
    pub board: Option<BoardCheck>,
}

/// The taught board as the planner fits it.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardCheck {
    /// Distance of each corner from the fitted plane (mm).
    pub plane_residual_mm: [f64; 4],
    pub shape_residual_mm: f64,
    /// Canvas probe points the arm reaches safely, of all probed.
    pub coverage: (usize, usize),
}

/// Why a corner was not taught, or the board it completes is not usable.
#[derive(Debug, thiserror::Error)]
pub enum TeachError {
    #[error("reading the arm's joints")]
    Joints(#[source] ReadJointsError),
    #[error("--tool-offset-mm or --robot-model: {0}")]
    Setting(String),
    #[error("reading {}", .0.display())]
    Read(PathBuf, #[source] std::io::Error),
    #[error("{}: {message}", .path.display())]
    File { path: PathBuf, message: String },
    #[error(
        "the pen tip is {distance_mm:.1} mm from the taught {other}: move the arm to the \
         {corner} corner first (the file is unchanged)"
    )]
    SamePose { corner: Corner, other: Corner, distance_mm: f64 },
    #[error(
        "the other corners in the file were taught with a {taught_mm} mm pen, this one with \
         {running_mm} mm (--tool-offset-mm): teach them all with one pen (the file is unchanged)"
    )]
    OtherPen { taught_mm: f64, running_mm: f64 },
    #[error("writing {}", .0.display())]
    Write(PathBuf, #[source] std::io::Error),
    #[error(
        "{corner} is taught, but the four corners do not make a board the agent can use (the \
         file is written; re-teach the corner this names)"
    )]
    Board {
        corner: Corner,
        #[source]
        source: MotionError,
    },
}

/// Teaches `job.corner` from the arm's live joints (call from a plain thread: it runs its own
/// runtime to read them).
pub fn teach(job: &TeachJob) -> Result<TeachReport, TeachError> {
    job.motion.validate().map_err(|e| TeachError::Setting(e.to_string()))?;
    let arm = job.motion.robot_model.arm(job.motion.tool_offset_mm * 1e-3);
    let joints = read_joints_at_rest(&job.controller).map_err(TeachError::Joints)?;
    let tip: [f64; 3] = arm.fk_tip(&joints).into();
    let path = &job.calibration;
    let (text, created) = match std::fs::read_to_string(path) {
        Ok(t) => (t, false),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            (calibration_template(job.canvas_mm[0], job.canvas_mm[1]), true)
        }
        Err(e) => return Err(TeachError::Read(path.clone(), e)),
    };
    let file_error = |message: String| TeachError::File { path: path.clone(), message };
    let before = taught_corners(&text).map_err(file_error)?;
    for (other, xyz) in Corner::ALL.iter().zip(before) {
        let Some(xyz) = xyz else { continue };
        let distance_mm = (0..3).map(|i| (xyz[i] - tip[i]).powi(2)).sum::<f64>().sqrt() * 1e3;
        if *other != job.corner && distance_mm < MIN_CORNER_GAP_MM {
            return Err(TeachError::SamePose { corner: job.corner, other: *other, distance_mm });
        }
    }
    let running_mm = job.motion.tool_offset_mm;
    if let Some(taught_mm) = taught_tool_offset(&text).map_err(file_error)?
        && Corner::ALL.iter().zip(before).any(|(c, xyz)| *c != job.corner && xyz.is_some())
        && (taught_mm - running_mm).abs() > TOOL_OFFSET_TOLERANCE_MM
    {
        return Err(TeachError::OtherPen { taught_mm, running_mm });
    }
    let edited = with_corner(&text, job.corner, tip)
        .and_then(|t| with_tool_offset(&t, running_mm))
        .map_err(file_error)?;
    write_atomically(path, &edited)?;
    let after = taught_corners(&edited).map_err(file_error)?;
    let missing: Vec<Corner> =
        Corner::ALL.iter().zip(after).filter(|(_, c)| c.is_none()).map(|(c, _)| *c).collect();
    let board = if missing.is_empty() {
        let cfg = MotionConfig { calibration: Some(path.clone()), ..job.motion.clone() };
        let planner = MotionPlanner::new(&cfg)
            .map_err(|source| TeachError::Board { corner: job.corner, source })?;
        let b = planner.board();
        Some(BoardCheck {
            plane_residual_mm: b.plane_residual_mm,
            shape_residual_mm: b.shape_residual_mm,
            coverage: planner.canvas_coverage(),
        })
    } else {
        None
    };
    tracing::debug!(corner = %job.corner, ?tip, missing = missing.len(), "corner taught");
    Ok(TeachReport {
        corner: job.corner,
        joints,
        tip,
        tool_offset_mm: running_mm,
        created,
        missing,
        board,
    })
}

/// Replaces `path` with `text` in one step: a crash mid-write leaves the old file.
fn write_atomically(path: &Path, text: &str) -> Result<(), TeachError> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.teach-tmp"));
    if name.is_empty() {
        let e = std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file name");
        return Err(TeachError::Write(path.to_path_buf(), e));
    }
    std::fs::write(&tmp, text).map_err(|e| TeachError::Write(tmp.clone(), e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        TeachError::Write(path.to_path_buf(), e)
    })
}
