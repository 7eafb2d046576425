//! Parameter values: the elements of a parameter packed back to back, little-endian.

use crate::pb::ParameterInfo;

/// The element type of a parameter (the tree's `data_type`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    Bool,
    F32,
    F64,
    Char,
    String,
    Bytes,
    UserType,
}

impl DataType {
    pub fn from_tag(tag: u32) -> Option<Self> {
        Some(match tag {
            1 => Self::I8,
            2 => Self::U8,
            3 => Self::I16,
            4 => Self::U16,
            5 => Self::I32,
            6 => Self::U32,
            7 => Self::I64,
            8 => Self::U64,
            9 => Self::Bool,
            0x101 => Self::F32,
            0x102 => Self::F64,
            0x201 => Self::Char,
            0x202 => Self::String,
            0x499 => Self::Bytes,
            0x500 => Self::UserType,
            _ => return None,
        })
    }

    pub fn tag(self) -> u32 {
        match self {
            Self::I8 => 1,
            Self::U8 => 2,
            Self::I16 => 3,
            Self::U16 => 4,
            Self::I32 => 5,
            Self::U32 => 6,
            Self::I64 => 7,
            Self::U64 => 8,
            Self::Bool => 9,
            Self::F32 => 0x101,
            Self::F64 => 0x102,
            Self::Char => 0x201,
            Self::String => 0x202,
            Self::Bytes => 0x499,
            Self::UserType => 0x500,
        }
    }

    /// Bytes per element for fixed-size numeric types.
    pub fn element_size(self) -> Option<usize> {
        Some(match self {
            Self::I8 | Self::U8 | Self::Bool => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::I64 | Self::U64 | Self::F64 => 8,
            Self::Char | Self::String | Self::Bytes | Self::UserType => return None,
        })
    }
}

/// A typed parameter value; scalars are one-element vectors.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    I8(Vec<i8>),
    U8(Vec<u8>),
    I16(Vec<i16>),
    U16(Vec<u16>),
    I32(Vec<i32>),
    U32(Vec<u32>),
    I64(Vec<i64>),
    U64(Vec<u64>),
    Bool(Vec<bool>),
    F32(Vec<f32>),
    F64(Vec<f64>),
    String(String),
    /// CHAR, BYTES and USER_TYPE: raw bytes both ways.
    Raw(Vec<u8>),
}

macro_rules! from_scalar {
    ($t:ty, $v:ident) => {
        impl From<$t> for Value {
            fn from(x: $t) -> Self {
                Value::$v(vec![x])
            }
        }
        impl From<Vec<$t>> for Value {
            fn from(x: Vec<$t>) -> Self {
                Value::$v(x)
            }
        }
        impl From<&[$t]> for Value {
            fn from(x: &[$t]) -> Self {
                Value::$v(x.to_vec())
            }
        }
        impl<const N: usize> From<[$t; N]> for Value {
            fn from(x: [$t; N]) -> Self {
                Value::$v(x.to_vec())
            }
        }
    };
}
from_scalar!(i8, I8);
from_scalar!(u8, U8);
from_scalar!(i16, I16);
from_scalar!(u16, U16);
from_scalar!(i32, I32);
from_scalar!(u32, U32);
from_scalar!(i64, I64);
from_scalar!(u64, U64);
from_scalar!(bool, Bool);
from_scalar!(f32, F32);
from_scalar!(f64, F64);

impl From<&str> for Value {
    fn from(s: &str) -> Self {
        Value::String(s.to_string())
    }
}
impl From<String> for Value {
    fn from(s: String) -> Self {
        Value::String(s)
    }
}

/// Why a value could not be encoded or decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ValueError {
    #[error("unknown data type tag {0:#x}")]
    UnknownType(u32),
    #[error("{len} bytes is not a whole number of {size}-byte elements")]
    Ragged { len: usize, size: usize },
    #[error("element {index} ({value}) does not fit {ty:?}")]
    OutOfRange { index: usize, value: String, ty: DataType },
    #[error("{got} elements given, the parameter has {max}")]
    TooMany { got: usize, max: usize },
    #[error("text can only be written to STRING parameters, not {0:?}")]
    NotText(DataType),
    #[error("a {0:?} value cannot be written to a {1:?} parameter")]
    Mismatch(&'static str, DataType),
}

impl Value {
    /// Number of elements (bytes for text and raw values).
    pub fn len(&self) -> usize {
        match self {
            Value::I8(v) => v.len(),
            Value::U8(v) => v.len(),
            Value::I16(v) => v.len(),
            Value::U16(v) => v.len(),
            Value::I32(v) => v.len(),
            Value::U32(v) => v.len(),
            Value::I64(v) => v.len(),
            Value::U64(v) => v.len(),
            Value::Bool(v) => v.len(),
            Value::F32(v) => v.len(),
            Value::F64(v) => v.len(),
            Value::String(s) => s.len(),
            Value::Raw(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Numeric elements as f64 (integers above 2^53 lose precision); None for text and raw.
    pub fn as_f64s(&self) -> Option<Vec<f64>> {
        Some(match self {
            Value::I8(v) => v.iter().map(|&x| x as f64).collect(),
            Value::U8(v) => v.iter().map(|&x| x as f64).collect(),
            Value::I16(v) => v.iter().map(|&x| x as f64).collect(),
            Value::U16(v) => v.iter().map(|&x| x as f64).collect(),
            Value::I32(v) => v.iter().map(|&x| x as f64).collect(),
            Value::U32(v) => v.iter().map(|&x| x as f64).collect(),
            Value::I64(v) => v.iter().map(|&x| x as f64).collect(),
            Value::U64(v) => v.iter().map(|&x| x as f64).collect(),
            Value::Bool(v) => v.iter().map(|&x| f64::from(u8::from(x))).collect(),
            Value::F32(v) => v.iter().map(|&x| f64::from(x)).collect(),
            Value::F64(v) => v.clone(),
            Value::String(_) | Value::Raw(_) => return None,
        })
    }

    /// First element as i64, when it is an integer or bool.
    pub fn as_i64(&self) -> Option<i64> {
        match self {
            Value::I8(v) => v.first().map(|&x| x.into()),
            Value::U8(v) => v.first().map(|&x| x.into()),
            Value::I16(v) => v.first().map(|&x| x.into()),
            Value::U16(v) => v.first().map(|&x| x.into()),
            Value::I32(v) => v.first().map(|&x| x.into()),
            Value::U32(v) => v.first().map(|&x| x.into()),
            Value::I64(v) => v.first().copied(),
            Value::U64(v) => v.first().and_then(|&x| i64::try_from(x).ok()),
            Value::Bool(v) => v.first().map(|&x| x.into()),
            _ => None,
        }
    }

    /// Decodes raw bytes of a parameter of type `ty`.
    pub fn decode(ty: DataType, bytes: &[u8]) -> Result<Value, ValueError> {
        fn chunks<const N: usize, T>(
            b: &[u8],
            f: impl Fn([u8; N]) -> T,
        ) -> Result<Vec<T>, ValueError> {
            if !b.len().is_multiple_of(N) {
                return Err(ValueError::Ragged { len: b.len(), size: N });
            }
            Ok(b.chunks_exact(N).map(|c| f(c.try_into().expect("chunk of N"))).collect())
        }
        Ok(match ty {
            DataType::I8 => Value::I8(chunks(bytes, i8::from_le_bytes)?),
            DataType::U8 => Value::U8(bytes.to_vec()),
            DataType::I16 => Value::I16(chunks(bytes, i16::from_le_bytes)?),
            DataType::U16 => Value::U16(chunks(bytes, u16::from_le_bytes)?),
            DataType::I32 => Value::I32(chunks(bytes, i32::from_le_bytes)?),
            DataType::U32 => Value::U32(chunks(bytes, u32::from_le_bytes)?),
            DataType::I64 => Value::I64(chunks(bytes, i64::from_le_bytes)?),
            DataType::U64 => Value::U64(chunks(bytes, u64::from_le_bytes)?),
            DataType::Bool => Value::Bool(bytes.iter().map(|&b| b != 0).collect()),
            DataType::F32 => Value::F32(chunks(bytes, f32::from_le_bytes)?),
            DataType::F64 => Value::F64(chunks(bytes, f64::from_le_bytes)?),
            DataType::String => {
                let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
                Value::String(String::from_utf8_lossy(&bytes[..end]).into_owned())
            }
            DataType::Char | DataType::Bytes | DataType::UserType => Value::Raw(bytes.to_vec()),
        })
    }

    /// Decodes a value using the tree's description of the parameter.
    pub fn decode_for(info: &ParameterInfo, bytes: &[u8]) -> Result<Value, ValueError> {
        let ty =
            DataType::from_tag(info.data_type).ok_or(ValueError::UnknownType(info.data_type))?;
        Value::decode(ty, bytes)
    }

    /// Encodes for a parameter of type `ty`, converting numbers exactly (an integer parameter
    /// takes only integral values in range; a float parameter takes any number).
    pub fn encode(&self, ty: DataType) -> Result<Vec<u8>, ValueError> {
        match (self, ty) {
            (Value::String(s), DataType::String) => {
                let mut b = s.as_bytes().to_vec();
                b.push(0);
                return Ok(b);
            }
            (Value::String(_), other) => return Err(ValueError::NotText(other)),
            (Value::Raw(b), DataType::Char | DataType::Bytes | DataType::UserType) => {
                return Ok(b.clone());
            }
            (Value::Raw(_), other) => return Err(ValueError::Mismatch("raw", other)),
            (_, DataType::String) => return Err(ValueError::Mismatch("numeric", DataType::String)),
            (_, DataType::Char | DataType::Bytes | DataType::UserType) => {
                if let Value::U8(b) = self {
                    return Ok(b.clone());
                }
                return Err(ValueError::Mismatch("numeric", ty));
            }
            _ => {}
        }
        let elems = self.numeric_elements();
        let mut out = Vec::with_capacity(elems.len() * ty.element_size().unwrap_or(1));
        for (index, e) in elems.into_iter().enumerate() {
            let range = |value: String| ValueError::OutOfRange { index, value, ty };
            match ty {
                DataType::F32 => out.extend_from_slice(&(e.as_f64() as f32).to_le_bytes()),
                DataType::F64 => out.extend_from_slice(&e.as_f64().to_le_bytes()),
                DataType::Bool => {
                    let i = e.as_int().ok_or_else(|| range(e.to_string()))?;
                    if !(0..=1).contains(&i) {
                        return Err(range(e.to_string()));
                    }
                    out.push(i as u8);
                }
                _ => {
                    let i = e.as_int().ok_or_else(|| range(e.to_string()))?;
                    macro_rules! put {
                        ($t:ty) => {
                            out.extend_from_slice(
                                &<$t>::try_from(i).map_err(|_| range(e.to_string()))?.to_le_bytes(),
                            )
                        };
                    }
                    match ty {
                        DataType::I8 => put!(i8),
                        DataType::U8 => put!(u8),
                        DataType::I16 => put!(i16),
                        DataType::U16 => put!(u16),
                        DataType::I32 => put!(i32),
                        DataType::U32 => put!(u32),
                        DataType::I64 => put!(i64),
                        DataType::U64 => put!(u64),
                        _ => unreachable!("non-integer types handled above"),
                    }
                }
            }
        }
        Ok(out)
    }

    /// Encodes for the parameter described by `info`, refusing more elements than it has.
    pub fn encode_for(&self, info: &ParameterInfo) -> Result<Vec<u8>, ValueError> {
        let ty =
            DataType::from_tag(info.data_type).ok_or(ValueError::UnknownType(info.data_type))?;
        if ty.element_size().is_some() && self.len() > info.number_of_elements as usize {
            return Err(ValueError::TooMany {
                got: self.len(),
                max: info.number_of_elements as usize,
            });
        }
        self.encode(ty)
    }

    fn numeric_elements(&self) -> Vec<Num> {
        match self {
            Value::I8(v) => v.iter().map(|&x| Num::I(x.into())).collect(),
            Value::U8(v) => v.iter().map(|&x| Num::I(x.into())).collect(),
            Value::I16(v) => v.iter().map(|&x| Num::I(x.into())).collect(),
            Value::U16(v) => v.iter().map(|&x| Num::I(x.into())).collect(),
            Value::I32(v) => v.iter().map(|&x| Num::I(x.into())).collect(),
            Value::U32(v) => v.iter().map(|&x| Num::I(x.into())).collect(),
            Value::I64(v) => v.iter().map(|&x| Num::I(x.into())).collect(),
            Value::U64(v) => v.iter().map(|&x| Num::I(x.into())).collect(),
            Value::Bool(v) => v.iter().map(|&x| Num::I(x.into())).collect(),
            Value::F32(v) => v.iter().map(|&x| Num::F(x.into())).collect(),
            Value::F64(v) => v.iter().map(|&x| Num::F(x)).collect(),
            Value::String(_) | Value::Raw(_) => Vec::new(),
        }
    }
}

#[derive(Clone, Copy)]
enum Num {
    I(i128),
    F(f64),
}

impl Num {
    fn as_f64(self) -> f64 {
        match self {
            Num::I(i) => i as f64,
            Num::F(f) => f,
        }
    }
    fn as_int(self) -> Option<i128> {
        match self {
            Num::I(i) => Some(i),
            Num::F(f) if f.is_finite() && f.fract() == 0.0 && f.abs() < 1.8e19 => Some(f as i128),
            Num::F(_) => None,
        }
    }
}

impl std::fmt::Display for Num {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Num::I(i) => write!(f, "{i}"),
            Num::F(x) => write!(f, "{x}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_conversions() {
        let b = Value::from([0.5f64, -1.0]).encode(DataType::F64).unwrap();
        assert_eq!(Value::decode(DataType::F64, &b).unwrap(), Value::F64(vec![0.5, -1.0]));
        assert_eq!(Value::from(4i32).encode(DataType::I32).unwrap(), vec![4, 0, 0, 0]);
        assert_eq!(Value::from(2.0f64).encode(DataType::I32).unwrap(), vec![2, 0, 0, 0]);
        assert!(Value::from(2.5f64).encode(DataType::I32).is_err());
        assert!(Value::from(300i32).encode(DataType::U8).is_err());
        assert_eq!(Value::from(true).encode(DataType::Bool).unwrap(), vec![1]);
        assert_eq!(Value::from("ab").encode(DataType::String).unwrap(), b"ab\0".to_vec());
        assert_eq!(Value::decode(DataType::String, b"ab\0zz").unwrap(), Value::String("ab".into()));
        assert!(Value::from("1").encode(DataType::F64).is_err());
        assert!(matches!(Value::decode(DataType::F64, &[0; 7]), Err(ValueError::Ragged { .. })));
    }
}
