//! The `[motorcortex]` section of the agent's TOML configuration: where the controller is, how
//! its certificate is pinned, where the credentials come from, and the parameter paths of this
//! installation (ARM-95 defaults).

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

/// Environment variable read for the password when the config names neither a variable nor a
/// file.
pub const DEFAULT_PASSWORD_ENV: &str = "MCX_PASSWORD";

/// Why a configuration cannot be used; every message names the setting.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("reading {path}: {reason}")]
    Read { path: String, reason: String },
    #[error("{path}: {reason}")]
    Parse { path: String, reason: String },
    #[error("{path} has no [motorcortex] section")]
    NoSection { path: String },
    #[error("motorcortex.{setting}: {problem}")]
    Invalid { setting: &'static str, problem: String },
    #[error("motorcortex credentials: {0}")]
    Credentials(String),
}

fn invalid(setting: &'static str, problem: impl Into<String>) -> ConfigError {
    ConfigError::Invalid { setting, problem: problem.into() }
}

/// Parameter paths the driver reads and writes. Installations name their own; the defaults are
/// the ARM-95's public ones, except `setpoint`, which no public source names.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct McPaths {
    /// Events in (`GOTO_ENGAGED` 2, `ACKNOWLEDGE_ERROR` 255, …).
    pub state_command: String,
    /// The robot_control state out (`ENGAGED` 4, `ESTOP_OFF` 7, …).
    pub state: String,
    /// Six actual joint angles (rad).
    pub joints_actual: String,
    /// Six joint position set-points (rad), written once per streamed cycle.
    pub setpoint: String,
    /// The controller's own flange pose, shown next to ours by `probe`.
    pub tool_pose_actual: String,
}

impl Default for McPaths {
    fn default() -> Self {
        McPaths {
            state_command: "root/Logic/stateCommand".into(),
            state: "root/Logic/state".into(),
            joints_actual: "root/ManipulatorControl/jointPositionsActual".into(),
            setpoint: "root/ManipulatorControl/hostInJointPosition".into(),
            tool_pose_actual: "root/ManipulatorControl/manipulatorToolPoseActual".into(),
        }
    }
}

impl McPaths {
    /// Every path with its setting name, in a stable order.
    pub fn all(&self) -> [(&'static str, &str); 5] {
        [
            ("state_command", &self.state_command),
            ("state", &self.state),
            ("joints_actual", &self.joints_actual),
            ("setpoint", &self.setpoint),
            ("tool_pose_actual", &self.tool_pose_actual),
        ]
    }
}

/// The section as written in the file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSection {
    url: String,
    cert_sha256: Option<String>,
    ca_file: Option<PathBuf>,
    login: Option<String>,
    login_env: Option<String>,
    password_env: Option<String>,
    password_file: Option<PathBuf>,
    #[serde(default = "d_base_hz")]
    controller_base_hz: f64,
    #[serde(default = "d_watchdog_ms")]
    watchdog_ms: u64,
    #[serde(default = "d_lookahead")]
    lookahead: usize,
    #[serde(default = "d_start_tolerance")]
    start_tolerance_rad: f64,
    #[serde(default)]
    move_to_start: bool,
    #[serde(default = "d_move_scale")]
    move_to_start_speed_scale: f64,
    #[serde(default = "d_connect_ms")]
    connect_timeout_ms: u64,
    #[serde(default = "d_request_ms")]
    request_timeout_ms: u64,
    #[serde(default = "d_engage_ms")]
    engage_timeout_ms: u64,
    #[serde(default)]
    paths: McPaths,
}

fn d_base_hz() -> f64 {
    1000.0
}
fn d_watchdog_ms() -> u64 {
    100
}
fn d_lookahead() -> usize {
    2
}
fn d_start_tolerance() -> f64 {
    0.01
}
fn d_move_scale() -> f64 {
    0.1
}
fn d_connect_ms() -> u64 {
    5000
}
fn d_request_ms() -> u64 {
    2000
}
fn d_engage_ms() -> u64 {
    10_000
}

/// How the controller's TLS certificate is pinned.
#[derive(Debug, Clone, PartialEq)]
pub enum CertPin {
    /// SHA-256 of the controller certificate's DER (hex, `:` separators allowed).
    Sha256(String),
    /// A PEM file holding the certificate itself or a CA it chains to.
    CaFile(PathBuf),
}

/// Where the login and password are read from at connect time (never stored in the config).
#[derive(Clone, PartialEq)]
pub struct CredentialSource {
    pub login: Option<String>,
    pub login_env: Option<String>,
    pub password_env: Option<String>,
    pub password_file: Option<PathBuf>,
}

impl std::fmt::Debug for CredentialSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CredentialSource")
            .field("login", &self.login)
            .field("login_env", &self.login_env)
            .field("password_env", &self.password_env)
            .field("password_file", &self.password_file)
            .finish()
    }
}

/// A login and password, redacted in `Debug`.
#[derive(Clone)]
pub struct Credentials {
    pub login: String,
    pub password: String,
}

impl std::fmt::Debug for Credentials {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Credentials")
            .field("login", &self.login)
            .field("password", &"<redacted>")
            .finish()
    }
}

/// Bound on a password file: a secret, not a document.
const MAX_PASSWORD_FILE: u64 = 4096;

impl CredentialSource {
    /// Reads the credentials: login from the config or `login_env`; password from
    /// `password_file` (first line) or `password_env` (default `MCX_PASSWORD`).
    pub fn resolve(&self) -> Result<Credentials, ConfigError> {
        let env = |name: &str| std::env::var(name).ok().filter(|v| !v.is_empty());
        let login = match (&self.login, &self.login_env) {
            (Some(l), _) => l.clone(),
            (None, Some(var)) => env(var).ok_or_else(|| {
                ConfigError::Credentials(format!("login_env {var} is not set or empty"))
            })?,
            (None, None) => String::new(),
        };
        let password = if let Some(path) = &self.password_file {
            let meta = std::fs::metadata(path).map_err(|e| {
                ConfigError::Credentials(format!("password_file {}: {e}", path.display()))
            })?;
            if meta.len() > MAX_PASSWORD_FILE {
                return Err(ConfigError::Credentials(format!(
                    "password_file {} is {} bytes; a password file holds one line",
                    path.display(),
                    meta.len()
                )));
            }
            let text = std::fs::read_to_string(path).map_err(|e| {
                ConfigError::Credentials(format!("password_file {}: {e}", path.display()))
            })?;
            text.lines().next().unwrap_or("").trim_end_matches('\r').to_string()
        } else {
            let var = self.password_env.as_deref().unwrap_or(DEFAULT_PASSWORD_ENV);
            env(var).ok_or_else(|| {
                ConfigError::Credentials(format!(
                    "password_env {var} is not set or empty (or name a password_file)"
                ))
            })?
        };
        Ok(Credentials { login, password })
    }
}

/// The validated `[motorcortex]` section.
#[derive(Debug, Clone, PartialEq)]
pub struct McConfig {
    /// `wss://host:REQ:SUB`, `tls+tcp://…`, or plain `ws://` / `tcp://` on a trusted link.
    pub url: String,
    /// Required for `wss://` and `tls+tcp://`.
    pub pin: Option<CertPin>,
    pub credentials: CredentialSource,
    /// The controller's own cycle rate; set-points stream at `controller_base_hz / divider` with
    /// the divider derived from the trajectory's rate.
    pub controller_base_hz: f64,
    /// No fresh joint frame for this long while engaged: `controller_lost`.
    pub watchdog: Duration,
    /// Set-points queued ahead of the controller (1–8); an abort takes effect after them.
    pub lookahead: usize,
    /// The largest per-joint gap between the actual joints and a drawing's first pose that
    /// counts as "already there".
    pub start_tolerance_rad: f64,
    /// Move to a drawing's start pose when the arm is elsewhere (otherwise refuse the job).
    pub move_to_start: bool,
    /// Share of the joint limits that move uses.
    pub move_to_start_speed_scale: f64,
    pub connect_timeout: Duration,
    pub request_timeout: Duration,
    pub engage_timeout: Duration,
    pub paths: McPaths,
}

impl McConfig {
    /// A config for `url` with every default (tests, tools).
    pub fn new(url: impl Into<String>) -> Self {
        McConfig {
            url: url.into(),
            pin: None,
            credentials: CredentialSource {
                login: None,
                login_env: None,
                password_env: None,
                password_file: None,
            },
            controller_base_hz: d_base_hz(),
            watchdog: Duration::from_millis(d_watchdog_ms()),
            lookahead: d_lookahead(),
            start_tolerance_rad: d_start_tolerance(),
            move_to_start: false,
            move_to_start_speed_scale: d_move_scale(),
            connect_timeout: Duration::from_millis(d_connect_ms()),
            request_timeout: Duration::from_millis(d_request_ms()),
            engage_timeout: Duration::from_millis(d_engage_ms()),
            paths: McPaths::default(),
        }
    }

    /// Reads the `[motorcortex]` section of a TOML file (other sections are ignored).
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let shown = path.display().to_string();
        let meta = std::fs::metadata(path)
            .map_err(|e| ConfigError::Read { path: shown.clone(), reason: e.to_string() })?;
        if meta.len() > 1 << 20 {
            return Err(ConfigError::Read {
                path: shown,
                reason: format!("{} bytes is too large for a configuration file", meta.len()),
            });
        }
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError::Read { path: shown.clone(), reason: e.to_string() })?;
        Self::from_toml(&text, &shown)
    }

    /// Parses and checks the section; `origin` names the file in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        #[derive(Deserialize)]
        struct Loose {
            motorcortex: Option<toml::Value>,
        }
        // Other sections belong to other parts of the agent; only ours is strict.
        let loose: Loose = toml::from_str(text)
            .map_err(|e| ConfigError::Parse { path: origin.into(), reason: e.to_string() })?;
        let Some(section) = loose.motorcortex else {
            return Err(ConfigError::NoSection { path: origin.into() });
        };
        let raw: RawSection = section.try_into().map_err(|e: toml::de::Error| {
            ConfigError::Parse { path: origin.into(), reason: format!("[motorcortex]: {e}") }
        })?;
        Self::from_raw(raw)
    }

    fn from_raw(r: RawSection) -> Result<Self, ConfigError> {
        let url = r.url.trim().to_string();
        motorcortex::Endpoints::parse(&url).map_err(|e| invalid("url", e.to_string()))?;
        let tls = url.starts_with("wss://") || url.starts_with("tls+tcp://");
        let pin = match (r.cert_sha256, r.ca_file) {
            (Some(_), Some(_)) => {
                return Err(invalid("cert_sha256", "give either cert_sha256 or ca_file, not both"));
            }
            (Some(h), None) => {
                motorcortex::TlsPin::from_fingerprint_hex(&h)
                    .map_err(|e| invalid("cert_sha256", e.to_string()))?;
                Some(CertPin::Sha256(h))
            }
            (None, Some(p)) => Some(CertPin::CaFile(p)),
            (None, None) => None,
        };
        if tls && pin.is_none() {
            return Err(invalid(
                "url",
                "a TLS controller needs cert_sha256 or ca_file: its certificate is pinned",
            ));
        }
        if !tls && pin.is_some() {
            return Err(invalid("url", "a certificate pin needs a wss:// or tls+tcp:// url"));
        }
        let finite_pos = |v: f64| v.is_finite() && v > 0.0;
        if !finite_pos(r.controller_base_hz) || r.controller_base_hz > 100_000.0 {
            return Err(invalid(
                "controller_base_hz",
                format!("{} is not in (0, 100000]", r.controller_base_hz),
            ));
        }
        if !(5..=5000).contains(&r.watchdog_ms) {
            return Err(invalid("watchdog_ms", format!("{} is not in [5, 5000]", r.watchdog_ms)));
        }
        if !(1..=8).contains(&r.lookahead) {
            return Err(invalid("lookahead", format!("{} is not in [1, 8]", r.lookahead)));
        }
        if !finite_pos(r.start_tolerance_rad) || r.start_tolerance_rad > 0.2 {
            return Err(invalid(
                "start_tolerance_rad",
                format!("{} is not in (0, 0.2]", r.start_tolerance_rad),
            ));
        }
        if !finite_pos(r.move_to_start_speed_scale) || r.move_to_start_speed_scale > 1.0 {
            return Err(invalid(
                "move_to_start_speed_scale",
                format!("{} is not in (0, 1]", r.move_to_start_speed_scale),
            ));
        }
        for (setting, ms) in [
            ("connect_timeout_ms", r.connect_timeout_ms),
            ("request_timeout_ms", r.request_timeout_ms),
            ("engage_timeout_ms", r.engage_timeout_ms),
        ] {
            if !(10..=120_000).contains(&ms) {
                return Err(invalid(setting, format!("{ms} is not in [10, 120000]")));
            }
        }
        for (name, p) in r.paths.all() {
            if p.is_empty() || p.len() > 1024 {
                return Err(ConfigError::Invalid {
                    setting: "paths",
                    problem: format!("{name} must be a path of 1 to 1024 bytes"),
                });
            }
        }
        Ok(McConfig {
            url,
            pin,
            credentials: CredentialSource {
                login: r.login,
                login_env: r.login_env,
                password_env: r.password_env,
                password_file: r.password_file,
            },
            controller_base_hz: r.controller_base_hz,
            watchdog: Duration::from_millis(r.watchdog_ms),
            lookahead: r.lookahead,
            start_tolerance_rad: r.start_tolerance_rad,
            move_to_start: r.move_to_start,
            move_to_start_speed_scale: r.move_to_start_speed_scale,
            connect_timeout: Duration::from_millis(r.connect_timeout_ms),
            request_timeout: Duration::from_millis(r.request_timeout_ms),
            engage_timeout: Duration::from_millis(r.engage_timeout_ms),
            paths: r.paths,
        })
    }

    /// The client's connection options with the credentials read now.
    pub fn connect_options(&self) -> Result<motorcortex::ConnectOptions, ConfigError> {
        let creds = self.credentials.resolve()?;
        let mut opts = motorcortex::ConnectOptions::new(self.url.clone())
            .credentials(creds.login, creds.password)
            .connect_timeout(self.connect_timeout)
            .request_timeout(self.request_timeout);
        match &self.pin {
            Some(CertPin::Sha256(h)) => {
                opts = opts.tls(
                    motorcortex::TlsPin::from_fingerprint_hex(h)
                        .map_err(|e| invalid("cert_sha256", e.to_string()))?,
                );
            }
            Some(CertPin::CaFile(p)) => {
                opts = opts.tls(
                    motorcortex::TlsPin::from_pem_file(p)
                        .map_err(|e| invalid("ca_file", e.to_string()))?,
                );
            }
            None => {}
        }
        Ok(opts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_minimal_section_gets_the_arm95_defaults() {
        let c =
            McConfig::from_toml("[motorcortex]\nurl = \"ws://10.0.0.2:5558:5557\"\n", "t").unwrap();
        assert_eq!(c.paths, McPaths::default());
        assert_eq!(c.watchdog, Duration::from_millis(100));
        assert!(!c.move_to_start);
        assert_eq!(c.pin, None);
    }

    #[test]
    fn tls_needs_a_pin_and_bad_settings_name_themselves() {
        let e = McConfig::from_toml("[motorcortex]\nurl = \"wss://h:1:2\"\n", "t").unwrap_err();
        assert!(e.to_string().contains("motorcortex.url"), "{e}");
        let text = format!(
            "[motorcortex]\nurl = \"wss://h:1:2\"\ncert_sha256 = \"{}\"\n\
             [motorcortex.paths]\nsetpoint = \"root/X/in\"\n",
            "ab".repeat(32)
        );
        let ok = McConfig::from_toml(&text, "t").unwrap();
        assert_eq!(ok.paths.setpoint, "root/X/in");
        assert_eq!(ok.paths.state, "root/Logic/state");
        let e = McConfig::from_toml("[motorcortex]\nurl = \"tcp://h:1:2\"\nlookahead = 0\n", "t")
            .unwrap_err();
        assert!(e.to_string().starts_with("motorcortex.lookahead"), "{e}");
        let e = McConfig::from_toml("[motorcortex]\nurl = \"tcp://h:1:2\"\npasword = \"x\"\n", "t")
            .unwrap_err();
        assert!(e.to_string().contains("pasword"), "unknown keys are refused: {e}");
        let e = McConfig::from_toml("[other]\nx = 1\n", "f.toml").unwrap_err();
        assert_eq!(e, ConfigError::NoSection { path: "f.toml".into() });
    }

    #[test]
    fn the_password_comes_from_a_file_or_the_environment_and_is_never_shown() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("pw");
        std::fs::write(&f, "s3cret\nignored\n").unwrap();
        let src = CredentialSource {
            login: Some("op".into()),
            login_env: None,
            password_env: None,
            password_file: Some(f),
        };
        let c = src.resolve().unwrap();
        assert_eq!((c.login.as_str(), c.password.as_str()), ("op", "s3cret"));
        assert!(!format!("{c:?}").contains("s3cret"));
        let missing = CredentialSource {
            password_env: Some("GEMINIPAINTER_TEST_UNSET_PASSWORD_VAR".into()),
            password_file: None,
            ..src
        };
        let e = missing.resolve().unwrap_err();
        assert!(e.to_string().contains("GEMINIPAINTER_TEST_UNSET_PASSWORD_VAR"), "{e}");
    }
}
