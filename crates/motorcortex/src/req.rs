//! The req0 side of the request channel: concurrent requests matched to replies by the SP
//! request id, each bounded by a deadline.

use crate::codec;
use crate::error::{Error, Result};
use crate::hash::TypeHash;
use crate::transport::{MsgReader, MsgWriter};
use bytes::{BufMut, Bytes, BytesMut};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;

type Pending = Arc<Mutex<HashMap<u32, oneshot::Sender<Bytes>>>>;

/// A live request channel. Dropping it closes the connection.
pub struct ReqChannel {
    out: mpsc::Sender<Bytes>,
    pending: Pending,
    next_id: AtomicU32,
    closed: Arc<Mutex<Option<String>>>,
    tasks: [JoinHandle<()>; 2],
}

impl std::fmt::Debug for ReqChannel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReqChannel").field("closed", &self.closed_reason()).finish()
    }
}

impl ReqChannel {
    pub fn start(mut reader: MsgReader, mut writer: MsgWriter) -> Self {
        let pending: Pending = Arc::default();
        let closed: Arc<Mutex<Option<String>>> = Arc::default();
        let (out, mut rx) = mpsc::channel::<Bytes>(64);
        let mark = |closed: &Arc<Mutex<Option<String>>>, pending: &Pending, why: String| {
            let mut c = closed.lock().expect("closed lock");
            if c.is_none() {
                tracing::debug!(reason = %why, "motorcortex request channel closed");
                *c = Some(why);
            }
            drop(c);
            // Dropping the senders wakes every waiting caller with a disconnect.
            pending.lock().expect("pending lock").clear();
        };
        let (c2, p2) = (closed.clone(), pending.clone());
        let write_task = tokio::spawn(async move {
            while let Some(msg) = rx.recv().await {
                if let Err(e) = writer.send(&msg).await {
                    mark(&c2, &p2, format!("send failed: {e}"));
                    return;
                }
            }
            writer.shutdown().await;
        });
        let (c3, p3) = (closed.clone(), pending.clone());
        let read_task = tokio::spawn(async move {
            loop {
                match reader.recv().await {
                    Ok(Some(msg)) => {
                        if msg.len() < 4 {
                            tracing::warn!(len = msg.len(), "reply without SP header dropped");
                            continue;
                        }
                        let id = u32::from_be_bytes([msg[0], msg[1], msg[2], msg[3]]);
                        let waiter = p3.lock().expect("pending lock").remove(&id);
                        match waiter {
                            Some(tx) => {
                                let _ = tx.send(msg.slice(4..));
                            }
                            None => tracing::debug!(id, "reply for an abandoned request dropped"),
                        }
                    }
                    Ok(None) => {
                        mark(&c3, &p3, "closed by the controller".into());
                        return;
                    }
                    Err(e) => {
                        mark(&c3, &p3, format!("receive failed: {e}"));
                        return;
                    }
                }
            }
        });
        Self {
            out,
            pending,
            next_id: AtomicU32::new(rand::random::<u32>()),
            closed,
            tasks: [write_task, read_task],
        }
    }

    pub fn closed_reason(&self) -> Option<String> {
        self.closed.lock().expect("closed lock").clone()
    }

    pub fn is_closed(&self) -> bool {
        self.closed_reason().is_some()
    }

    /// Sends one framed request and waits at most `timeout` for its reply body.
    pub async fn call_raw(
        &self,
        what: &'static str,
        msg: &[u8],
        timeout: Duration,
    ) -> Result<Bytes> {
        if let Some(why) = self.closed_reason() {
            return Err(Error::Disconnected(why));
        }
        let id = self.next_id.fetch_add(1, Ordering::Relaxed) | 0x8000_0000;
        let (tx, rx) = oneshot::channel();
        self.pending.lock().expect("pending lock").insert(id, tx);
        let mut framed = BytesMut::with_capacity(4 + msg.len());
        framed.put_u32(id);
        framed.put_slice(msg);
        let work = async {
            self.out
                .send(framed.freeze())
                .await
                .map_err(|_| Error::Disconnected("writer stopped".into()))?;
            rx.await.map_err(|_| {
                Error::Disconnected(
                    self.closed_reason().unwrap_or_else(|| "request abandoned".into()),
                )
            })
        };
        let result = tokio::time::timeout(timeout, work).await;
        self.pending.lock().expect("pending lock").remove(&id);
        match result {
            Ok(r) => r,
            Err(_) => Err(Error::Timeout { what, after: timeout }),
        }
    }

    /// Typed request/reply.
    pub async fn call<Q, R>(&self, req: &Q, timeout: Duration) -> Result<R>
    where
        Q: prost::Message + TypeHash,
        R: prost::Message + TypeHash + Default,
    {
        let body = self.call_raw(Q::TYPE_NAME, &codec::encode(req), timeout).await?;
        let (hash, _) = codec::split(&body)?;
        // Controllers answer a request they refuse (not logged in, no permission) with a bare
        // StatusMsg instead of the usual reply type.
        if hash != R::TYPE_HASH && hash == crate::pb::StatusMsg::TYPE_HASH {
            let st: crate::pb::StatusMsg = codec::decode(&body)?;
            return Err(Error::Status {
                op: Q::TYPE_NAME,
                path: String::new(),
                status: crate::error::status_from(st.status),
            });
        }
        codec::decode::<R>(&body)
    }
}

impl Drop for ReqChannel {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}
