//! The mock's request handling (rep0) and data publishing (pub0).

use crate::params::{self, Tree};
use crate::{Group, Shared, apply_state_event};
use motorcortex::codec;
use motorcortex::hash::TypeHash;
use motorcortex::pb::{self, StatusCode};
use motorcortex::server::{Listener, split_backtrace};
use motorcortex::value::{DataType, Value};
use prost::Message;
use std::io::Write as _;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use tokio::sync::broadcast::error::RecvError;

const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);

pub(crate) async fn serve_requests(s: Arc<Shared>, listener: Listener) {
    loop {
        let Ok(incoming) = listener.accept().await else { continue };
        let s = s.clone();
        tokio::spawn(async move {
            let peer = incoming.peer_addr;
            match incoming.handshake(HANDSHAKE_TIMEOUT).await {
                Ok((r, w)) => request_conn(s, r, w).await,
                Err(e) => tracing::info!(%peer, error = %e, "mock request handshake failed"),
            }
        });
    }
}

struct Conn {
    id: u64,
    logged_in: bool,
    /// Whether a fault was raised when the request being handled arrived.
    fault_at_receive: bool,
}

async fn request_conn(
    s: Arc<Shared>,
    mut r: motorcortex::transport::MsgReader,
    mut w: motorcortex::transport::MsgWriter,
) {
    let mut kill = s.kill.subscribe();
    let mut conn = Conn {
        id: s.next_conn.fetch_add(1, Ordering::Relaxed),
        logged_in: false,
        fault_at_receive: false,
    };
    loop {
        let msg = tokio::select! {
            // A killed connection handles nothing more, even what was already buffered.
            biased;
            _ = kill.changed() => break,
            m = r.recv() => m,
        };
        let msg = match msg {
            Ok(Some(m)) => m,
            Ok(None) => break,
            Err(e) => {
                tracing::debug!(error = %e, "mock request connection failed");
                break;
            }
        };
        // The drop raises its fault under the watch's lock: a request taken before the kill
        // counts as received before the fault, one taken after it is never handled.
        conn.fault_at_receive = {
            let generation = kill.borrow();
            if generation.has_changed() {
                break;
            }
            s.faulted.load(Ordering::SeqCst)
        };
        let Ok((header, body)) = split_backtrace(&msg) else { continue };
        let reply = handle(&s, &mut conn, body);
        if s.stall_replies.load(Ordering::SeqCst) {
            continue;
        }
        let Some(reply) = reply else { continue };
        let mut out = header.to_vec();
        out.extend_from_slice(&reply);
        if w.send(&out).await.is_err() {
            break;
        }
    }
    // Groups die with the request connection that created them.
    s.sim.lock().expect("sim lock").groups.retain(|_, g| g.owner != conn.id);
    w.shutdown().await;
}

fn status(code: StatusCode) -> Vec<u8> {
    codec::encode(&pb::StatusMsg { header: None, status: code as i32 }).to_vec()
}

fn dec<M: Message + TypeHash + Default>(body: &[u8]) -> Option<M> {
    codec::decode_body::<M>(body).ok()
}

/// One request → one framed reply (None: drop it silently, as old engines do with unknown types).
fn handle(s: &Shared, conn: &mut Conn, frame: &[u8]) -> Option<Vec<u8>> {
    let Ok((hash, body)) = codec::split(frame) else {
        return Some(status(StatusCode::FailedToDecode));
    };
    *s.seen.lock().expect("seen lock").entry(hash).or_default() += 1;
    macro_rules! need_login {
        () => {
            if !conn.logged_in {
                return Some(status(StatusCode::UserNotLoggedIn));
            }
        };
    }
    macro_rules! req {
        ($t:ty) => {
            match dec::<$t>(body) {
                Some(m) => m,
                None => return Some(status(StatusCode::FailedToDecode)),
            }
        };
    }
    let enc = |m: &dyn Fn() -> Vec<u8>| Some(m());
    match hash {
        h if h == pb::LoginMsg::TYPE_HASH => {
            let m = req!(pb::LoginMsg);
            let ok = !s.refuse_login.load(Ordering::SeqCst)
                && m.login == s.cfg.login
                && m.password == s.cfg.password;
            conn.logged_in = ok;
            Some(status(if ok { StatusCode::Ok } else { StatusCode::WrongPassword }))
        }
        h if h == pb::LogoutMsg::TYPE_HASH => {
            conn.logged_in = false;
            Some(status(StatusCode::Ok))
        }
        h if h == pb::RestoreSessionMsg::TYPE_HASH => {
            let m = req!(pb::RestoreSessionMsg);
            let ok = !s.refuse_login.load(Ordering::SeqCst) && m.token == token_for(s);
            conn.logged_in |= ok;
            Some(status(if ok { StatusCode::Ok } else { StatusCode::PermissionDenied }))
        }
        h if h == pb::GetSessionTokenMsg::TYPE_HASH => {
            need_login!();
            enc(&|| {
                codec::encode(&pb::SessionTokenMsg {
                    header: None,
                    token: token_for(s),
                    status: StatusCode::Ok as i32,
                })
                .to_vec()
            })
        }
        h if h == pb::GetSubCookieMsg::TYPE_HASH => {
            let (cookie, st) = if s.cfg.cookies {
                let c = hex::encode(rand::random::<[u8; 16]>());
                s.sim.lock().expect("sim lock").cookies.insert(c.clone(), conn.id);
                (c, StatusCode::Ok)
            } else {
                (String::new(), StatusCode::Failed)
            };
            Some(
                codec::encode(&pb::SubCookieMsg { header: None, cookie, status: st as i32 })
                    .to_vec(),
            )
        }
        h if h == pb::GetParameterTreeHashMsg::TYPE_HASH => {
            need_login!();
            let hash = s.sim.lock().expect("sim lock").tree.hash;
            Some(
                codec::encode(&pb::ParameterTreeHashMsg {
                    header: None,
                    hash,
                    status: StatusCode::Ok as i32,
                })
                .to_vec(),
            )
        }
        h if h == pb::GetParameterTreeMsg::TYPE_HASH => {
            need_login!();
            Some(tree_reply(&s.sim.lock().expect("sim lock").tree))
        }
        h if h == pb::GetParameterTreeCompressedMsg::TYPE_HASH => {
            need_login!();
            if !s.cfg.compressed_tree {
                return None;
            }
            let plain = tree_reply(&s.sim.lock().expect("sim lock").tree);
            let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
            let _ = z.write_all(&plain);
            let compressed = z.finish().unwrap_or_default();
            let hash = s.sim.lock().expect("sim lock").tree.hash;
            Some(
                codec::encode(&pb::CompressedParameterTreeMsg {
                    header: None,
                    compressed,
                    uncompressed_size: plain.len() as u32,
                    hash,
                    status: StatusCode::Ok as i32,
                })
                .to_vec(),
            )
        }
        h if h == pb::GetParameterMsg::TYPE_HASH => {
            need_login!();
            let m = req!(pb::GetParameterMsg);
            let sim = s.sim.lock().expect("sim lock");
            Some(codec::encode(&get_one(&sim.tree, &m.path)).to_vec())
        }
        h if h == pb::GetParameterListMsg::TYPE_HASH => {
            need_login!();
            let m = req!(pb::GetParameterListMsg);
            let sim = s.sim.lock().expect("sim lock");
            let params: Vec<pb::ParameterMsg> =
                m.params.iter().map(|g| get_one(&sim.tree, &g.path)).collect();
            Some(
                codec::encode(&pb::ParameterListMsg {
                    header: None,
                    params,
                    status: StatusCode::Ok as i32,
                })
                .to_vec(),
            )
        }
        h if h == pb::SetParameterMsg::TYPE_HASH => {
            need_login!();
            let m = req!(pb::SetParameterMsg);
            Some(status(set_one(s, conn, &m.path, m.offset.as_ref(), &m.value, false)))
        }
        h if h == pb::SetParameterListMsg::TYPE_HASH => {
            need_login!();
            let m = req!(pb::SetParameterListMsg);
            let mut worst = StatusCode::Ok;
            for p in &m.params {
                let st = set_one(s, conn, &p.path, p.offset.as_ref(), &p.value, false);
                if st != StatusCode::Ok {
                    worst = st;
                }
            }
            Some(status(worst))
        }
        h if h == pb::OverwriteParameterMsg::TYPE_HASH => {
            need_login!();
            let m = req!(pb::OverwriteParameterMsg);
            Some(status(set_one(s, conn, &m.path, m.offset.as_ref(), &m.value, true)))
        }
        h if h == pb::ReleaseParameterMsg::TYPE_HASH => {
            need_login!();
            Some(status(StatusCode::Ok))
        }
        h if h == pb::CreateGroupMsg::TYPE_HASH => {
            need_login!();
            let m = req!(pb::CreateGroupMsg);
            Some(codec::encode(&create_group(s, conn.id, m)).to_vec())
        }
        h if h == pb::RemoveGroupMsg::TYPE_HASH => {
            need_login!();
            let m = req!(pb::RemoveGroupMsg);
            let removed = s.sim.lock().expect("sim lock").groups.remove(&m.alias).is_some();
            Some(status(if removed { StatusCode::Ok } else { StatusCode::Failed }))
        }
        h if h == motorcortex::motion::MotionProgram::TYPE_HASH => {
            need_login!();
            let m = req!(motorcortex::motion::MotionProgram);
            // Programs are recorded, not executed; refused while the emergency stop holds.
            let state_now = s.sim.lock().expect("sim lock").tree.i32(params::STATE);
            let ok = state_now != params::state::ESTOP_OFF;
            s.record(
                motorcortex::motion::MotionProgram::TYPE_NAME,
                vec![f64::from(m.id), m.commandlist.len() as f64],
                ok,
                state_now,
                conn.fault_at_receive,
            );
            Some(status(if ok { StatusCode::Ok } else { StatusCode::Failed }))
        }
        other => {
            tracing::info!(hash = format!("{other:#010x}"), "mock: unknown request type");
            Some(status(StatusCode::FailedToDecode))
        }
    }
}

fn token_for(s: &Shared) -> String {
    s.token.clone()
}

fn tree_reply(t: &Tree) -> Vec<u8> {
    codec::encode(&pb::ParameterTreeMsg {
        header: None,
        params: t.params.iter().map(|p| p.info.clone()).collect(),
        hash: t.hash,
        status: StatusCode::Ok as i32,
    })
    .to_vec()
}

fn get_one(t: &Tree, path: &str) -> pb::ParameterMsg {
    match t.get(path) {
        Some(p) => pb::ParameterMsg {
            value: crate::full_size(p),
            header: None,
            info: Some(p.info.clone()),
            status: StatusCode::Ok as i32,
        },
        None => pb::ParameterMsg {
            value: Vec::new(),
            header: None,
            info: None,
            status: StatusCode::WrongParameterPath as i32,
        },
    }
}

fn set_one(
    s: &Shared,
    conn: &Conn,
    path: &str,
    offset: Option<&pb::ParameterOffset>,
    value: &[u8],
    overwrite: bool,
) -> StatusCode {
    let mut sim = s.sim.lock().expect("sim lock");
    let state_now = sim.tree.i32(params::STATE);
    let Some(p) = sim.tree.get(path).cloned() else {
        drop(sim);
        s.record(path, Vec::new(), false, state_now, conn.fault_at_receive);
        return StatusCode::WrongParameterPath;
    };
    let ty = DataType::from_tag(p.info.data_type);
    let numbers =
        ty.and_then(|t| Value::decode(t, value).ok()).and_then(|v| v.as_f64s()).unwrap_or_default();
    let refuse = |sim: std::sync::MutexGuard<'_, crate::Sim>, code| {
        drop(sim);
        s.record(path, numbers.clone(), false, state_now, conn.fault_at_receive);
        code
    };
    if p.info.param_type == pb::ParameterType::Output as i32 && !overwrite {
        return refuse(sim, StatusCode::PermissionDenied);
    }
    let elem = p.info.data_size.max(1) as usize;
    let full = elem * p.info.number_of_elements as usize;
    let start = match offset {
        Some(o) if o.r#type == pb::OffsetType::OffsetBytes as i32 => o.offset as usize,
        Some(o) => o.offset as usize * elem,
        None => 0,
    };
    let fixed = ty.and_then(DataType::element_size).is_some();
    if fixed
        && (!value.len().is_multiple_of(elem) || start + value.len() > full || value.is_empty())
    {
        return refuse(sim, StatusCode::Failed);
    }
    if !fixed && value.len() > full.max(1) {
        return refuse(sim, StatusCode::Failed);
    }
    let mut bytes = crate::full_size(&p);
    if fixed {
        bytes[start..start + value.len()].copy_from_slice(value);
    } else {
        bytes = value.to_vec();
    }
    let first = numbers.first().copied().unwrap_or(0.0) as i32;
    let estopped = state_now == params::state::ESTOP_OFF;
    let accepted = match path {
        params::STATE_COMMAND => {
            sim.tree.put(path, bytes);
            apply_state_event(&mut sim, first, &s.cfg)
        }
        params::MODE_COMMAND => {
            sim.tree.put(path, bytes);
            let mode = match first {
                0 => 0,
                1 => 1,
                2 => 2,
                3 => 3,
                4 => 4,
                5 => 7,
                8 => 6,
                9 => 5,
                _ => return refuse(sim, StatusCode::Failed),
            };
            sim.tree.put_i32(params::MODE, mode);
            true
        }
        params::INTERPRETER_COMMAND => {
            sim.tree.put(path, bytes);
            let st = match first {
                2 | 20 => 1,
                3 | 4 => 2,
                5 | 6 => 0,
                _ => sim.tree.i32(params::INTERPRETER_STATE),
            };
            sim.tree.put_i32(params::INTERPRETER_STATE, st);
            true
        }
        params::HOST_JOINT_POSITION | params::HOST_JOINT_VELOCITY | params::ACTIVATE_SEMI_AUTO
            if estopped =>
        {
            // Motion inputs are ignored while the emergency stop holds.
            false
        }
        params::HOST_JOINT_POSITION => {
            sim.tree.put(path, bytes);
            sim.position_mode = true;
            true
        }
        params::HOST_JOINT_VELOCITY => {
            sim.tree.put(path, bytes);
            sim.position_mode = false;
            sim.velocity_until = Some(Instant::now() + Duration::from_millis(100));
            true
        }
        params::ACTIVATE_SEMI_AUTO => {
            sim.tree.put(path, bytes);
            if first != 0 {
                sim.semi_auto_until = Some(Instant::now() + Duration::from_millis(300));
                let q = sim.tree.f64s(params::JOINTS_ACTUAL);
                let target = sim.tree.f64s(params::SEMI_AUTO_TARGET);
                let far = q.iter().zip(&target).any(|(a, b)| (a - b).abs() > 1e-4);
                if far && sim.tree.i32(params::STATE) == params::state::ENGAGED {
                    sim.tree.put_i32(params::SEMI_AUTO_STATE, 5);
                }
            } else {
                sim.semi_auto_until = None;
                sim.tree.put_i32(params::SEMI_AUTO_STATE, 0);
            }
            true
        }
        _ => {
            sim.tree.put(path, bytes);
            true
        }
    };
    drop(sim);
    s.record(path, numbers, accepted, state_now, conn.fault_at_receive);
    if accepted { StatusCode::Ok } else { StatusCode::Failed }
}

fn create_group(s: &Shared, owner: u64, m: pb::CreateGroupMsg) -> pb::GroupStatusMsg {
    let mut sim = s.sim.lock().expect("sim lock");
    let fail = |code: StatusCode| pb::GroupStatusMsg {
        header: None,
        id: 0,
        alias: m.alias.clone(),
        params: Vec::new(),
        status: code as i32,
    };
    if m.paths.is_empty() || m.paths.len() > 512 || m.alias.is_empty() || m.alias.len() > 64 {
        return fail(StatusCode::Failed);
    }
    let divider = m.frq_divider.max(1);
    let mut idx = Vec::with_capacity(m.paths.len());
    for p in &m.paths {
        match sim.tree.index.get(p) {
            Some(&i) => idx.push(i),
            None => return fail(StatusCode::WrongParameterPath),
        }
    }
    let id = match sim.groups.get(&m.alias) {
        Some(g) if g.divider != divider => return fail(StatusCode::FailedToSetRequestedFrq),
        Some(g) if g.params == idx => g.id,
        _ => {
            let id = sim.next_group;
            sim.next_group += 1;
            id
        }
    };
    if sim.groups.len() >= 256 && !sim.groups.contains_key(&m.alias) {
        return fail(StatusCode::GroupListIsFull);
    }
    let proto0 = s.cfg.frame_protocol == 0;
    let mut offset = 0u32;
    let params = idx
        .iter()
        .enumerate()
        .map(|(k, &i)| {
            let info = sim.tree.params[i].info.clone();
            let size = info.data_size * info.number_of_elements + if proto0 { 16 } else { 0 };
            let g = pb::GroupParameterInfo {
                index: k as u32,
                offset,
                size,
                info,
                status: StatusCode::Ok as i32,
            };
            offset += size;
            g
        })
        .collect();
    sim.groups.insert(m.alias.clone(), Group { id, divider, params: idx, owner });
    pb::GroupStatusMsg { header: None, id, alias: m.alias, params, status: StatusCode::Ok as i32 }
}

pub(crate) async fn serve_data(s: Arc<Shared>, listener: Listener) {
    loop {
        let Ok(incoming) = listener.accept().await else { continue };
        let s = s.clone();
        tokio::spawn(async move {
            let peer = incoming.peer_addr;
            match incoming.handshake(HANDSHAKE_TIMEOUT).await {
                Ok((r, w)) => data_conn(s, r, w).await,
                Err(e) => tracing::info!(%peer, error = %e, "mock data handshake failed"),
            }
        });
    }
}

async fn data_conn(
    s: Arc<Shared>,
    mut r: motorcortex::transport::MsgReader,
    mut w: motorcortex::transport::MsgWriter,
) {
    let mut kill = s.kill.subscribe();
    let mut frames = s.frames.subscribe();
    // Some(owner) once the client bound this stream to its request connection by cookie.
    let mut routed_to: Option<u64> = None;
    loop {
        tokio::select! {
            _ = kill.changed() => break,
            up = r.recv() => match up {
                Ok(Some(msg)) => {
                    // Upstream data is only ever the routing hello; anything else is ignored.
                    if msg.len() == 37 && msg.starts_with(b"MCXH\x01") {
                        let cookie = String::from_utf8_lossy(&msg[5..]).to_string();
                        routed_to = s.sim.lock().expect("sim lock").cookies.remove(&cookie);
                    }
                }
                _ => break,
            },
            f = frames.recv() => match f {
                Ok((_, owner, raw)) => {
                    if routed_to.is_some_and(|o| o != owner) {
                        continue;
                    }
                    if w.send(&raw).await.is_err() {
                        break;
                    }
                }
                Err(RecvError::Lagged(n)) => tracing::debug!(n, "slow data client skipped frames"),
                Err(RecvError::Closed) => break,
            },
        }
    }
    w.shutdown().await;
}
