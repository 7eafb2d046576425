//! Use cases on robots: register one (over the API or from `--robot` flags).

use std::sync::Arc;
use std::time::Duration;

use tokio::sync::Notify;

use crate::config::RobotSpec;
use crate::fleet::{Agent, AgentClient, AgentError, Fleet};
use crate::store::{Store, StoreError};

/// Why a robot could not be registered.
#[derive(Debug, thiserror::Error)]
pub enum RegisterError {
    #[error(transparent)]
    Agent(#[from] AgentError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("robot {address}: {source}")]
    Flagged { address: String, source: Box<RegisterError> },
    /// The address is outside the robot networks (or does not resolve): the details are for
    /// the log, not for the caller.
    #[error("robot address not allowed: {0}")]
    NotAllowed(String),
    /// Another robot already has this id.
    #[error("the robot id {0} is taken")]
    IdTaken(String),
}

/// The robot use cases over their dependencies; cheap to clone.
#[derive(Debug, Clone)]
pub struct Robots {
    pub store: Store,
    pub fleet: Fleet,
    pub rpc_timeout: Duration,
    /// Woken when a robot becomes usable, so the dispatcher looks at once.
    pub wake_dispatch: Arc<Notify>,
}

fn slug(address: &str) -> String {
    let rest = address.split_once("://").map(|(_, r)| r).unwrap_or(address);
    let s: String = rest.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '-' }).collect();
    format!("robot-{}", s.trim_matches('-'))
}

impl Robots {
    /// Registers the robots of the database (added over the API) and of `--robot` flags.
    pub async fn register_configured(&self, flagged: &[RobotSpec]) -> Result<(), RegisterError> {
        let addresses: Vec<&str> = flagged.iter().map(|r| r.address.as_str()).collect();
        // Instances sharing a database share the fleet: another instance's `--robot` flags
        // are robots of this one too, and not this run's to forget.
        let shared = self.store.is_shared();
        for row in self.store.robots().await? {
            if row.source == "flag" && !shared && !addresses.contains(&row.address.as_str()) {
                // A flag robot of an earlier run that this run was not given.
                self.store.delete_robot(&row.id).await?;
                continue;
            }
            if row.source == "api" || shared {
                self.fleet.add(&row.id, &row.address, row.token.as_deref(), &row.source).map_err(
                    |e| RegisterError::Flagged {
                        address: row.address.clone(),
                        source: Box::new(e.into()),
                    },
                )?;
            }
        }
        let registered = futures::future::join_all(
            flagged
                .iter()
                .map(|spec| self.register(None, &spec.address, spec.token.as_deref(), "flag")),
        )
        .await;
        for (spec, r) in flagged.iter().zip(registered) {
            r.map_err(|e| RegisterError::Flagged {
                address: spec.address.clone(),
                source: Box::new(e),
            })?;
        }
        crate::fleet::check_all(&self.fleet).await;
        Ok(())
    }

    /// Adds (or updates) the robot at `address` in the store and the fleet; returns its id: the
    /// given one, the one it already had, the agent's own robot id when free, or one made from
    /// the address.
    /// Every address `address` resolves to must lie in the allowed networks: a registration
    /// must not make the service probe the venue's network (or anything else) for a caller.
    pub async fn check_allowed(&self, address: &str) -> Result<(), RegisterError> {
        self.fleet
            .dialer("api")
            .addresses(address)
            .await
            .map(|_| ())
            .map_err(|e| RegisterError::NotAllowed(e.to_string()))
    }

    pub async fn register(
        &self,
        id: Option<&str>,
        address: &str,
        token: Option<&str>,
        source: &str,
    ) -> Result<String, RegisterError> {
        if source == "api" {
            self.check_allowed(address).await?;
        }
        let known =
            self.store.robots().await?.into_iter().find(|r| r.address == address).map(|r| r.id);
        let chosen = match (known, id) {
            (Some(k), _) => k,
            (None, Some(i)) => i.to_string(),
            (None, None) => {
                let probe = AgentClient::with_dialer(
                    address,
                    token,
                    self.rpc_timeout,
                    self.fleet.dialer(source),
                )?;
                let taken = self.store.robots().await?;
                match probe.info().await {
                    Ok(info)
                        if crate::model::valid_robot_id(&info.robot_id)
                            && !taken.iter().any(|r| r.id == info.robot_id) =>
                    {
                        info.robot_id
                    }
                    _ => slug(address),
                }
            }
        };
        let row = match self.store.upsert_robot(&chosen, address, token, source).await {
            Err(StoreError::Conflict) => return Err(RegisterError::IdTaken(chosen)),
            r => r?,
        };
        self.fleet.add(&row.id, &row.address, row.token.as_deref(), source)?;
        // First look right away, so a new robot is usable without waiting for the health loop.
        if let Some(c) = self.fleet.client(&row.id) {
            match c.info().await {
                Ok(info) => {
                    self.fleet.record_ok(&row.id, &info);
                    self.wake_dispatch.notify_one();
                }
                Err(e) => {
                    self.fleet.record_failure(&row.id, &e.to_string());
                }
            }
        }
        tracing::info!(robot = %row.id, address, source, "robot registered");
        Ok(row.id)
    }
}
