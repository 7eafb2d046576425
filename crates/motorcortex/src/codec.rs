//! Message framing: 4-byte little-endian type hash, then the protobuf body.

use crate::error::{Error, Result};
use crate::hash::TypeHash;
use bytes::{BufMut, Bytes, BytesMut};
use prost::Message;

/// Frames one message for the wire.
pub fn encode<M: Message + TypeHash>(msg: &M) -> Bytes {
    let mut buf = BytesMut::with_capacity(4 + msg.encoded_len());
    buf.put_u32_le(M::TYPE_HASH);
    // Encoding into a buffer reserved to the exact length cannot fail.
    msg.encode(&mut buf).expect("buffer sized by encoded_len");
    buf.freeze()
}

/// Splits a framed message into its type hash and body.
pub fn split(frame: &[u8]) -> Result<(u32, &[u8])> {
    if frame.len() < 4 {
        return Err(Error::Protocol(format!("message of {} bytes has no type hash", frame.len())));
    }
    let hash = u32::from_le_bytes([frame[0], frame[1], frame[2], frame[3]]);
    Ok((hash, &frame[4..]))
}

/// Decodes a framed message that must be of type `M`.
pub fn decode<M: Message + TypeHash + Default>(frame: &[u8]) -> Result<M> {
    let (hash, body) = split(frame)?;
    if hash != M::TYPE_HASH {
        return Err(Error::UnexpectedReply { got: hash, expected: M::TYPE_NAME });
    }
    decode_body(body)
}

/// Decodes an unframed body as `M`.
pub fn decode_body<M: Message + TypeHash + Default>(body: &[u8]) -> Result<M> {
    M::decode(body).map_err(|source| Error::Decode { what: M::TYPE_NAME, source })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pb;

    fn hex(b: &[u8]) -> String {
        b.iter().map(|x| format!("{x:02x}")).collect()
    }

    // Golden vectors produced with the vendor's Python encoder.
    #[test]
    fn login_matches_vendor_bytes() {
        let m = pb::LoginMsg { header: None, login: "probe".into(), password: "probe".into() };
        assert_eq!(hex(&encode(&m)), "25d23006120570726f62651a0570726f6265");
    }

    #[test]
    fn status_ok_still_emits_the_required_zero() {
        let m = pb::StatusMsg { header: None, status: pb::StatusCode::Ok as i32 };
        assert_eq!(hex(&encode(&m)), "1bb4b3b21000");
        let m = pb::StatusMsg { header: None, status: pb::StatusCode::WrongPassword as i32 };
        assert_eq!(hex(&encode(&m)), "1bb4b3b2108042");
    }

    #[test]
    fn set_and_group_match_vendor_bytes() {
        let m = pb::SetParameterMsg {
            header: None,
            offset: None,
            path: "root/Control/dummyDouble".into(),
            value: 1.25f64.to_le_bytes().to_vec(),
        };
        assert_eq!(
            hex(&encode(&m)),
            "b6078da71a18726f6f742f436f6e74726f6c2f64756d6d79446f75626c652208000000000000f43f"
        );
        let m = pb::SetParameterMsg {
            offset: Some(pb::ParameterOffset {
                r#type: pb::OffsetType::OffsetElements as i32,
                offset: 1,
                length: 1,
            }),
            ..m
        };
        assert!(hex(&encode(&m)).starts_with("b6078da71206080110011801"));
        let g = pb::CreateGroupMsg {
            header: None,
            frq_divider: 10,
            alias: "g".into(),
            paths: vec!["root/Logic/state".into()],
        };
        assert_eq!(hex(&encode(&g)), "831bab9e100a1a01672210726f6f742f4c6f6769632f7374617465");
    }

    #[test]
    fn wrong_type_is_a_typed_error() {
        let frame = encode(&pb::GetParameterTreeHashMsg { header: None });
        assert_eq!(hex(&frame), "241b7101");
        let err = decode::<pb::StatusMsg>(&frame).unwrap_err();
        assert!(matches!(err, Error::UnexpectedReply { got: 0x01711b24, .. }));
        assert!(split(&[1, 2]).is_err());
    }
}
