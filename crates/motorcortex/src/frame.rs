//! Published group frames: 3-byte group id, protocol byte, then the parameters either after one
//! shared timestamp (protocol 1) or each behind its own timestamp (protocol 0).

use crate::error::{Error, Result};
use crate::pb::GroupParameterInfo;
use crate::value::Value;

/// Seconds and nanoseconds as the controller stamps them (clock base unknown).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default)]
pub struct Timespec {
    pub sec: u64,
    pub nsec: u64,
}

impl Timespec {
    fn read(b: &[u8]) -> Self {
        Self {
            sec: u64::from_le_bytes(b[0..8].try_into().expect("8 bytes")),
            nsec: u64::from_le_bytes(b[8..16].try_into().expect("8 bytes")),
        }
    }
    pub fn write(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.sec.to_le_bytes());
        out.extend_from_slice(&self.nsec.to_le_bytes());
    }
    pub fn as_secs_f64(&self) -> f64 {
        self.sec as f64 + self.nsec as f64 * 1e-9
    }
}

/// One decoded frame; `values[i]` belongs to the i-th path of the group.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub group_id: u32,
    pub protocol: u8,
    /// Per parameter; all equal for protocol 1.
    pub timestamps: Vec<Timespec>,
    pub values: Vec<Value>,
}

impl Frame {
    pub fn timestamp(&self) -> Timespec {
        self.timestamps.first().copied().unwrap_or_default()
    }
}

/// The group id of a raw frame (first three bytes, little-endian).
pub fn group_id(raw: &[u8]) -> Option<u32> {
    (raw.len() >= 4).then(|| u32::from_le_bytes([raw[0], raw[1], raw[2], 0]))
}

/// Decodes a frame with the layout the controller returned when the group was created.
pub fn decode(raw: &[u8], layout: &[GroupParameterInfo]) -> Result<Frame> {
    let group_id =
        group_id(raw).ok_or_else(|| Error::Protocol("frame shorter than 4 bytes".into()))?;
    let protocol = raw[3];
    let payload = &raw[4..];
    let bad = |why: String| Error::Protocol(format!("frame of group {group_id}: {why}"));
    let (shared, base) = match protocol {
        1 => {
            if payload.len() < 16 {
                return Err(bad("no timestamp".into()));
            }
            (Some(Timespec::read(&payload[..16])), 16usize)
        }
        0 => (None, 0usize),
        p => return Err(bad(format!("unknown protocol {p}"))),
    };
    let mut values = Vec::with_capacity(layout.len());
    let mut timestamps = Vec::with_capacity(layout.len());
    for (i, p) in layout.iter().enumerate() {
        let start = base + p.offset as usize;
        let mut end = start + p.size as usize;
        let last = i + 1 == layout.len();
        if end > payload.len() {
            // Only the last parameter may be shorter (variable size).
            if last && start <= payload.len() {
                end = payload.len();
            } else {
                return Err(bad(format!(
                    "parameter {i} at {start}..{end} beyond {} bytes",
                    payload.len()
                )));
            }
        }
        let mut bytes = &payload[start..end];
        let ts = match shared {
            Some(t) => t,
            None => {
                if bytes.len() < 16 {
                    return Err(bad(format!("parameter {i} has no timestamp")));
                }
                let t = Timespec::read(&bytes[..16]);
                bytes = &bytes[16..];
                t
            }
        };
        let info = &p.info;
        if let Some(size) =
            crate::value::DataType::from_tag(info.data_type).and_then(|t| t.element_size())
        {
            bytes = &bytes[..bytes.len() - bytes.len() % size];
        }
        let v = Value::decode_for(info, bytes).map_err(|e| bad(format!("parameter {i}: {e}")))?;
        values.push(v);
        timestamps.push(ts);
    }
    Ok(Frame { group_id, protocol, timestamps, values })
}

/// Builds a frame (used by peers and tests): `values` are already-encoded parameter bytes.
pub fn encode(group_id: u32, protocol: u8, ts: Timespec, values: &[&[u8]]) -> Vec<u8> {
    let mut out = Vec::with_capacity(20 + values.iter().map(|v| v.len() + 16).sum::<usize>());
    out.extend_from_slice(&group_id.to_le_bytes()[..3]);
    out.push(protocol);
    if protocol == 1 {
        ts.write(&mut out);
    }
    for v in values {
        if protocol == 0 {
            ts.write(&mut out);
        }
        out.extend_from_slice(v);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pb::ParameterInfo;

    fn layout(offset: u32, size: u32) -> Vec<GroupParameterInfo> {
        vec![GroupParameterInfo {
            index: 0,
            offset,
            size,
            info: ParameterInfo {
                data_type: 5,
                data_size: 4,
                number_of_elements: 1,
                path: "root/x".into(),
                ..Default::default()
            },
            status: 0,
        }]
    }

    #[test]
    fn vendor_golden_frame_protocol_1() {
        let raw = hex::decode("0100000100f153650000000005000000000000000400000000").unwrap();
        let raw = &raw[..raw.len() - 1];
        let f = decode(raw, &layout(0, 4)).unwrap();
        assert_eq!(f.values, vec![Value::I32(vec![4])]);
        assert_eq!(f.timestamp(), Timespec { sec: 1_700_000_000, nsec: 5 });
        assert_eq!(encode(1, 1, f.timestamp(), &[&4i32.to_le_bytes()]), raw);
    }

    #[test]
    fn protocol_0_has_per_parameter_timestamps() {
        let ts = Timespec { sec: 1_700_000_000, nsec: 5 };
        let raw = encode(1, 0, ts, &[&4i32.to_le_bytes()]);
        let f = decode(&raw, &layout(0, 20)).unwrap();
        assert_eq!(
            (f.protocol, f.values[0].clone(), f.timestamps[0]),
            (0, Value::I32(vec![4]), ts)
        );
        assert!(decode(&raw[..10], &layout(0, 20)).is_err());
        assert!(decode(&[1, 0, 0, 9, 0], &layout(0, 4)).is_err());
    }
}
