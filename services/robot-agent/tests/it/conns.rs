//! Connection bounds over real TCP: the agent holds at most `max_total` connections and
//! `max_per_ip` from one address, closes one over a bound at once, and closes a connection that
//! never sends its HTTP/2 preface, giving its place back.

use std::net::{IpAddr, SocketAddr};
use std::time::Duration;

use painter_proto::v1 as pb;
use painter_proto::v1::robot_agent_client::RobotAgentClient;
use robot_agent::{ConnLimits, MotionConfig, RunningAgent, ServeConfig, spawn};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use tokio::io::AsyncReadExt;
use tokio::net::{TcpSocket, TcpStream};
use tonic::transport::{Channel, Endpoint};

/// Generous bound for things that do happen (not a measurement): a stuck test fails, not hangs.
const GUARD: Duration = Duration::from_secs(30);

async fn agent(limits: ConnLimits) -> RunningAgent {
    let mut cfg = ServeConfig::new(MotionConfig::default());
    cfg.robot_id = Some("capped".into());
    cfg.conns = limits;
    spawn(cfg).await.expect("agent starts")
}

async fn raw_from(src: IpAddr, to: SocketAddr) -> TcpStream {
    let s = TcpSocket::new_v4().unwrap();
    s.bind(SocketAddr::new(src, 0)).unwrap();
    s.connect(to).await.unwrap()
}

/// Reads until the agent closes the connection (EOF or reset).
async fn closed_by_agent(s: &mut TcpStream) {
    let mut buf = [0u8; 256];
    tokio::time::timeout(GUARD, async {
        loop {
            match s.read(&mut buf).await {
                Ok(0) | Err(_) => return,
                Ok(_) => {}
            }
        }
    })
    .await
    .expect("the agent closes the connection");
}

/// One `Info` over a fresh connection from `src` (no retries): whether it was answered.
async fn info_from(src: IpAddr, agent: &RunningAgent) -> bool {
    let endpoint = Endpoint::from_shared(agent.url())
        .unwrap()
        .local_address(Some(src))
        .connect_timeout(GUARD)
        .timeout(GUARD);
    let Ok(channel) = endpoint.connect().await else { return false };
    RobotAgentClient::new(channel).info(pb::InfoRequest::default()).await.is_ok()
}

/// A client from 127.0.0.1 over one channel, and how many TCP connections it opened.
async fn counted_client(a: &RunningAgent) -> (RobotAgentClient<Channel>, Arc<AtomicUsize>) {
    let connects = Arc::new(AtomicUsize::new(0));
    let addr = a.addr;
    let n = connects.clone();
    let connector = tower::service_fn(move |_: tonic::codegen::http::Uri| {
        let n = n.clone();
        async move {
            n.fetch_add(1, Ordering::SeqCst);
            let s = raw_from(LO, addr).await;
            Ok::<_, std::io::Error>(hyper_util::rt::TokioIo::new(s))
        }
    });
    let ch =
        Endpoint::from_shared(a.url()).unwrap().connect_with_connector(connector).await.unwrap();
    (RobotAgentClient::new(ch), connects)
}

const LO: IpAddr = IpAddr::V4(std::net::Ipv4Addr::new(127, 0, 0, 1));
const LO2: IpAddr = IpAddr::V4(std::net::Ipv4Addr::new(127, 0, 0, 2));

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_over_the_cap_are_closed_and_silent_ones_give_their_place_back() {
    // Long enough that the silent connections still hold their places while the next steps
    // run on a loaded machine; short enough to wait for their close.
    let a = agent(ConnLimits {
        max_total: 3,
        max_per_ip: 3,
        handshake: Duration::from_secs(3),
        ..ConnLimits::default()
    })
    .await;
    assert!(info_from(LO, &a).await, "a call with room to spare");
    // Three silent connections fill the agent.
    let mut silent = Vec::new();
    for _ in 0..3 {
        silent.push(raw_from(LO, a.addr).await);
    }
    // Accepted after them, so counted after them: the fourth is closed at once…
    let mut fourth = raw_from(LO2, a.addr).await;
    closed_by_agent(&mut fourth).await;
    // …and so is a real client's while the agent is full.
    assert!(!info_from(LO2, &a).await, "a call while three silent connections hold every place");
    // The silent ones never send a preface: the agent closes them and calls work again.
    for s in &mut silent {
        closed_by_agent(s).await;
    }
    assert!(info_from(LO2, &a).await, "a call once the silent connections were closed");
    a.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_address_cannot_take_every_place_and_live_clients_are_not_timed_out() {
    let a = agent(ConnLimits {
        max_total: 8,
        max_per_ip: 2,
        handshake: Duration::from_millis(300),
        ..ConnLimits::default()
    })
    .await;
    // Two live gRPC connections from 127.0.0.1 (a preface sent: the deadline no longer applies),
    // each through a connector that counts its connects: a channel whose connection the agent
    // closed would quietly reconnect.
    let mut live = Vec::new();
    for _ in 0..2 {
        let (c, connects) = counted_client(&a).await;
        live.push((c, connects));
    }
    for (c, _) in &mut live {
        c.info(pb::InfoRequest::default()).await.unwrap();
    }
    // A third from the same address is closed at once; another address still gets in.
    let mut third = raw_from(LO, a.addr).await;
    closed_by_agent(&mut third).await;
    assert!(info_from(LO2, &a).await, "another address is not refused");
    // Well past the preface deadline (a silent connection's close is the clock), the live
    // connections still answer.
    let mut silent = raw_from(LO2, a.addr).await;
    closed_by_agent(&mut silent).await;
    for (c, connects) in &mut live {
        c.info(pb::InfoRequest::default()).await.expect("a live connection outlives the deadline");
        assert_eq!(connects.load(Ordering::SeqCst), 1, "the channel had to reconnect");
    }
    a.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn peers_outside_the_allowed_networks_cannot_take_a_place() {
    // Only 127.0.0.1 (the service) is allowed, and the agent holds two connections in all.
    let a = agent(ConnLimits {
        max_total: 2,
        max_per_ip: 2,
        handshake: Duration::from_secs(30),
        allow: vec!["127.0.0.1/32".parse().unwrap()],
    })
    .await;
    // A flood from another address is closed at once and holds nothing…
    let mut flood = Vec::new();
    for _ in 0..6 {
        let mut s = raw_from(LO2, a.addr).await;
        closed_by_agent(&mut s).await;
        flood.push(s);
    }
    assert!(!info_from(LO2, &a).await, "a call from outside the allowed network");
    // …so the allowed peer still gets in.
    assert!(info_from(LO, &a).await, "the service's address is answered");
    a.shutdown().await.unwrap();
}
