//! The session: login, parameter tree, get/set, groups, token refresh and reconnect.

use crate::codec;
use crate::error::{Error, Result, status_from};
use crate::pb;
use crate::req::ReqChannel;
use crate::subscription::{DataChannel, Subscription};
use crate::transport::{self, SpProto, tls::TlsPin};
use crate::tree::ParameterTree;
use crate::url::Endpoints;
use crate::value::Value;
use pb::StatusCode;
use std::io::Read as _;
use std::sync::{Arc, Mutex, RwLock};
use std::time::Duration;
use tokio::task::JoinHandle;

/// How to reach and talk to a controller.
#[derive(Clone)]
pub struct ConnectOptions {
    pub url: String,
    pub login: String,
    pub password: String,
    /// Required for `tls+tcp://` and `wss://`.
    pub tls: Option<TlsPin>,
    pub connect_timeout: Duration,
    /// Deadline of every RPC.
    pub request_timeout: Duration,
    /// Deadline of the optional probes (routing cookie, compressed tree) that old engines
    /// never answer.
    pub probe_timeout: Duration,
    /// Session token refresh period; `None` disables it.
    pub token_refresh: Option<Duration>,
    pub probe_sub_cookie: bool,
    pub compressed_tree: bool,
    /// Largest message accepted from the controller.
    pub max_message_bytes: usize,
    /// Frames buffered per subscription before new ones are dropped.
    pub frame_queue: usize,
}

impl std::fmt::Debug for ConnectOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ConnectOptions")
            .field("url", &self.url)
            .field("login", &self.login)
            .field("password", &"<redacted>")
            .field("tls", &self.tls)
            .field("connect_timeout", &self.connect_timeout)
            .field("request_timeout", &self.request_timeout)
            .finish_non_exhaustive()
    }
}

impl ConnectOptions {
    pub fn new(url: impl Into<String>) -> Self {
        Self {
            url: url.into(),
            login: String::new(),
            password: String::new(),
            tls: None,
            connect_timeout: Duration::from_secs(5),
            request_timeout: Duration::from_secs(5),
            probe_timeout: Duration::from_secs(2),
            token_refresh: Some(Duration::from_secs(30)),
            probe_sub_cookie: true,
            compressed_tree: true,
            max_message_bytes: 64 << 20,
            frame_queue: 1024,
        }
    }
    pub fn credentials(mut self, login: impl Into<String>, password: impl Into<String>) -> Self {
        self.login = login.into();
        self.password = password.into();
        self
    }
    pub fn tls(mut self, pin: TlsPin) -> Self {
        self.tls = Some(pin);
        self
    }
    pub fn request_timeout(mut self, d: Duration) -> Self {
        self.request_timeout = d;
        self
    }
    pub fn connect_timeout(mut self, d: Duration) -> Self {
        self.connect_timeout = d;
        self
    }
}

/// One parameter as read from the controller.
#[derive(Debug, Clone, PartialEq)]
pub struct Parameter {
    pub path: String,
    pub value: Value,
    pub status: StatusCode,
}

struct Session {
    req: ReqChannel,
    data: DataChannel,
    routed: bool,
}

pub(crate) struct Inner {
    opts: ConnectOptions,
    endpoints: Endpoints,
    session: RwLock<Option<Arc<Session>>>,
    tree: RwLock<Arc<ParameterTree>>,
    token: Mutex<Option<String>>,
    refresher: Mutex<Option<JoinHandle<()>>>,
}

/// A logged-in session with one controller. Cheap to clone; all clones share the session.
#[derive(Clone)]
pub struct Client {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for Client {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Client").field("url", &self.inner.opts.url).finish()
    }
}

fn check(op: &'static str, path: &str, raw: i32) -> Result<()> {
    match status_from(raw) {
        StatusCode::Ok => Ok(()),
        status => Err(Error::Status { op, path: path.to_string(), status }),
    }
}

impl Client {
    /// Dials both channels, logs in, reads the parameter tree and starts the token refresh.
    pub async fn connect(opts: ConnectOptions) -> Result<Client> {
        let endpoints = Endpoints::parse(&opts.url)?;
        let inner = Arc::new(Inner {
            opts,
            endpoints,
            session: RwLock::new(None),
            tree: RwLock::new(Arc::default()),
            token: Mutex::new(None),
            refresher: Mutex::new(None),
        });
        let client = Client { inner };
        let session = client.inner.open_session(false).await?;
        *client.inner.session.write().expect("session lock") = Some(session);
        client.reload_tree().await?;
        if let Err(e) = client.refresh_token().await {
            tracing::debug!(error = %e, "controller gave no session token");
        }
        client.start_refresher();
        Ok(client)
    }

    pub fn options(&self) -> &ConnectOptions {
        &self.inner.opts
    }
    pub fn endpoints(&self) -> &Endpoints {
        &self.inner.endpoints
    }

    /// The tree read at connect (or the last reload).
    pub fn tree(&self) -> Arc<ParameterTree> {
        self.inner.tree.read().expect("tree lock").clone()
    }

    /// True while both channels are up.
    pub fn is_connected(&self) -> bool {
        self.inner
            .current()
            .is_ok_and(|s| s.req.closed_reason().is_none() && s.data.closed_reason().is_none())
    }

    /// True when the controller routed this session's groups to our data stream by cookie.
    pub fn is_routed(&self) -> bool {
        self.inner.current().is_ok_and(|s| s.routed)
    }

    /// Logs in (again) with other credentials.
    pub async fn login(&self, login: &str, password: &str) -> Result<()> {
        let s = self.inner.current()?;
        self.inner.login_on(&s.req, login, password).await
    }

    /// Re-reads the tree hash and the tree, compressed when the controller offers it.
    pub async fn reload_tree(&self) -> Result<Arc<ParameterTree>> {
        let s = self.inner.current()?;
        let tree = Arc::new(self.inner.fetch_tree(&s.req).await?);
        *self.inner.tree.write().expect("tree lock") = tree.clone();
        Ok(tree)
    }

    /// The tree hash the controller reports now (changes only when the tree's shape does).
    pub async fn tree_hash(&self) -> Result<u32> {
        let s = self.inner.current()?;
        let r: pb::ParameterTreeHashMsg = s
            .req
            .call(&pb::GetParameterTreeHashMsg { header: None }, self.inner.opts.request_timeout)
            .await?;
        check("tree hash", "", r.status)?;
        Ok(r.hash)
    }

    /// Reads one parameter.
    pub async fn get(&self, path: &str) -> Result<Parameter> {
        let s = self.inner.current()?;
        let req = pb::GetParameterMsg { header: None, path: path.to_string() };
        let r: pb::ParameterMsg = s.req.call(&req, self.inner.opts.request_timeout).await?;
        self.to_parameter(path, r)
    }

    /// Reads several parameters in one request, in order.
    pub async fn get_many(&self, paths: &[&str]) -> Result<Vec<Parameter>> {
        let s = self.inner.current()?;
        let req = pb::GetParameterListMsg {
            header: None,
            params: paths
                .iter()
                .map(|p| pb::GetParameterMsg { header: None, path: p.to_string() })
                .collect(),
        };
        let r: pb::ParameterListMsg = s.req.call(&req, self.inner.opts.request_timeout).await?;
        if r.params.len() != paths.len() {
            return Err(Error::Protocol(format!(
                "asked for {} parameters, got {}",
                paths.len(),
                r.params.len()
            )));
        }
        paths.iter().zip(r.params).map(|(p, m)| self.to_parameter(p, m)).collect()
    }

    fn to_parameter(&self, path: &str, m: pb::ParameterMsg) -> Result<Parameter> {
        let status = status_from(m.status);
        if !matches!(status, StatusCode::Ok | StatusCode::TimeoutWaitingForUpdate) {
            return Err(Error::Status { op: "get", path: path.to_string(), status });
        }
        let tree = self.tree();
        let info = match (&m.info, tree.get(path)) {
            (Some(i), _) => i.clone(),
            (None, Some(i)) => i.clone(),
            (None, None) => return Err(Error::UnknownPath(path.to_string())),
        };
        let value = Value::decode_for(&info, &m.value)
            .map_err(|e| Error::Value { path: path.to_string(), reason: e.to_string() })?;
        Ok(Parameter { path: path.to_string(), value, status })
    }

    fn encode_set(&self, path: &str, value: &Value) -> Result<pb::SetParameterMsg> {
        let tree = self.tree();
        let info = tree.get(path).ok_or_else(|| Error::UnknownPath(path.to_string()))?;
        let bytes = value
            .encode_for(info)
            .map_err(|e| Error::Value { path: path.to_string(), reason: e.to_string() })?;
        Ok(pb::SetParameterMsg { header: None, offset: None, path: path.to_string(), value: bytes })
    }

    /// Writes one parameter, converted to the type the tree gives it.
    pub async fn set(&self, path: &str, value: impl Into<Value>) -> Result<()> {
        let msg = self.encode_set(path, &value.into())?;
        let s = self.inner.current()?;
        let r: pb::StatusMsg = s.req.call(&msg, self.inner.opts.request_timeout).await?;
        check("set", path, r.status)
    }

    /// Writes elements `first..first + value.len()` of an array parameter, leaving the rest.
    pub async fn set_elements(
        &self,
        path: &str,
        first: u32,
        value: impl Into<Value>,
    ) -> Result<()> {
        let value = value.into();
        let tree = self.tree();
        let info = tree.get(path).ok_or_else(|| Error::UnknownPath(path.to_string()))?;
        let bad = |reason: String| Error::Value { path: path.to_string(), reason };
        let ty = crate::value::DataType::from_tag(info.data_type)
            .filter(|t| t.element_size().is_some())
            .ok_or_else(|| bad("element offsets need a fixed-size numeric type".into()))?;
        let len = u32::try_from(value.len()).map_err(|_| bad("too many elements".into()))?;
        if len == 0 || first.checked_add(len).is_none_or(|end| end > info.number_of_elements) {
            return Err(bad(format!(
                "elements {first}..{} outside 0..{}",
                u64::from(first) + u64::from(len),
                info.number_of_elements
            )));
        }
        let bytes = value.encode(ty).map_err(|e| bad(e.to_string()))?;
        let msg = pb::SetParameterMsg {
            header: None,
            offset: Some(pb::ParameterOffset {
                r#type: pb::OffsetType::OffsetElements as i32,
                offset: first,
                length: len,
            }),
            path: path.to_string(),
            value: bytes,
        };
        drop(tree);
        let s = self.inner.current()?;
        let r: pb::StatusMsg = s.req.call(&msg, self.inner.opts.request_timeout).await?;
        check("set elements", path, r.status)
    }

    /// Writes several parameters in one request (one status for all).
    pub async fn set_many(&self, values: &[(&str, Value)]) -> Result<()> {
        let params =
            values.iter().map(|(p, v)| self.encode_set(p, v)).collect::<Result<Vec<_>>>()?;
        let s = self.inner.current()?;
        let req = pb::SetParameterListMsg { header: None, params };
        let r: pb::StatusMsg = s.req.call(&req, self.inner.opts.request_timeout).await?;
        let label = values.iter().map(|(p, _)| *p).collect::<Vec<_>>().join(",");
        check("set list", &label, r.status)
    }

    /// Creates (or joins) group `alias` published every `divider`-th controller cycle.
    pub async fn subscribe(
        &self,
        alias: &str,
        paths: &[&str],
        divider: u32,
    ) -> Result<Subscription> {
        if paths.is_empty() {
            return Err(Error::Value {
                path: alias.to_string(),
                reason: "a group needs at least one path".into(),
            });
        }
        let s = self.inner.current()?;
        let req = pb::CreateGroupMsg {
            header: None,
            frq_divider: divider.max(1),
            alias: alias.to_string(),
            paths: paths.iter().map(|p| p.to_string()).collect(),
        };
        let r: pb::GroupStatusMsg = s.req.call(&req, self.inner.opts.request_timeout).await?;
        check("subscribe", alias, r.status)?;
        if let Some(bad) = r.params.iter().find(|p| status_from(p.status) != StatusCode::Ok) {
            let path = bad.info.path.clone();
            return Err(Error::Status { op: "subscribe", path, status: status_from(bad.status) });
        }
        if r.params.len() != paths.len() {
            return Err(Error::Protocol(format!(
                "group {alias}: {} paths asked, {} described",
                paths.len(),
                r.params.len()
            )));
        }
        let (rx, dropped) = s.data.route(r.id, self.inner.opts.frame_queue)?;
        Ok(Subscription {
            alias: r.alias,
            group_id: r.id,
            paths: req.paths,
            layout: r.params,
            rx,
            dropped,
            client: Arc::downgrade(&self.inner),
        })
    }

    /// Sends a motion program to the interpreter. The vendor client does not say what the
    /// controller answers; a StatusMsg is expected and anything else is an error.
    pub async fn send_motion_program(&self, program: &crate::motion::MotionProgram) -> Result<()> {
        let s = self.inner.current()?;
        let r: pb::StatusMsg = s.req.call(program, self.inner.opts.request_timeout).await?;
        check("motion program", &program.name, r.status)
    }

    /// Asks for a fresh session token now and keeps it for reconnects.
    pub async fn refresh_token(&self) -> Result<String> {
        let s = self.inner.current()?;
        self.inner.refresh_token_on(&s.req).await
    }

    /// The last session token received.
    pub fn session_token(&self) -> Option<String> {
        self.inner.token.lock().expect("token lock").clone()
    }

    /// Drops both channels and dials again; restores the session by token, else logs in
    /// again. Subscriptions of the old session end (`Disconnected`); subscribe anew.
    pub async fn reconnect(&self) -> Result<()> {
        let old = self.inner.session.write().expect("session lock").take();
        drop(old);
        let session = self.inner.open_session(true).await?;
        *self.inner.session.write().expect("session lock") = Some(session.clone());
        let hash: pb::ParameterTreeHashMsg = session
            .req
            .call(&pb::GetParameterTreeHashMsg { header: None }, self.inner.opts.request_timeout)
            .await?;
        if hash.hash != self.tree().hash || self.tree().is_empty() {
            self.reload_tree().await?;
        }
        Ok(())
    }

    /// Logs out and closes both channels.
    pub async fn close(&self) {
        if let Some(t) = self.inner.refresher.lock().expect("refresher lock").take() {
            t.abort();
        }
        let session = self.inner.session.write().expect("session lock").take();
        if let Some(s) = session {
            let _ = s
                .req
                .call::<_, pb::StatusMsg>(
                    &pb::LogoutMsg { header: None },
                    self.inner.opts.probe_timeout,
                )
                .await;
        }
    }

    fn start_refresher(&self) {
        let Some(period) = self.inner.opts.token_refresh else { return };
        let weak = Arc::downgrade(&self.inner);
        let task = tokio::spawn(async move {
            let mut tick = tokio::time::interval(period);
            tick.tick().await;
            loop {
                tick.tick().await;
                let Some(inner) = weak.upgrade() else { return };
                if let Ok(s) = inner.current()
                    && let Err(e) = inner.refresh_token_on(&s.req).await
                {
                    tracing::debug!(error = %e, "session token refresh failed");
                }
            }
        });
        *self.inner.refresher.lock().expect("refresher lock") = Some(task);
    }
}

impl Drop for Inner {
    fn drop(&mut self) {
        if let Some(t) = self.refresher.lock().ok().and_then(|mut g| g.take()) {
            t.abort();
        }
    }
}

impl Inner {
    fn current(&self) -> Result<Arc<Session>> {
        self.session.read().expect("session lock").clone().ok_or(Error::Closed)
    }

    pub(crate) fn data_closed_reason(&self) -> Option<String> {
        self.current().ok().and_then(|s| s.data.closed_reason())
    }

    pub(crate) async fn remove_group(&self, alias: &str, group_id: u32) -> Result<()> {
        let s = self.current()?;
        s.data.unroute(group_id);
        let r: pb::StatusMsg = s
            .req
            .call(
                &pb::RemoveGroupMsg { header: None, alias: alias.to_string() },
                self.opts.request_timeout,
            )
            .await?;
        check("unsubscribe", alias, r.status)
    }

    async fn open_session(&self, restore: bool) -> Result<Arc<Session>> {
        let o = &self.opts;
        let (rr, rw) = transport::dial(
            &self.endpoints.request,
            SpProto::Req,
            SpProto::Rep,
            o.tls.as_ref(),
            o.connect_timeout,
            o.max_message_bytes,
        )
        .await?;
        let req = ReqChannel::start(rr, rw);
        let (dr, dw) = transport::dial(
            &self.endpoints.data,
            SpProto::Sub,
            SpProto::Pub,
            o.tls.as_ref(),
            o.connect_timeout,
            o.max_message_bytes,
        )
        .await?;
        let data = DataChannel::start(dr, dw);

        let token = self.token.lock().expect("token lock").clone();
        let restored = match (restore, token) {
            (true, Some(token)) => {
                let r: Result<pb::StatusMsg> = req
                    .call(&pb::RestoreSessionMsg { header: None, token }, o.request_timeout)
                    .await;
                matches!(r, Ok(ref m) if status_from(m.status) == StatusCode::Ok)
            }
            _ => false,
        };
        if !restored {
            self.login_on(&req, &o.login, &o.password).await?;
        }
        let mut routed = false;
        if o.probe_sub_cookie {
            match req
                .call::<_, pb::SubCookieMsg>(&pb::GetSubCookieMsg { header: None }, o.probe_timeout)
                .await
            {
                Ok(c) if status_from(c.status) == StatusCode::Ok && c.cookie.len() == 32 => {
                    match tokio::time::timeout(o.request_timeout, data.send_hello(&c.cookie)).await
                    {
                        Ok(r) => r?,
                        Err(_) => {
                            return Err(Error::Timeout {
                                what: "data stream hello",
                                after: o.request_timeout,
                            });
                        }
                    }
                    routed = true;
                }
                Ok(_) => {}
                Err(e) if e.is_connection_problem() && req.is_closed() => return Err(e),
                Err(e) => tracing::debug!(error = %e, "no routing cookie; anonymous data stream"),
            }
        }
        Ok(Arc::new(Session { req, data, routed }))
    }

    async fn login_on(&self, req: &ReqChannel, login: &str, password: &str) -> Result<()> {
        let msg =
            pb::LoginMsg { header: None, login: login.to_string(), password: password.to_string() };
        let r: pb::StatusMsg = req.call(&msg, self.opts.request_timeout).await?;
        match status_from(r.status) {
            StatusCode::Ok => Ok(()),
            s => Err(Error::LoginRefused(s)),
        }
    }

    async fn refresh_token_on(&self, req: &ReqChannel) -> Result<String> {
        let r: pb::SessionTokenMsg =
            req.call(&pb::GetSessionTokenMsg { header: None }, self.opts.request_timeout).await?;
        check("session token", "", r.status)?;
        *self.token.lock().expect("token lock") = Some(r.token.clone());
        Ok(r.token)
    }

    async fn fetch_tree(&self, req: &ReqChannel) -> Result<ParameterTree> {
        if self.opts.compressed_tree {
            match self.fetch_compressed_tree(req).await {
                Ok(t) => return Ok(t),
                Err(e) if req.is_closed() => return Err(e),
                Err(e) => {
                    tracing::debug!(error = %e, "compressed tree unavailable; asking for the plain tree")
                }
            }
        }
        let r: pb::ParameterTreeMsg =
            req.call(&pb::GetParameterTreeMsg { header: None }, self.opts.request_timeout).await?;
        check("tree", "", r.status)?;
        Ok(ParameterTree::new(r.hash, r.params))
    }

    async fn fetch_compressed_tree(&self, req: &ReqChannel) -> Result<ParameterTree> {
        let r: pb::CompressedParameterTreeMsg = req
            .call(&pb::GetParameterTreeCompressedMsg { header: None }, self.opts.probe_timeout)
            .await?;
        check("compressed tree", "", r.status)?;
        let limit = self.opts.max_message_bytes;
        if r.uncompressed_size as usize > limit {
            return Err(Error::TooLarge { size: r.uncompressed_size as usize, limit });
        }
        let plain = inflate(&r.compressed, limit)?;
        let tree: pb::ParameterTreeMsg = codec::decode(&plain)?;
        check("tree", "", tree.status)?;
        Ok(ParameterTree::new(tree.hash, tree.params))
    }
}

/// zlib, or raw deflate when the stream has no zlib header; bounded by `limit`.
fn inflate(data: &[u8], limit: usize) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    let z = flate2::read::ZlibDecoder::new(data).take(limit as u64 + 1).read_to_end(&mut out);
    if z.is_err() {
        out.clear();
        flate2::read::DeflateDecoder::new(data)
            .take(limit as u64 + 1)
            .read_to_end(&mut out)
            .map_err(|e| Error::Protocol(format!("compressed tree does not inflate: {e}")))?;
    }
    if out.len() > limit {
        return Err(Error::TooLarge { size: out.len(), limit });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn debug_never_shows_the_password() {
        let o = ConnectOptions::new("tcp://h:1:2").credentials("op", "s3cret-value");
        let text = format!("{o:?}");
        assert!(!text.contains("s3cret-value") && text.contains("<redacted>"), "{text}");
    }

    #[test]
    fn inflate_accepts_zlib_and_raw_deflate_and_bounds_size() {
        use std::io::Write as _;
        let data = vec![7u8; 5000];
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        z.write_all(&data).unwrap();
        let zlib = z.finish().unwrap();
        assert_eq!(inflate(&zlib, 1 << 20).unwrap(), data);
        let mut d = flate2::write::DeflateEncoder::new(Vec::new(), flate2::Compression::default());
        d.write_all(&data).unwrap();
        assert_eq!(inflate(&d.finish().unwrap(), 1 << 20).unwrap(), data);
        assert!(matches!(inflate(&zlib, 100), Err(Error::TooLarge { .. })));
    }
}
