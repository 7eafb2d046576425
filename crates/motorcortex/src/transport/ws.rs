//! SP over WebSocket (RFC 6455): the upgrade handshake with the `<proto>.sp.nanomsg.org`
//! subprotocol, and one binary message per SP message.

use crate::error::{Error, Result};
use crate::transport::SpProto;
use crate::url::Endpoint;
use base64::Engine as _;
use bytes::Bytes;
use sha1::{Digest, Sha1};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

const GUID: &str = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11";
const MAX_HTTP_HEAD: usize = 8192;

fn accept_key(key: &str) -> String {
    let mut h = Sha1::new();
    h.update(key.as_bytes());
    h.update(GUID.as_bytes());
    base64::engine::general_purpose::STANDARD.encode(h.finalize())
}

/// Reads an HTTP head byte by byte (so nothing after it is consumed), bounded in size.
async fn read_head<S: AsyncRead + Unpin + ?Sized>(io: &mut S, addr: &str) -> Result<String> {
    let mut head = Vec::with_capacity(512);
    let mut b = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        if head.len() >= MAX_HTTP_HEAD {
            return Err(Error::Handshake {
                addr: addr.to_string(),
                reason: "HTTP head longer than 8 KiB".into(),
            });
        }
        let n = io.read(&mut b).await?;
        if n == 0 {
            return Err(Error::Handshake {
                addr: addr.to_string(),
                reason: "connection closed during the websocket upgrade".into(),
            });
        }
        head.push(b[0]);
    }
    String::from_utf8(head).map_err(|_| Error::Handshake {
        addr: addr.to_string(),
        reason: "HTTP head is not UTF-8".into(),
    })
}

fn header<'a>(head: &'a str, name: &str) -> Option<&'a str> {
    head.lines().skip(1).find_map(|l| {
        let (k, v) = l.split_once(':')?;
        k.trim().eq_ignore_ascii_case(name).then(|| v.trim())
    })
}

/// Client side of the upgrade. Like NNG, a URL without a path sends an empty request target.
pub async fn client_handshake<S: AsyncRead + AsyncWrite + Unpin + ?Sized>(
    io: &mut S,
    ep: &Endpoint,
    peer: SpProto,
    addr: &str,
) -> Result<()> {
    let key_bytes: [u8; 16] = rand::random();
    let key = base64::engine::general_purpose::STANDARD.encode(key_bytes);
    let host = if ep.host.contains(':') {
        format!("[{}]:{}", ep.host, ep.port)
    } else {
        format!("{}:{}", ep.host, ep.port)
    };
    let req = format!(
        "GET {} HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {}\r\n\r\n",
        ep.path,
        peer.ws_name()
    );
    io.write_all(req.as_bytes()).await?;
    io.flush().await?;
    let head = read_head(io, addr).await?;
    let fail = |reason: String| Error::Handshake { addr: addr.to_string(), reason };
    let status = head.lines().next().unwrap_or("");
    if !status.starts_with("HTTP/1.1 101") {
        return Err(fail(format!("websocket upgrade refused: {status:?}")));
    }
    if header(&head, "Sec-WebSocket-Accept") != Some(accept_key(&key).as_str()) {
        return Err(fail("bad Sec-WebSocket-Accept".into()));
    }
    match header(&head, "Sec-WebSocket-Protocol") {
        Some(p) if p.eq_ignore_ascii_case(peer.ws_name()) => Ok(()),
        other => {
            Err(fail(format!("peer answered subprotocol {other:?}, expected {}", peer.ws_name())))
        }
    }
}

/// Server side of the upgrade: accepts a request for our own protocol's subprotocol name and
/// returns the request target (empty targets, as NNG sends them, read as "/").
pub async fn server_handshake<S: AsyncRead + AsyncWrite + Unpin + ?Sized>(
    io: &mut S,
    local: SpProto,
    addr: &str,
) -> Result<String> {
    let head = read_head(io, addr).await?;
    let fail = |reason: String| Error::Handshake { addr: addr.to_string(), reason };
    let line = head.lines().next().unwrap_or("");
    let mut parts = line.split(' ');
    let (method, target, version) = (parts.next(), parts.next(), parts.next());
    if method != Some("GET") || !version.is_some_and(|v| v.starts_with("HTTP/1.1")) {
        let _ = io.write_all(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n").await;
        return Err(fail(format!("not a websocket upgrade: {line:?}")));
    }
    let target = match target.unwrap_or("") {
        "" => "/".to_string(),
        t => t.to_string(),
    };
    let Some(key) = header(&head, "Sec-WebSocket-Key") else {
        let _ = io.write_all(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n").await;
        return Err(fail("missing Sec-WebSocket-Key".into()));
    };
    let wanted = header(&head, "Sec-WebSocket-Protocol").unwrap_or("");
    if !wanted.split(',').any(|p| p.trim().eq_ignore_ascii_case(local.ws_name())) {
        let _ = io.write_all(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n").await;
        return Err(fail(format!(
            "client asked for subprotocol {wanted:?}, this endpoint is {}",
            local.ws_name()
        )));
    }
    let resp = format!(
        "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Accept: {}\r\nSec-WebSocket-Protocol: {}\r\n\r\n",
        accept_key(key),
        local.ws_name()
    );
    io.write_all(resp.as_bytes()).await?;
    io.flush().await?;
    Ok(target)
}

/// Reads one whole message (joining continuation frames); `None` on a close frame or EOF.
/// Control frames other than close are skipped.
pub(crate) async fn read_msg<R: AsyncRead + Unpin>(
    io: &mut R,
    limit: usize,
) -> Result<Option<Bytes>> {
    let mut msg: Vec<u8> = Vec::new();
    loop {
        let mut h = [0u8; 2];
        match io.read_exact(&mut h).await {
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
            Err(e) => return Err(e.into()),
        }
        let fin = h[0] & 0x80 != 0;
        let opcode = h[0] & 0x0f;
        let masked = h[1] & 0x80 != 0;
        let len = match h[1] & 0x7f {
            126 => {
                let mut b = [0u8; 2];
                io.read_exact(&mut b).await?;
                u64::from(u16::from_be_bytes(b))
            }
            127 => {
                let mut b = [0u8; 8];
                io.read_exact(&mut b).await?;
                u64::from_be_bytes(b)
            }
            n => u64::from(n),
        };
        let mut mask = [0u8; 4];
        if masked {
            io.read_exact(&mut mask).await?;
        }
        let total = msg.len() as u64 + len;
        if total > limit as u64 {
            return Err(Error::TooLarge {
                size: usize::try_from(total).unwrap_or(usize::MAX),
                limit,
            });
        }
        let mut payload = vec![0u8; len as usize];
        io.read_exact(&mut payload).await?;
        if masked {
            for (i, b) in payload.iter_mut().enumerate() {
                *b ^= mask[i % 4];
            }
        }
        match opcode {
            0x8 => return Ok(None),
            0x9 | 0xA => continue,
            0x0..=0x2 => {
                msg.extend_from_slice(&payload);
                if fin {
                    return Ok(Some(Bytes::from(msg)));
                }
            }
            other => return Err(Error::Protocol(format!("websocket opcode {other:#x}"))),
        }
    }
}

fn frame(opcode: u8, payload: &[u8], mask: bool) -> Vec<u8> {
    let mut out = Vec::with_capacity(payload.len() + 14);
    out.push(0x80 | opcode);
    let m = if mask { 0x80 } else { 0 };
    match payload.len() {
        n if n < 126 => out.push(m | n as u8),
        n if n <= 0xffff => {
            out.push(m | 126);
            out.extend_from_slice(&(n as u16).to_be_bytes());
        }
        n => {
            out.push(m | 127);
            out.extend_from_slice(&(n as u64).to_be_bytes());
        }
    }
    if mask {
        let key: [u8; 4] = rand::random();
        out.extend_from_slice(&key);
        out.extend(payload.iter().enumerate().map(|(i, b)| b ^ key[i % 4]));
    } else {
        out.extend_from_slice(payload);
    }
    out
}

pub(crate) async fn write_msg<W: AsyncWrite + Unpin>(
    io: &mut W,
    msg: &[u8],
    mask: bool,
) -> Result<()> {
    io.write_all(&frame(0x2, msg, mask)).await?;
    io.flush().await?;
    Ok(())
}

pub(crate) async fn write_close<W: AsyncWrite + Unpin>(io: &mut W, mask: bool) -> Result<()> {
    io.write_all(&frame(0x8, &1000u16.to_be_bytes(), mask)).await?;
    io.flush().await?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accept_key_matches_rfc_example() {
        assert_eq!(accept_key("dGhlIHNhbXBsZSBub25jZQ=="), "s3pPLMBiTxaQ9kYGzzhZRbK+xOo=");
    }

    #[tokio::test]
    async fn masked_frames_round_trip_with_continuations() {
        let mut wire = frame(0x2, &[1, 2, 3], true);
        wire[0] &= 0x7f; // not final
        wire.extend(frame(0x9, b"p", false));
        wire.extend(frame(0x0, &vec![7u8; 300], true));
        let mut r = &wire[..];
        let msg = read_msg(&mut r, 1 << 20).await.unwrap().unwrap();
        assert_eq!(msg.len(), 303);
        assert_eq!(&msg[..3], &[1, 2, 3]);
        let mut r = &wire[..];
        assert!(matches!(read_msg(&mut r, 10).await, Err(Error::TooLarge { .. })));
    }
}
