//! Bring-up check of a controller: connect, log in, read the tree, check the configured paths,
//! read the live joints and compare the controller's flange pose with our kinematics'.

use std::time::Duration;

use super::config::McConfig;
use super::link::connect_error;
use crate::kinematics::UrArm;
use crate::model::{JOINTS, Joints};

/// Largest flange position gap (mm) between the controller's pose and ours that passes.
pub const POSE_TOLERANCE_MM: f64 = 2.0;
/// Largest flange orientation gap (rad, per Euler angle) that passes.
pub const ORIENTATION_TOLERANCE_RAD: f64 = 0.01;

/// One configured path and what the tree says about it.
#[derive(Debug, Clone, PartialEq)]
pub struct PathCheck {
    pub setting: &'static str,
    pub path: String,
    /// `DOUBLE[6]`-like description when present.
    pub found: Option<String>,
}

/// What `robot-agent probe` found; `problems` empty means the controller is usable.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ProbeReport {
    pub url: String,
    pub tree_hash: Option<u32>,
    pub parameters: usize,
    pub routed: bool,
    pub session_token: bool,
    pub paths: Vec<PathCheck>,
    pub state: Option<i32>,
    pub joints: Option<Joints>,
    /// Our flange pose: x, y, z (m), then Euler ZYX rz, ry, rx (rad), the controller's layout.
    pub ours: Option<[f64; 6]>,
    pub controllers: Option<Vec<f64>>,
    pub position_gap_mm: Option<f64>,
    pub orientation_gap_rad: Option<f64>,
    pub problems: Vec<String>,
}

fn wrap(a: f64) -> f64 {
    let t = (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU);
    t - std::f64::consts::PI
}

/// The flange pose as [x, y, z, rz, ry, rx].
pub fn flange_xyz_zyx(arm: &UrArm, q: &Joints) -> [f64; 6] {
    let f = arm.fk_flange(q);
    let r = f.rot;
    let rz = r[(1, 0)].atan2(r[(0, 0)]);
    let ry = (-r[(2, 0)]).clamp(-1.0, 1.0).asin();
    let rx = r[(2, 1)].atan2(r[(2, 2)]);
    [f.pos.x, f.pos.y, f.pos.z, rz, ry, rx]
}

/// How long the arm must hold still for its joints to be taken as a taught pose, and how far
/// (rad) any joint may move meanwhile: a pendant jog still settling, or an arm still driven,
/// would teach a point it is only passing through.
pub const STILL_FOR: Duration = Duration::from_millis(200);
pub const STILL_RAD: f64 = 1e-4;

/// Why the live joints could not be read as a pose at rest.
#[derive(Debug, thiserror::Error)]
pub enum ReadJointsError {
    #[error(transparent)]
    Config(#[from] super::config::ConfigError),
    #[error("{0}")]
    Connect(String),
    #[error("reading {path}: {message}")]
    Read { path: String, message: String },
    #[error(
        "the arm is moving (joint {} moved {moved_rad:.5} rad in {} ms); teach with it at rest",
        joint + 1,
        STILL_FOR.as_millis()
    )]
    Moving { joint: usize, moved_rad: f64 },
}

/// The arm's live joints, read twice [`STILL_FOR`] apart and refused unless it held still
/// (on its own runtime; call from a plain thread).
pub fn read_joints_at_rest(cfg: &McConfig) -> Result<Joints, ReadJointsError> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| ReadJointsError::Connect(format!("no async runtime: {e}")))?;
    rt.block_on(async {
        let client = motorcortex::Client::connect(cfg.connect_options()?)
            .await
            .map_err(|e| ReadJointsError::Connect(connect_error(&cfg.url, e).to_string()))?;
        let path = cfg.paths.joints_actual.as_str();
        let read = async || -> Result<Joints, ReadJointsError> {
            let bad = |message: String| ReadJointsError::Read { path: path.to_string(), message };
            let values = client.get_many(&[path]).await.map_err(|e| bad(e.to_string()))?;
            let v = values
                .first()
                .and_then(|v| v.value.as_f64s())
                .filter(|v| v.len() >= JOINTS && v.iter().all(|x| x.is_finite()))
                .ok_or_else(|| bad("it does not hold six joint angles".to_string()))?;
            Ok(std::array::from_fn(|i| v[i]))
        };
        let result = async {
            let first = read().await?;
            tokio::time::sleep(STILL_FOR).await;
            let second = read().await?;
            let (joint, moved_rad) = (0..JOINTS)
                .map(|j| (j, (second[j] - first[j]).abs()))
                .fold((0, 0.0), |w, c| if c.1 > w.1 { c } else { w });
            if moved_rad > STILL_RAD {
                return Err(ReadJointsError::Moving { joint, moved_rad });
            }
            Ok(second)
        }
        .await;
        client.close().await;
        result
    })
}

/// Runs the probe (on its own runtime; call from a plain thread).
pub fn probe(cfg: &McConfig, arm: &UrArm) -> ProbeReport {
    let mut report = ProbeReport { url: cfg.url.clone(), ..ProbeReport::default() };
    let rt = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
        Ok(rt) => rt,
        Err(e) => {
            report.problems.push(format!("no async runtime: {e}"));
            return report;
        }
    };
    rt.block_on(probe_async(cfg, arm, &mut report));
    report
}

async fn probe_async(cfg: &McConfig, arm: &UrArm, r: &mut ProbeReport) {
    let opts = match cfg.connect_options() {
        Ok(o) => o,
        Err(e) => {
            r.problems.push(e.to_string());
            return;
        }
    };
    let client = match motorcortex::Client::connect(opts).await {
        Ok(c) => c,
        Err(e) => {
            r.problems.push(connect_error(&cfg.url, e).to_string());
            return;
        }
    };
    let tree = client.tree();
    r.parameters = tree.len();
    r.routed = client.is_routed();
    r.session_token = client.session_token().is_some();
    r.tree_hash = client.tree_hash().await.ok();
    for (setting, path) in cfg.paths.all() {
        let found = tree.get(path).map(|i| {
            let ty = motorcortex::DataType::from_tag(i.data_type)
                .map_or_else(|| format!("type {}", i.data_type), |t| format!("{t:?}"));
            format!("{ty}[{}]", i.number_of_elements)
        });
        if found.is_none() {
            r.problems.push(format!("no parameter {path:?} ({setting}) in the tree"));
        }
        r.paths.push(PathCheck { setting, path: path.to_string(), found });
    }
    let wanted = [
        cfg.paths.state.as_str(),
        cfg.paths.joints_actual.as_str(),
        cfg.paths.tool_pose_actual.as_str(),
    ];
    if wanted.iter().any(|p| !tree.contains(p)) {
        client.close().await;
        return;
    }
    match client.get_many(&wanted).await {
        Ok(values) => {
            r.state = values[0].value.as_i64().map(|v| v as i32);
            let joints = values[1].value.as_f64s().filter(|v| v.len() >= JOINTS);
            r.joints = joints.map(|v| std::array::from_fn(|i| v[i]));
            r.controllers = values[2].value.as_f64s();
            if r.joints.is_none() {
                r.problems.push(format!("{} does not hold six joint angles", wanted[1]));
            }
        }
        Err(e) => r.problems.push(format!("reading the live values: {e}")),
    }
    if let Some(q) = r.joints {
        let ours = flange_xyz_zyx(arm, &q);
        r.ours = Some(ours);
        match r.controllers.as_deref() {
            Some(c) if c.len() >= 6 => {
                let d = (0..3).map(|i| (ours[i] - c[i]).powi(2)).sum::<f64>().sqrt() * 1e3;
                let o = (3..6).map(|i| wrap(ours[i] - c[i]).abs()).fold(0.0, f64::max);
                r.position_gap_mm = Some(d);
                r.orientation_gap_rad = Some(o);
                if d > POSE_TOLERANCE_MM || o > ORIENTATION_TOLERANCE_RAD {
                    r.problems.push(format!(
                        "our kinematics puts the flange {d:.2} mm / {o:.4} rad from the \
                         controller's pose (tolerance {POSE_TOLERANCE_MM} mm / \
                         {ORIENTATION_TOLERANCE_RAD} rad): check the robot model and the tool \
                         frame"
                    ));
                }
            }
            _ => r.problems.push(format!("{} does not hold a six-value pose", wanted[2])),
        }
    }
    // Frames, not only replies: the driver is paced by them.
    let paths = [cfg.paths.joints_actual.as_str(), cfg.paths.state.as_str()];
    match client.subscribe("geminipainter-probe", &paths, 10).await {
        Ok(mut sub) => {
            if let Err(e) = sub.next_within(Duration::from_secs(1)).await {
                r.problems.push(format!("no joint frame within 1 s of subscribing: {e}"));
            }
            let _ = sub.close().await;
        }
        Err(e) => r.problems.push(format!("subscribing to the joints: {e}")),
    }
    client.close().await;
}
