//! The data channel and group subscriptions.

use crate::error::{Error, Result};
use crate::frame::{self, Frame};
use crate::pb::GroupParameterInfo;
use crate::transport::{MsgReader, MsgWriter};
use bytes::Bytes;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Weak};
use std::time::Duration;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

type Routes = Arc<Mutex<HashMap<u32, (mpsc::Sender<Bytes>, Arc<AtomicU64>)>>>;

/// The sub0 data stream: frames routed to subscriptions by group id.
pub(crate) struct DataChannel {
    routes: Routes,
    writer: tokio::sync::Mutex<MsgWriter>,
    closed: Arc<Mutex<Option<String>>>,
    task: JoinHandle<()>,
}

impl DataChannel {
    pub(crate) fn start(mut reader: MsgReader, writer: MsgWriter) -> Self {
        let routes: Routes = Arc::default();
        let closed: Arc<Mutex<Option<String>>> = Arc::default();
        let (r2, c2) = (routes.clone(), closed.clone());
        let task = tokio::spawn(async move {
            let why = loop {
                match reader.recv().await {
                    Ok(Some(raw)) => {
                        let Some(id) = frame::group_id(&raw) else { continue };
                        let routes = r2.lock().expect("routes lock");
                        if let Some((tx, dropped)) = routes.get(&id) {
                            // Never block the stream on a slow consumer: count and drop.
                            if tx.try_send(raw).is_err() {
                                dropped.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    }
                    Ok(None) => break "data stream closed by the controller".to_string(),
                    Err(e) => break format!("data stream failed: {e}"),
                }
            };
            tracing::debug!(reason = %why, "motorcortex data channel closed");
            *c2.lock().expect("closed lock") = Some(why);
            r2.lock().expect("routes lock").clear();
        });
        Self { routes, writer: tokio::sync::Mutex::new(writer), closed, task }
    }

    /// Sends the routing hello that binds this stream to the request connection's groups.
    pub(crate) async fn send_hello(&self, cookie: &str) -> Result<()> {
        let mut msg = b"MCXH\x01".to_vec();
        msg.extend_from_slice(cookie.as_bytes());
        self.writer.lock().await.send(&msg).await
    }

    pub(crate) fn route(
        &self,
        group: u32,
        queue: usize,
    ) -> Result<(mpsc::Receiver<Bytes>, Arc<AtomicU64>)> {
        if let Some(why) = self.closed.lock().expect("closed lock").clone() {
            return Err(Error::Disconnected(why));
        }
        let (tx, rx) = mpsc::channel(queue.max(1));
        let dropped = Arc::new(AtomicU64::new(0));
        self.routes.lock().expect("routes lock").insert(group, (tx, dropped.clone()));
        Ok((rx, dropped))
    }

    pub(crate) fn unroute(&self, group: u32) {
        self.routes.lock().expect("routes lock").remove(&group);
    }

    pub(crate) fn closed_reason(&self) -> Option<String> {
        self.closed.lock().expect("closed lock").clone()
    }
}

impl Drop for DataChannel {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// A group the controller publishes; frames arrive in order, oldest first.
pub struct Subscription {
    pub(crate) alias: String,
    pub(crate) group_id: u32,
    pub(crate) paths: Vec<String>,
    pub(crate) layout: Vec<GroupParameterInfo>,
    pub(crate) rx: mpsc::Receiver<Bytes>,
    pub(crate) dropped: Arc<AtomicU64>,
    pub(crate) client: Weak<crate::client::Inner>,
}

impl std::fmt::Debug for Subscription {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Subscription")
            .field("alias", &self.alias)
            .field("group_id", &self.group_id)
            .field("paths", &self.paths)
            .finish()
    }
}

impl Subscription {
    pub fn alias(&self) -> &str {
        &self.alias
    }
    pub fn group_id(&self) -> u32 {
        self.group_id
    }
    pub fn paths(&self) -> &[String] {
        &self.paths
    }
    pub fn layout(&self) -> &[GroupParameterInfo] {
        &self.layout
    }
    /// Frames dropped because this subscription's queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// The next frame; `Disconnected` once the data stream is gone.
    pub async fn next(&mut self) -> Result<Frame> {
        match self.rx.recv().await {
            Some(raw) => frame::decode(&raw, &self.layout),
            None => Err(Error::Disconnected(self.end_reason())),
        }
    }

    /// The next frame within `timeout`, else `Timeout` (a stalled publisher).
    pub async fn next_within(&mut self, timeout: Duration) -> Result<Frame> {
        match tokio::time::timeout(timeout, self.next()).await {
            Ok(r) => r,
            Err(_) => Err(Error::Timeout { what: "group frame", after: timeout }),
        }
    }

    /// Skips queued frames and returns the newest one already received, if any.
    pub fn latest(&mut self) -> Option<Result<Frame>> {
        let mut last = None;
        while let Ok(raw) = self.rx.try_recv() {
            last = Some(raw);
        }
        last.map(|raw| frame::decode(&raw, &self.layout))
    }

    fn end_reason(&self) -> String {
        self.client
            .upgrade()
            .and_then(|c| c.data_closed_reason())
            .unwrap_or_else(|| "subscription ended".into())
    }

    /// Removes the group on the controller.
    pub async fn close(mut self) -> Result<()> {
        self.rx.close();
        match self.client.upgrade() {
            Some(c) => c.remove_group(&self.alias, self.group_id).await,
            None => Ok(()),
        }
    }
}
