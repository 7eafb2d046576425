//! A throwaway PostgreSQL server for tests: `initdb` and `postgres` from Debian's packages in a
//! temporary directory, on a free port of 127.0.0.1, with one database per test.
//!
//! CI runs as root and PostgreSQL refuses to run as root, so the server runs as an
//! unprivileged user (`nobody`, or `PG_HARNESS_USER`) through `setpriv`, with the data
//! directory owned by that user. `setpriv --pdeathsig KILL` ties the server's life to this
//! process: the server is spawned from one thread that never ends, so it dies with the test
//! process even when no destructor runs (a panic that aborts, a static shared server, kill -9
//! of the test). An owned [`PgServer`] stops its server and deletes its directory on drop.
//! A server that cannot start is an error naming what is missing, never a skipped test.

use std::io::Read;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock, mpsc};
use std::time::{Duration, Instant};

use sqlx::Connection;

/// Why a server could not be had.
#[derive(Debug, thiserror::Error)]
pub enum HarnessError {
    #[error(
        "no PostgreSQL server binaries (initdb, postgres) found in {searched}: install Debian's \
         `postgresql` package (deploy/install-deps.sh does) or set PG_BIN to their directory"
    )]
    NotInstalled { searched: String },
    #[error("{what}: {source}")]
    Io { what: String, source: std::io::Error },
    #[error("{what} failed ({status}):\n{output}")]
    Failed { what: String, status: String, output: String },
    #[error("the PostgreSQL server did not accept connections within {0:?}; its log:\n{1}")]
    NotReady(Duration, String),
    #[error("database error: {0}")]
    Db(#[from] sqlx::Error),
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> HarnessError {
    let what = what.into();
    move |source| HarnessError::Io { what, source }
}

/// How the server runs.
#[derive(Debug, Clone)]
pub struct PgConfig {
    /// fsync and synchronous commit: off for tests (a crash of a test server loses nothing
    /// anyone keeps), on for measurements that should mean what production means.
    pub durable: bool,
    pub max_connections: u32,
}

impl Default for PgConfig {
    fn default() -> Self {
        PgConfig { durable: false, max_connections: 300 }
    }
}

/// A running server; stopped (and its directory removed) on drop.
#[derive(Debug)]
pub struct PgServer {
    port: u16,
    child: Mutex<Option<Child>>,
    log: PathBuf,
    // Last: removed after the server stopped.
    dir: tempfile::TempDir,
}

/// The directory of `initdb`/`postgres`: `PG_BIN`, else the newest
/// `/usr/lib/postgresql/<major>/bin`, else whatever `PATH` has.
pub fn bin_dir() -> Result<PathBuf, HarnessError> {
    if let Some(dir) = std::env::var_os("PG_BIN") {
        let dir = PathBuf::from(dir);
        if dir.join("postgres").exists() {
            return Ok(dir);
        }
        return Err(HarnessError::NotInstalled { searched: dir.display().to_string() });
    }
    let mut majors: Vec<(u32, PathBuf)> = std::fs::read_dir("/usr/lib/postgresql")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let major = e.file_name().to_str()?.parse::<u32>().ok()?;
            let bin = e.path().join("bin");
            (bin.join("initdb").exists() && bin.join("postgres").exists()).then_some((major, bin))
        })
        .collect();
    majors.sort();
    if let Some((_, bin)) = majors.pop() {
        return Ok(bin);
    }
    for dir in std::env::split_paths(&std::env::var_os("PATH").unwrap_or_default()) {
        if dir.join("initdb").exists() && dir.join("postgres").exists() {
            return Ok(dir);
        }
    }
    Err(HarnessError::NotInstalled {
        searched: "PG_BIN, /usr/lib/postgresql/*/bin and PATH".into(),
    })
}

fn is_root() -> bool {
    // The effective uid without libc: /proc/self/status "Uid: real effective …".
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("Uid:"))
                .and_then(|l| l.split_whitespace().nth(2).map(|u| u == "0"))
        })
        .unwrap_or(false)
}

/// The user the server runs as when we are root: name, uid, gid.
fn server_user() -> Result<(String, u32, u32), HarnessError> {
    let name = std::env::var("PG_HARNESS_USER").unwrap_or_else(|_| "nobody".into());
    let passwd = std::fs::read_to_string("/etc/passwd").map_err(io("reading /etc/passwd"))?;
    for line in passwd.lines() {
        let f: Vec<&str> = line.split(':').collect();
        if f.len() > 3 && f[0] == name {
            let (Ok(uid), Ok(gid)) = (f[2].parse(), f[3].parse()) else { break };
            return Ok((name, uid, gid));
        }
    }
    Err(HarnessError::Failed {
        what: format!("finding the unprivileged user {name:?} to run PostgreSQL as"),
        status: "no such user".into(),
        output: "set PG_HARNESS_USER to an existing unprivileged user".into(),
    })
}

/// `program args…` wrapped so that it runs unprivileged (when root) and is killed when this
/// process exits.
fn command(program: &Path, args: &[&str]) -> Result<Command, HarnessError> {
    let mut cmd = Command::new("setpriv");
    if is_root() {
        let (_, uid, gid) = server_user()?;
        cmd.arg(format!("--reuid={uid}"))
            .arg(format!("--regid={gid}"))
            .arg("--clear-groups")
            .arg("--inh-caps=-all");
    }
    cmd.arg("--pdeathsig=KILL").arg("--").arg(program).args(args);
    // A locale the server cannot load makes initdb fail; C always exists.
    cmd.env("LC_ALL", "C").env("LANG", "C").env_remove("PGDATA");
    Ok(cmd)
}

type SpawnRequest = (Command, mpsc::Sender<std::io::Result<Child>>);

/// Spawns children from one thread that lives as long as the process: the parent-death
/// signal follows the thread that forked, and a test thread ends before the process does.
fn spawn(cmd: Command) -> std::io::Result<Child> {
    static SPAWNER: OnceLock<Mutex<mpsc::Sender<SpawnRequest>>> = OnceLock::new();
    let tx = SPAWNER.get_or_init(|| {
        let (tx, rx) = mpsc::channel::<SpawnRequest>();
        std::thread::Builder::new()
            .name("pg-harness-spawner".into())
            .spawn(move || {
                for (mut cmd, reply) in rx {
                    let _ = reply.send(cmd.spawn());
                }
                // The sender lives in a static: never reached, the thread parks for good.
                loop {
                    std::thread::park();
                }
            })
            .expect("spawning the pg-harness spawner thread");
        Mutex::new(tx)
    });
    let (reply_tx, reply_rx) = mpsc::channel();
    tx.lock()
        .unwrap_or_else(|e| e.into_inner())
        .send((cmd, reply_tx))
        .map_err(|_| std::io::Error::other("pg-harness spawner thread is gone"))?;
    reply_rx.recv().map_err(|_| std::io::Error::other("pg-harness spawner thread is gone"))?
}

fn run(what: &str, mut cmd: Command) -> Result<(), HarnessError> {
    cmd.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
    let child = spawn(cmd).map_err(io(format!("starting {what}")))?;
    let out = child.wait_with_output().map_err(io(format!("waiting for {what}")))?;
    if !out.status.success() {
        return Err(HarnessError::Failed {
            what: what.into(),
            status: out.status.to_string(),
            output: format!(
                "{}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            ),
        });
    }
    Ok(())
}

/// Removes directories of earlier test processes that died without cleaning up.
fn remove_stale_dirs() {
    let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) else { return };
    for e in entries.flatten() {
        let name = e.file_name();
        if !name.to_string_lossy().starts_with("pg-harness-") {
            continue;
        }
        let owner = std::fs::read_to_string(e.path().join("owner.pid")).ok();
        let alive = owner
            .as_deref()
            .map(str::trim)
            .is_some_and(|pid| Path::new("/proc").join(pid).exists());
        if owner.is_some() && !alive {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

fn free_port() -> Result<u16, HarnessError> {
    let l = TcpListener::bind("127.0.0.1:0").map_err(io("finding a free port"))?;
    Ok(l.local_addr().map_err(io("finding a free port"))?.port())
}

impl PgServer {
    /// A fresh server with the test settings.
    pub fn start() -> Result<PgServer, HarnessError> {
        Self::start_with(&PgConfig::default())
    }

    pub fn start_with(config: &PgConfig) -> Result<PgServer, HarnessError> {
        let bin = bin_dir()?;
        remove_stale_dirs();
        let dir = tempfile::Builder::new()
            .prefix("pg-harness-")
            .tempdir()
            .map_err(io("creating the server's temporary directory"))?;
        std::fs::write(dir.path().join("owner.pid"), std::process::id().to_string())
            .map_err(io("writing owner.pid"))?;
        let data = dir.path().join("data");
        let sock = dir.path().join("sock");
        std::fs::create_dir(&data).map_err(io("creating the data directory"))?;
        std::fs::create_dir(&sock).map_err(io("creating the socket directory"))?;
        if is_root() {
            let (_, uid, gid) = server_user()?;
            for p in [dir.path(), &data, &sock] {
                std::os::unix::fs::chown(p, Some(uid), Some(gid))
                    .map_err(io(format!("handing {} to uid {uid}", p.display())))?;
            }
        }
        let data_s = data.to_string_lossy().into_owned();
        run(
            "initdb",
            command(
                &bin.join("initdb"),
                &[
                    "-D",
                    &data_s,
                    "-U",
                    "postgres",
                    "-A",
                    "trust",
                    "-E",
                    "UTF8",
                    "--locale=C",
                    "--no-sync",
                    "--no-instructions",
                ],
            )?,
        )?;
        let log = dir.path().join("server.log");
        let mut server = PgServer { port: 0, child: Mutex::new(None), log, dir };
        // A port taken between our probe and the server's bind: try a few.
        let mut last = None;
        for _ in 0..5 {
            server.port = free_port()?;
            match server.launch(&bin, &data_s, &sock, config) {
                Ok(()) => return Ok(server),
                Err(e) => {
                    server.stop();
                    last = Some(e);
                }
            }
        }
        Err(last.unwrap_or(HarnessError::NotReady(Duration::ZERO, String::new())))
    }

    fn launch(
        &mut self,
        bin: &Path,
        data: &str,
        sock: &Path,
        config: &PgConfig,
    ) -> Result<(), HarnessError> {
        let port = self.port.to_string();
        let sock = sock.to_string_lossy().into_owned();
        let max_conn = format!("max_connections={}", config.max_connections);
        let mut args = vec![
            "-D",
            data,
            "-p",
            &port,
            "-h",
            "127.0.0.1",
            "-k",
            &sock,
            "-c",
            &max_conn,
            "-c",
            "shared_buffers=64MB",
        ];
        if !config.durable {
            args.extend(["-c", "fsync=off", "-c", "synchronous_commit=off"]);
            args.extend(["-c", "full_page_writes=off"]);
        }
        let mut cmd = command(&bin.join("postgres"), &args)?;
        let log = std::fs::File::create(&self.log).map_err(io("creating server.log"))?;
        let log2 = log.try_clone().map_err(io("server.log"))?;
        cmd.stdin(Stdio::null()).stdout(log).stderr(log2);
        let child = spawn(cmd).map_err(io("starting postgres"))?;
        *self.child.lock().unwrap_or_else(|e| e.into_inner()) = Some(child);
        let limit = Duration::from_secs(60);
        let start = Instant::now();
        let isready = bin.join("pg_isready");
        while start.elapsed() < limit {
            if let Some(status) = self.exited() {
                return Err(HarnessError::Failed {
                    what: "postgres".into(),
                    status,
                    output: self.log_text(),
                });
            }
            let ok = Command::new(&isready)
                .args(["-q", "-h", "127.0.0.1", "-p", &port, "-U", "postgres", "-d", "postgres"])
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success());
            if ok {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Err(HarnessError::NotReady(limit, self.log_text()))
    }

    fn exited(&self) -> Option<String> {
        let mut guard = self.child.lock().unwrap_or_else(|e| e.into_inner());
        let child = guard.as_mut()?;
        match child.try_wait() {
            Ok(Some(status)) => Some(status.to_string()),
            _ => None,
        }
    }

    /// The server's log so far (for a failing test's message).
    pub fn log_text(&self) -> String {
        let mut s = String::new();
        if let Ok(mut f) = std::fs::File::open(&self.log) {
            let _ = f.read_to_string(&mut s);
        }
        s
    }

    pub fn port(&self) -> u16 {
        self.port
    }

    /// The server's directory (data, socket, log); removed on drop.
    pub fn dir(&self) -> &Path {
        self.dir.path()
    }

    /// `postgres://` URL of database `db` on this server.
    pub fn url(&self, db: &str) -> String {
        format!("postgres://postgres@127.0.0.1:{}/{db}", self.port)
    }

    /// Creates a new, empty database with a unique name and returns its URL.
    pub async fn create_database(&self, prefix: &str) -> Result<String, HarnessError> {
        static N: AtomicU64 = AtomicU64::new(0);
        let clean: String = prefix
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '_' })
            .take(40)
            .collect();
        let name = format!("{clean}_{}_{}", std::process::id(), N.fetch_add(1, Ordering::Relaxed));
        let mut admin = sqlx::PgConnection::connect(&self.url("postgres")).await?;
        sqlx::query(&format!("CREATE DATABASE \"{name}\"")).execute(&mut admin).await?;
        admin.close().await?;
        Ok(self.url(&name))
    }

    /// Stops the server now (fast shutdown is not needed: the data is thrown away).
    pub fn stop(&self) {
        if let Some(mut child) = self.child.lock().unwrap_or_else(|e| e.into_inner()).take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

impl Drop for PgServer {
    fn drop(&mut self) {
        self.stop();
    }
}

/// One server for the whole test process, started on first use. It is never dropped: the
/// parent-death signal stops it when the process exits, and the next run removes its
/// directory.
pub fn shared() -> &'static PgServer {
    static SHARED: OnceLock<PgServer> = OnceLock::new();
    SHARED.get_or_init(|| match PgServer::start() {
        Ok(s) => s,
        Err(e) => panic!("the PostgreSQL tests need a local PostgreSQL server: {e}"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn starts_answers_and_stops() {
        let server = PgServer::start().unwrap();
        let url = server.create_database("harness").await.unwrap();
        let mut c = sqlx::PgConnection::connect(&url).await.unwrap();
        let one: i32 = sqlx::query_scalar("SELECT 1").fetch_one(&mut c).await.unwrap();
        assert_eq!(one, 1);
        let user: String = sqlx::query_scalar("SELECT current_setting('data_directory')")
            .fetch_one(&mut c)
            .await
            .unwrap();
        assert!(user.ends_with("/data"), "{user}");
        c.close().await.unwrap();
        let port = server.port();
        let dir = server.dir().to_path_buf();
        drop(server);
        assert!(!dir.exists(), "directory removed on drop");
        assert!(
            std::net::TcpStream::connect(("127.0.0.1", port)).is_err(),
            "server stopped on drop"
        );
    }
}
