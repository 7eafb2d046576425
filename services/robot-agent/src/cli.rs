//! Command line of the `robot-agent` binary: `serve` (the gRPC agent), `plan` (offline motion
//! planning), `probe` (a controller's bring-up check) and `teach` (a calibration corner from
//! the arm). Every flag has an env fallback so deployments configure by environment.

use std::net::SocketAddr;
use std::time::Duration;

use anyhow::Context as _;
use clap::{Args, Parser, Subcommand};

use std::path::PathBuf;

use crate::calibration::Corner;
use crate::drivers::DriverKind;
use crate::drivers::motorcortex::McConfig;
use crate::drivers::motorcortex::probe::{ProbeReport, probe};
use crate::motion::{InvalidSetting, MotionConfig, RobotModel};
use crate::offline::PlanJob;
use crate::server::{
    ConnLimits, PauseSettings, PeerNet, PlanLimits, ServeConfig, SheetChange, SimOptions,
};
use crate::teach::{TeachJob, TeachReport, teach};

/// Flag names follow the [`MotionConfig`] fields; this names the flag of a refused setting.
fn flag_message(e: &InvalidSetting) -> String {
    format!("--{} {}", e.setting.replace('_', "-"), e.problem)
}

impl clap::ValueEnum for RobotModel {
    fn value_variants<'a>() -> &'a [Self] {
        &RobotModel::ALL
    }
    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.name()).help(self.description()))
    }
}

impl clap::ValueEnum for Corner {
    fn value_variants<'a>() -> &'a [Self] {
        &Corner::ALL
    }
    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.flag()))
    }
}

impl clap::ValueEnum for SheetChange {
    fn value_variants<'a>() -> &'a [Self] {
        &SheetChange::ALL
    }
    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.as_str()).help(self.description()))
    }
}

impl clap::ValueEnum for DriverKind {
    fn value_variants<'a>() -> &'a [Self] {
        &DriverKind::ALL
    }
    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.as_str()).help(self.description()))
    }
}

/// Motion planning flags, shared by `serve` and `plan`; defaults are [`MotionConfig`]'s.
#[derive(Debug, Clone, Args)]
pub struct MotionArgs {
    /// Arm kinematics preset.
    #[arg(long, env = "AGENT_ROBOT_MODEL", value_enum, default_value_t = MotionConfig::default().robot_model)]
    pub robot_model: RobotModel,
    /// Board calibration TOML (four taught corners); without it a built-in A4 board in front
    /// of the robot is used.
    #[arg(long, env = "AGENT_CALIBRATION")]
    pub calibration: Option<PathBuf>,
    /// Pen length along the flange z axis (mm).
    #[arg(long, env = "AGENT_TOOL_OFFSET_MM", default_value_t = MotionConfig::default().tool_offset_mm)]
    pub tool_offset_mm: f64,
    /// Tool-speed cap (mm/s); ISO 10218-1 reduced speed is 250.
    #[arg(long, env = "AGENT_TOOL_SPEED_MM_S", default_value_t = MotionConfig::default().tool_speed_mm_s)]
    pub tool_speed_mm_s: f64,
    /// Cartesian acceleration limit of the pen tip (mm/s²), tangential plus centripetal.
    #[arg(long, env = "AGENT_TOOL_ACCEL_MM_S2", default_value_t = MotionConfig::default().tool_accel_mm_s2)]
    pub tool_accel_mm_s2: f64,
    /// Speed of lowering onto and lifting off the board (mm/s).
    #[arg(long, env = "AGENT_APPROACH_SPEED_MM_S", default_value_t = MotionConfig::default().approach_speed_mm_s)]
    pub approach_speed_mm_s: f64,
    /// Controller sample rate of the trajectory (Hz).
    #[arg(long, env = "AGENT_CONTROLLER_HZ", default_value_t = MotionConfig::default().controller_hz)]
    pub controller_hz: f64,
    /// Scale of the nominal joint velocity and acceleration limits (0, 1].
    #[arg(long, env = "AGENT_LIMIT_SCALE", default_value_t = MotionConfig::default().limit_scale)]
    pub limit_scale: f64,
    /// Largest corner blend radius (mm).
    #[arg(long, env = "AGENT_BLEND_MM", default_value_t = MotionConfig::default().blend_mm)]
    pub blend_mm: f64,
    /// How far a blend may pass from the sketch's corner (mm).
    #[arg(long, env = "AGENT_BLEND_TOLERANCE_MM", default_value_t = MotionConfig::default().blend_tolerance_mm)]
    pub blend_tolerance_mm: f64,
    /// Least pen clearance above the board of a hop between near strokes (mm); the hop grows
    /// with the travel up to the lift height. A value at or above the lift always lifts fully.
    #[arg(long, env = "AGENT_HOP_MM", default_value_t = MotionConfig::default().hop_mm)]
    pub hop_mm: f64,
}

impl MotionArgs {
    /// The planner's configuration, range-checked, with errors naming the flag.
    pub fn to_config(&self) -> Result<MotionConfig, String> {
        let cfg = MotionConfig {
            robot_model: self.robot_model,
            calibration: self.calibration.clone(),
            tool_offset_mm: self.tool_offset_mm,
            tool_speed_mm_s: self.tool_speed_mm_s,
            tool_accel_mm_s2: self.tool_accel_mm_s2,
            approach_speed_mm_s: self.approach_speed_mm_s,
            controller_hz: self.controller_hz,
            limit_scale: self.limit_scale,
            blend_mm: self.blend_mm,
            blend_tolerance_mm: self.blend_tolerance_mm,
            hop_mm: self.hop_mm,
        };
        cfg.validate().map_err(|e| flag_message(&e))?;
        Ok(cfg)
    }
}

/// `plan` flags.
#[derive(Debug, Clone, Args)]
pub struct PlanArgs {
    /// plan.json written by the portrait-service.
    pub plan: PathBuf,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub motion: MotionArgs,
    /// The same bounds as `serve`: a plan over them is refused here as it would be there.
    #[command(flatten)]
    pub limits: LimitArgs,
}

#[derive(Debug, Parser)]
#[command(
    name = "robot-agent",
    version,
    about = "GeminiPainter robot agent: plans and draws portraits on one arm"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

// Parsed once at start-up and matched at once: the size of the serve flags costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the gRPC agent (painter.v1.RobotAgent, health, reflection).
    Serve(ServeArgs),
    /// Plan the motion for a plan.json offline; writes trajectory.json and drawing.png.
    Plan(PlanArgs),
    /// Check a Motorcortex controller before the first drawing: login, tree, paths, live
    /// joints, our pose next to the controller's. Exits non-zero on any problem.
    Probe(ProbeArgs),
    /// Teach one corner of the board calibration: jog the pen tip onto the sheet's corner,
    /// then run this; it reads the live joints from the controller, writes the tip's position
    /// into the calibration file (created when missing) and, once all four corners are
    /// taught, checks the board as `serve --calibration` will load it.
    Teach(TeachArgs),
}

/// `teach` flags.
#[derive(Debug, Clone, Args)]
pub struct TeachArgs {
    /// Agent TOML configuration with a `[motorcortex]` section.
    #[arg(long, env = "AGENT_CONFIG")]
    pub config: PathBuf,
    /// The corner the pen tip is on, as seen from the pen side.
    #[arg(long, value_enum)]
    pub corner: Corner,
    /// Calibration file to write (the one `serve --calibration` loads).
    #[arg(long, env = "AGENT_CALIBRATION")]
    pub calibration: PathBuf,
    /// Arm kinematics the tip is computed with.
    #[arg(long, env = "AGENT_ROBOT_MODEL", value_enum, default_value_t = MotionConfig::default().robot_model)]
    pub robot_model: RobotModel,
    /// Pen length along the flange z axis (mm), as the agent is started with.
    #[arg(long, env = "AGENT_TOOL_OFFSET_MM", default_value_t = MotionConfig::default().tool_offset_mm)]
    pub tool_offset_mm: f64,
    /// Sheet width written into a new calibration file (mm).
    #[arg(long, default_value_t = 210.0, value_parser = positive)]
    pub canvas_width_mm: f64,
    /// Sheet height written into a new calibration file (mm).
    #[arg(long, default_value_t = 297.0, value_parser = positive)]
    pub canvas_height_mm: f64,
}

/// `probe` flags.
#[derive(Debug, Clone, Args)]
pub struct ProbeArgs {
    /// Agent TOML configuration with a `[motorcortex]` section.
    #[arg(long, env = "AGENT_CONFIG")]
    pub config: PathBuf,
    /// Arm kinematics the pose is computed with.
    #[arg(long, env = "AGENT_ROBOT_MODEL", value_enum, default_value_t = MotionConfig::default().robot_model)]
    pub robot_model: RobotModel,
}

fn positive(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{s:?} is not a number: {e}"))?;
    if v.is_finite() && v > 0.0 { Ok(v) } else { Err(format!("must be > 0, got {v}")) }
}

#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Address to listen on; port 0 picks a free port (printed as `listening on ADDR`).
    #[arg(long, env = "AGENT_LISTEN", default_value = "127.0.0.1:50051")]
    pub listen: SocketAddr,
    /// Arm driver.
    #[arg(long, env = "AGENT_DRIVER", value_enum, default_value_t = DriverKind::Sim)]
    pub driver: DriverKind,
    /// Agent TOML configuration; `--driver motorcortex` reads its `[motorcortex]` section
    /// (controller URL, certificate pin, where the credentials are, parameter paths).
    #[arg(long, env = "AGENT_CONFIG")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub motion: MotionArgs,
    /// Run the simulated arm this many times faster than real time.
    #[arg(long, env = "AGENT_SIM_SPEED", default_value_t = 1.0, value_parser = positive)]
    pub sim_speed: f64,
    /// Failure injection (tests): the simulated arm stops answering after this many seconds
    /// of simulated motion.
    #[arg(long, env = "AGENT_SIM_FAIL_AFTER_S", value_parser = positive)]
    pub sim_fail_after_s: Option<f64>,
    /// Failure injection (tests): the simulated arm reports a joint drive fault after this many
    /// seconds of simulated motion.
    #[arg(long, env = "AGENT_SIM_JOINT_FAULT_AFTER_S", value_parser = positive)]
    pub sim_joint_fault_after_s: Option<f64>,
    /// Failure injection (tests): the simulated arm's joint 1 is pushed 0.05 rad once it has
    /// had no set-point for this many seconds (a paused arm someone moved).
    #[arg(long, env = "AGENT_SIM_NUDGE_AFTER_IDLE_S", value_parser = positive)]
    pub sim_nudge_after_idle_s: Option<f64>,
    /// A paused drawing that holds longer than this ends as aborted, pen up (s).
    #[arg(long, env = "AGENT_MAX_PAUSE_S", default_value_t = 900.0, value_parser = positive)]
    pub max_pause_s: f64,
    /// Resume refuses when any joint is further than this from where the arm held (rad).
    #[arg(long, env = "AGENT_RESUME_TOLERANCE_RAD", default_value_t = 0.01, value_parser = positive)]
    pub resume_tolerance_rad: f64,
    /// Bearer token required on every call (`authorization: Bearer <token>`). Required when
    /// listening on a non-loopback address; prefer the environment to the command line, where
    /// other users can read it.
    #[arg(long, env = "AGENT_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Serve a non-loopback address without a token (a warning is logged every minute).
    #[arg(long, env = "AGENT_INSECURE_NO_TOKEN")]
    pub insecure_no_token: bool,
    #[command(flatten)]
    pub limits: LimitArgs,
    /// Robot id reported by Info [default: <hostname>-<port>].
    #[arg(long, env = "AGENT_ROBOT_ID")]
    pub robot_id: Option<String>,
    /// Finished drawings kept for GetDrawing.
    #[arg(long, env = "AGENT_KEEP_DRAWINGS", default_value_t = 16)]
    pub keep_drawings: usize,
    /// Plans with more points start drawing once their first strokes are planned, the rest
    /// planned while the arm draws them (one stop at the top of a hop); 0: always plan whole.
    #[arg(long, env = "AGENT_PLAN_AHEAD_POINTS", default_value_t = crate::server::PLAN_AHEAD_POINTS)]
    pub plan_ahead_points: usize,
    /// Who says a fresh sheet is on the board before the next job: `operator` refuses new
    /// jobs after each drawing (and at start) until the operator confirms one; default
    /// `operator` with a real arm, `auto` with the simulated one.
    #[arg(long, env = "AGENT_SHEET_CHANGE", value_enum)]
    pub sheet_change: Option<SheetChange>,
    /// Arm watchdog: no feedback for this long while moving stops the job (ms).
    #[arg(long, env = "AGENT_WATCHDOG_MS", default_value_t = 150)]
    pub watchdog_ms: u64,
    /// Most TCP connections held at once; one more is closed as soon as it is accepted.
    #[arg(long, env = "AGENT_MAX_CONNECTIONS", default_value_t = ConnLimits::default().max_total as u32,
          value_parser = clap::value_parser!(u32).range(1..))]
    pub max_connections: u32,
    /// Most TCP connections from one peer address.
    #[arg(long, env = "AGENT_MAX_CONNECTIONS_PER_IP", default_value_t = ConnLimits::default().max_per_ip as u32,
          value_parser = clap::value_parser!(u32).range(1..))]
    pub max_connections_per_ip: u32,
    /// A new connection that has not sent its HTTP/2 preface after this long is closed (s).
    #[arg(long, env = "AGENT_HANDSHAKE_TIMEOUT_SECS", default_value_t = ConnLimits::default().handshake.as_secs_f64(), value_parser = positive)]
    pub handshake_timeout_secs: f64,
    /// Networks a connection may come from (`10.0.0.5`, `192.168.10.0/24`; repeatable; env:
    /// comma-separated); others are closed as soon as they are accepted, before they take a
    /// place. Default: any. Name the service's address, so nobody else on the arm's network
    /// can fill the agent's connections.
    #[arg(long = "allow-peer", env = "AGENT_ALLOW_PEERS", value_delimiter = ',')]
    pub allow_peers: Vec<PeerNet>,
}

/// Bounds of one Draw; defaults are [`PlanLimits`]'s.
#[derive(Debug, Clone, Args)]
pub struct LimitArgs {
    /// Most strokes in one plan.
    #[arg(long, env = "AGENT_MAX_STROKES", default_value_t = PlanLimits::default().max_strokes)]
    pub max_strokes: usize,
    /// Most points in one stroke.
    #[arg(long, env = "AGENT_MAX_POINTS_PER_STROKE", default_value_t = PlanLimits::default().max_points_per_stroke)]
    pub max_points_per_stroke: usize,
    /// Most points in one plan, over all strokes.
    #[arg(long, env = "AGENT_MAX_POINTS", default_value_t = PlanLimits::default().max_points)]
    pub max_points: usize,
    /// Longest drawing accepted (s).
    #[arg(long, env = "AGENT_MAX_DRAWING_S", default_value_t = PlanLimits::default().max_duration_s, value_parser = positive)]
    pub max_drawing_s: f64,
    /// Most controller samples of one trajectory.
    #[arg(long, env = "AGENT_MAX_SAMPLES", default_value_t = PlanLimits::default().max_samples)]
    pub max_samples: usize,
}

impl LimitArgs {
    pub fn to_limits(&self) -> Result<PlanLimits, String> {
        let limits = PlanLimits {
            max_strokes: self.max_strokes,
            max_points_per_stroke: self.max_points_per_stroke,
            max_points: self.max_points,
            max_duration_s: self.max_drawing_s,
            max_samples: self.max_samples,
        };
        limits.validate().map_err(|name| {
            let flag = if name == "max_duration_s" {
                "max-drawing-s".to_string()
            } else {
                name.replace('_', "-")
            };
            format!("--{flag} must be a positive number")
        })?;
        Ok(limits)
    }
}

impl ServeArgs {
    /// The agent's configuration; fails with a message naming the flag of a setting out of range.
    pub fn to_config(&self) -> Result<ServeConfig, String> {
        let motion = self.motion.to_config()?;
        let motorcortex = match (self.driver, &self.config) {
            (DriverKind::Motorcortex, Some(path)) => {
                Some(McConfig::from_file(path).map_err(|e| format!("--config {e}"))?)
            }
            (DriverKind::Motorcortex, None) => {
                return Err("--driver motorcortex needs --config FILE with a [motorcortex] \
                            section"
                    .into());
            }
            (DriverKind::Sim, _) => None,
        };
        Ok(ServeConfig {
            motorcortex,
            robot_id: self.robot_id.clone(),
            driver: self.driver,
            motion: motion.clone(),
            sim: SimOptions {
                speed: self.sim_speed,
                fail_after_s: self.sim_fail_after_s,
                fail_after_cycles: None,
                joint_fault_after_s: self.sim_joint_fault_after_s,
                nudge_after_idle_s: self.sim_nudge_after_idle_s,
            },
            pause: PauseSettings {
                max_pause: Duration::from_secs_f64(self.max_pause_s.min(1e9)),
                resume_tolerance_rad: self.resume_tolerance_rad,
            },
            token: self.token.clone(),
            insecure_no_token: self.insecure_no_token,
            limits: self.limits.to_limits()?,
            keep_drawings: self.keep_drawings,
            plan_ahead_points: self.plan_ahead_points,
            sheet_change: self.sheet_change,
            watchdog: Duration::from_millis(self.watchdog_ms.max(1)),
            conns: ConnLimits {
                max_total: self.max_connections as usize,
                max_per_ip: self.max_connections_per_ip as usize,
                handshake: Duration::from_secs_f64(self.handshake_timeout_secs),
                allow: self.allow_peers.clone(),
            },
            ..ServeConfig::new(motion)
        })
    }
}

/// Parses `serve` flags (without the subcommand) into a config, as the binary would.
#[cfg(test)]
fn serve_config_from_args<I, T>(args: I) -> Result<ServeConfig, String>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    #[derive(Parser)]
    struct Wrapper {
        #[command(flatten)]
        serve: ServeArgs,
    }
    let argv = std::iter::once(std::ffi::OsString::from("robot-agent"))
        .chain(args.into_iter().map(Into::into));
    Wrapper::try_parse_from(argv).map_err(|e| e.to_string())?.serve.to_config()
}

fn init_tracing() {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    use std::io::IsTerminal as _;
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .try_init();
}

async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(e) = tokio::signal::ctrl_c().await {
            tracing::warn!(error = %e, "cannot listen for ctrl-c");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::warn!(error = %e, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => tracing::info!("ctrl-c: shutting down"),
        _ = term => tracing::info!("SIGTERM: shutting down"),
    }
}

async fn serve(args: ServeArgs) -> anyhow::Result<()> {
    let cfg = args.to_config().map_err(anyhow::Error::msg)?;
    let listener = tokio::net::TcpListener::bind(args.listen)
        .await
        .with_context(|| format!("binding {}", args.listen))?;
    let addr = listener.local_addr().context("reading the bound address")?;
    // Build before announcing the port, so "listening" means ready to draw.
    let app = crate::server::App::build(&cfg, addr)?;
    #[allow(clippy::print_stdout)]
    {
        // The one line on stdout: test harnesses and scripts read the port from it.
        println!("listening on {addr}");
    }
    Ok(app.run(listener, shutdown_signal()).await?)
}

/// Prints the probe's findings; stdout is the probe's report.
#[allow(clippy::print_stdout)]
fn print_probe(r: &ProbeReport) {
    println!("controller   {}", r.url);
    let hash = r.tree_hash.map_or_else(|| "?".to_string(), |h| format!("{h:#010x}"));
    println!(
        "engine       tree hash {hash}, {} parameters, {} data stream, session token {}",
        r.parameters,
        if r.routed { "routed (cookie)" } else { "anonymous" },
        if r.session_token { "yes" } else { "no" }
    );
    for p in &r.paths {
        let found = p.found.as_deref().unwrap_or("MISSING");
        println!("path         {:<17} {:<55} {found}", p.setting, p.path);
    }
    if let Some(s) = r.state {
        println!("state        {s}");
    }
    let fmt = |v: &[f64]| v.iter().map(|x| format!("{x:+.5}")).collect::<Vec<_>>().join(" ");
    if let Some(q) = &r.joints {
        println!("joints (rad) {}", fmt(q));
    }
    if let Some(p) = &r.ours {
        println!("pose ours    {}   (x y z m, rz ry rx rad)", fmt(p));
    }
    if let Some(p) = &r.controllers {
        println!("pose ctrl    {}", fmt(p));
    }
    if let (Some(d), Some(o)) = (r.position_gap_mm, r.orientation_gap_rad) {
        println!("pose gap     {d:.3} mm, {o:.5} rad");
    }
    if r.problems.is_empty() {
        println!("result       ok");
    }
    for p in &r.problems {
        println!("problem      {p}");
    }
}

/// Prints what teaching a corner did; stdout is the report.
#[allow(clippy::print_stdout)]
fn print_teach(r: &TeachReport, file: &std::path::Path) {
    let fmt = |v: &[f64]| v.iter().map(|x| format!("{x:+.5}")).collect::<Vec<_>>().join(" ");
    println!("corner       {}", r.corner.flag());
    println!("joints (rad) {}", fmt(&r.joints));
    println!("pen tip (m)  {}   (robot base frame, pen {} mm)", fmt(&r.tip), r.tool_offset_mm);
    println!("file         {}{}", file.display(), if r.created { " (created)" } else { "" });
    if !r.missing.is_empty() {
        let names: Vec<String> = r.missing.iter().map(|c| c.flag().to_string()).collect();
        println!("still to teach {}", names.join(", "));
    }
    if let Some(b) = &r.board {
        let off: Vec<String> = b.plane_residual_mm.iter().map(|r| format!("{r:+.2}")).collect();
        println!(
            "board        corners off its plane {} mm, {:.2} mm from a parallelogram, {} of {} \
             probe points in safe reach",
            off.join(" "),
            b.shape_residual_mm,
            b.coverage.0,
            b.coverage.1
        );
        println!("result       ok: start the agent with --calibration {}", file.display());
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Serve(args) => tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()
            .context("starting the async runtime")?
            .block_on(serve(args)),
        Command::Plan(args) => {
            let job = PlanJob {
                plan: args.plan,
                out: args.out,
                motion: args.motion.to_config().map_err(anyhow::Error::msg)?,
                limits: args.limits.to_limits().map_err(anyhow::Error::msg)?,
            };
            Ok(crate::offline::plan_command(&job)?)
        }
        Command::Probe(args) => {
            let cfg =
                McConfig::from_file(&args.config).map_err(|e| anyhow::anyhow!("--config {e}"))?;
            let arm = args.robot_model.arm(0.0);
            let report = probe(&cfg, &arm);
            print_probe(&report);
            anyhow::ensure!(
                report.problems.is_empty(),
                "the probe found {} problem(s)",
                report.problems.len()
            );
            Ok(())
        }
        Command::Teach(args) => {
            let controller =
                McConfig::from_file(&args.config).map_err(|e| anyhow::anyhow!("--config {e}"))?;
            let job = TeachJob {
                controller,
                corner: args.corner,
                calibration: args.calibration.clone(),
                motion: MotionConfig {
                    robot_model: args.robot_model,
                    tool_offset_mm: args.tool_offset_mm,
                    ..MotionConfig::default()
                },
                canvas_mm: [args.canvas_width_mm, args.canvas_height_mm],
            };
            let report = teach(&job)?;
            print_teach(&report, &args.calibration);
            Ok(())
        }
    }
}

/// Entry point of the binary: one clear error line on stderr and a non-zero exit on failure.
pub fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    init_tracing();
    if let Err(e) = run(cli) {
        eprintln!("robot-agent: error: {e:#}");
        std::process::exit(1);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn serve_flags_parse() {
        let cfg = serve_config_from_args([
            "--sim-speed",
            "50",
            "--token",
            "t",
            "--robot-id",
            "r1",
            "--robot-model",
            "ur5e",
        ])
        .unwrap();
        assert_eq!(cfg.sim.speed, 50.0);
        assert_eq!(cfg.token.as_deref(), Some("t"));
        assert_eq!(cfg.robot_id.as_deref(), Some("r1"));
        assert!(serve_config_from_args(["--sim-speed", "0"]).is_err());
        assert!(serve_config_from_args(["--driver", "foo"]).is_err());
    }

    #[test]
    fn flag_defaults_are_the_config_defaults() {
        let cfg = serve_config_from_args(Vec::<String>::new()).unwrap();
        assert_eq!(cfg.motion, MotionConfig::default());
        assert_eq!(cfg.sim, SimOptions::default());
        assert_eq!(cfg.keep_drawings, ServeConfig::default().keep_drawings);
        assert_eq!(cfg.watchdog, ServeConfig::default().watchdog);
        assert_eq!(cfg.limits, PlanLimits::default());
        assert!(!cfg.insecure_no_token);
    }

    #[test]
    fn limit_flags_parse_and_zero_is_refused() {
        let cfg = serve_config_from_args([
            "--max-strokes",
            "10",
            "--max-points-per-stroke",
            "20",
            "--max-points",
            "30",
            "--max-drawing-s",
            "60",
            "--max-samples",
            "1000",
            "--insecure-no-token",
        ])
        .unwrap();
        let want = PlanLimits {
            max_strokes: 10,
            max_points_per_stroke: 20,
            max_points: 30,
            max_duration_s: 60.0,
            max_samples: 1000,
        };
        assert_eq!(cfg.limits, want);
        assert!(cfg.insecure_no_token);
        let e = serve_config_from_args(["--max-points", "0"]).unwrap_err();
        assert_eq!(e, "--max-points must be a positive number");
        assert!(serve_config_from_args(["--max-drawing-s", "0"]).is_err());
    }

    #[test]
    fn range_errors_name_the_flag() {
        let e = serve_config_from_args(["--limit-scale", "1.5"]).unwrap_err();
        assert!(e.starts_with("--limit-scale must be in (0, 1]"), "{e}");
        let e = serve_config_from_args(["--tool-speed-mm-s", "400"]).unwrap_err();
        assert!(e.starts_with("--tool-speed-mm-s 400 exceeds"), "{e}");
    }
}
