//! Bearer-token check for every gRPC call (RobotAgent, health and reflection alike).
//!
//! Policy: a missing token and a wrong token are both `UNAUTHENTICATED`. There is one shared
//! secret per agent, so a caller with the wrong one has not proven who it is; there is no
//! authenticated-but-not-allowed case that `PERMISSION_DENIED` would describe. The messages
//! differ ("missing" / "invalid") so an operator can tell a forgotten flag from a stale token.

use std::sync::Arc;

use tonic::service::Interceptor;
use tonic::{Request, Status};

/// Tonic interceptor; with no token configured every call passes.
#[derive(Clone, Debug, Default)]
pub struct BearerAuth {
    token: Option<Arc<[u8]>>,
}

impl BearerAuth {
    /// `None` (or an empty token) disables the check.
    pub fn new(token: Option<&str>) -> Self {
        BearerAuth { token: token.filter(|t| !t.is_empty()).map(|t| Arc::from(t.as_bytes())) }
    }

    pub fn enabled(&self) -> bool {
        self.token.is_some()
    }

    /// Checks the value of an `authorization` header.
    pub fn check(&self, header: Option<&[u8]>) -> Result<(), Status> {
        let Some(expected) = &self.token else { return Ok(()) };
        let Some(value) = header else {
            return Err(Status::unauthenticated(
                "missing bearer token: send `authorization: Bearer <token>`",
            ));
        };
        let given = parse_bearer(value).ok_or_else(|| {
            Status::unauthenticated("malformed authorization: expected `Bearer <token>`")
        })?;
        if constant_time_eq(expected, given) {
            Ok(())
        } else {
            Err(Status::unauthenticated("invalid bearer token"))
        }
    }
}

impl Interceptor for BearerAuth {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        self.check(request.metadata().get("authorization").map(|v| v.as_bytes()))?;
        Ok(request)
    }
}

fn parse_bearer(value: &[u8]) -> Option<&[u8]> {
    let value = value.trim_ascii();
    let (scheme, rest) = value.split_at_checked(6)?;
    if !scheme.eq_ignore_ascii_case(b"bearer") || !rest.first()?.is_ascii_whitespace() {
        return None;
    }
    let token = rest.trim_ascii();
    (!token.is_empty()).then_some(token)
}

/// Compares in time that depends only on the expected token's length, so response timing
/// does not reveal how many leading bytes of a guess were right.
pub fn constant_time_eq(expected: &[u8], given: &[u8]) -> bool {
    let mut diff = (expected.len() != given.len()) as u8;
    for (i, e) in expected.iter().enumerate() {
        let g = given.get(i).copied().unwrap_or(!*e);
        diff |= std::hint::black_box(e ^ g);
    }
    diff == 0
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::Code;

    #[test]
    fn no_token_configured_lets_everything_through() {
        let a = BearerAuth::new(None);
        assert!(!a.enabled());
        assert!(a.check(None).is_ok());
        assert!(BearerAuth::new(Some("")).check(None).is_ok());
    }

    #[test]
    fn token_is_required_and_compared() {
        let a = BearerAuth::new(Some("s3cret"));
        assert_eq!(a.check(None).unwrap_err().code(), Code::Unauthenticated);
        assert!(a.check(None).unwrap_err().message().contains("missing"));
        assert!(a.check(Some(b"Bearer s3cret")).is_ok());
        assert!(a.check(Some(b"bearer   s3cret ")).is_ok());
        for bad in [
            &b"Bearer s3cre"[..],
            b"Bearer s3cret2",
            b"Bearer S3cret",
            b"s3cret",
            b"Basic s3cret",
            b"Bearer ",
        ] {
            let e = a.check(Some(bad)).unwrap_err();
            assert_eq!(e.code(), Code::Unauthenticated, "{:?}", String::from_utf8_lossy(bad));
        }
    }

    #[test]
    fn constant_time_eq_is_plain_equality() {
        assert!(constant_time_eq(b"abc", b"abc"));
        assert!(!constant_time_eq(b"abc", b"abd"));
        assert!(!constant_time_eq(b"abc", b"ab"));
        assert!(!constant_time_eq(b"abc", b"abcd"));
        assert!(!constant_time_eq(b"", b"a"));
        assert!(constant_time_eq(b"", b""));
    }
}
