//! SP over a byte stream: the 8-byte protocol handshake and u64-length message framing.

use crate::error::{Error, Result};
use crate::transport::SpProto;
use bytes::Bytes;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

/// Exchanges the 8-byte SP headers and checks that the peer speaks `peer`.
pub async fn handshake<S: AsyncRead + AsyncWrite + Unpin + ?Sized>(
    io: &mut S,
    local: SpProto,
    peer: SpProto,
    addr: &str,
) -> Result<()> {
    let id = local.id().to_be_bytes();
    io.write_all(&[0, b'S', b'P', 0, id[0], id[1], 0, 0]).await?;
    io.flush().await?;
    let mut hdr = [0u8; 8];
    io.read_exact(&mut hdr).await.map_err(|e| Error::Handshake {
        addr: addr.to_string(),
        reason: format!("reading the SP header: {e}"),
    })?;
    if hdr[..4] != [0, b'S', b'P', 0] || hdr[6..] != [0, 0] {
        return Err(Error::Handshake {
            addr: addr.to_string(),
            reason: format!("not an SP peer (header {hdr:02x?})"),
        });
    }
    let got = u16::from_be_bytes([hdr[4], hdr[5]]);
    if got != peer.id() {
        return Err(Error::Handshake {
            addr: addr.to_string(),
            reason: format!("peer speaks SP protocol {got}, expected {} ({peer:?})", peer.id()),
        });
    }
    Ok(())
}

pub(crate) async fn read_msg<R: AsyncRead + Unpin>(
    io: &mut R,
    limit: usize,
) -> Result<Option<Bytes>> {
    let mut len = [0u8; 8];
    match io.read_exact(&mut len).await {
        Ok(_) => {}
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(e.into()),
    }
    let len = u64::from_be_bytes(len);
    if len > limit as u64 {
        return Err(Error::TooLarge { size: usize::try_from(len).unwrap_or(usize::MAX), limit });
    }
    let mut buf = vec![0u8; len as usize];
    io.read_exact(&mut buf).await?;
    Ok(Some(Bytes::from(buf)))
}

pub(crate) async fn write_msg<W: AsyncWrite + Unpin>(io: &mut W, msg: &[u8]) -> Result<()> {
    let mut buf = Vec::with_capacity(8 + msg.len());
    buf.extend_from_slice(&(msg.len() as u64).to_be_bytes());
    buf.extend_from_slice(msg);
    io.write_all(&buf).await?;
    io.flush().await?;
    Ok(())
}
