//! Reading and dropping a request body that was refused before a byte of it was read.
//!
//! A refusal decided from the headers alone (rate limit, full backlog, wrong key) leaves the
//! body unread; closing the connection then makes the kernel reset it, and a client that
//! sends the whole body before it reads (a reverse proxy that buffers uploads, many HTTP
//! libraries) loses the answer under the reset: the visitor sees the proxy's 502 page instead
//! of "try again in 20 s". So such a body is read to its end and dropped, within the upload
//! limit and the body deadline, by a bounded number of connections at once.

use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use axum::body::HttpBody;
use bytes::Bytes;
use http::header::{CONNECTION, CONTENT_LENGTH, EXPECT};
use http::{HeaderValue, Version};
use hyper::body::{Frame, Incoming, SizeHint};
use tokio::sync::{Semaphore, oneshot};

/// Bodies being read and dropped at once, service-wide; beyond this a refused connection is
/// closed as before, so a client that keeps sending refused bodies holds only these.
const AT_ONCE: usize = 16;

/// Decides which refused bodies are read and dropped, and how far.
#[derive(Clone)]
pub struct Linger {
    places: Arc<Semaphore>,
    /// Largest body read to its end: the upload limit and the multipart envelope's margin.
    max_bytes: u64,
    deadline: Duration,
}

/// A request body that hands itself back, through `back`, when it is dropped unread.
pub struct Tracked {
    inner: Option<Incoming>,
    polled: bool,
    back: Option<oneshot::Sender<Incoming>>,
}

impl Linger {
    pub fn new(max_upload_bytes: usize, deadline: Duration) -> Linger {
        Linger {
            places: Arc::new(Semaphore::new(AT_ONCE)),
            max_bytes: max_upload_bytes as u64 + 64 * 1024,
            deadline,
        }
    }

    /// Whether a body this request declares would be read to its end when refused unread:
    /// HTTP/1 only (an HTTP/2 stream is reset on its own, the connection lives on), not when
    /// the client waits for `100 Continue` (it sends nothing until asked, which is better
    /// still), and not beyond the upload limit (that is a 413, and the connection closes).
    pub fn wants<B>(&self, req: &http::Request<B>) -> bool {
        if req.version() >= Version::HTTP_2 || req.headers().contains_key(EXPECT) {
            return false;
        }
        match req.headers().get(CONTENT_LENGTH) {
            Some(v) => v
                .to_str()
                .ok()
                .and_then(|v| v.parse::<u64>().ok())
                .is_some_and(|n| n > 0 && n <= self.max_bytes),
            // Chunked: read up to the limit, then give up. Neither header: no body at all.
            None => req.headers().contains_key(http::header::TRANSFER_ENCODING),
        }
    }

    /// Reads `body` to its end and drops it; true when it ended within the limits, so the
    /// connection can carry the answer and another request.
    pub async fn drain(&self, mut body: Incoming) -> bool {
        let Ok(_place) = self.places.try_acquire() else { return false };
        let read = async {
            let mut seen = 0u64;
            while let Some(frame) =
                std::future::poll_fn(|cx| Pin::new(&mut body).poll_frame(cx)).await
            {
                let Ok(frame) = frame else { return false };
                if let Some(data) = frame.data_ref() {
                    seen += data.len() as u64;
                    if seen > self.max_bytes {
                        return false;
                    }
                }
            }
            true
        };
        tokio::time::timeout(self.deadline, read).await.unwrap_or(false)
    }

    /// Serves one request: when the router refused it without reading its body, reads the
    /// body before the answer goes out, or marks the answer `Connection: close` when it
    /// cannot.
    pub async fn serve<S>(
        &self,
        req: http::Request<Incoming>,
        router: S,
    ) -> Result<axum::response::Response, std::convert::Infallible>
    where
        S: tower::Service<
                http::Request<axum::body::Body>,
                Response = axum::response::Response,
                Error = std::convert::Infallible,
            >,
    {
        use tower::ServiceExt;
        if !self.wants(&req) {
            return router.oneshot(req.map(axum::body::Body::new)).await;
        }
        let (tx, rx) = oneshot::channel();
        let req = req.map(|b| {
            axum::body::Body::new(Tracked { inner: Some(b), polled: false, back: Some(tx) })
        });
        let mut resp = router.oneshot(req).await?;
        // The router drops the request before it answers; a body still held after that is
        // someone's to read, not ours.
        let mut rx = rx;
        if let Ok(body) = rx.try_recv()
            && !self.drain(body).await
        {
            resp.headers_mut().insert(CONNECTION, HeaderValue::from_static("close"));
        }
        Ok(resp)
    }
}

impl HttpBody for Tracked {
    type Data = Bytes;
    type Error = hyper::Error;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, hyper::Error>>> {
        let this = self.get_mut();
        this.polled = true;
        match this.inner.as_mut() {
            Some(b) => Pin::new(b).poll_frame(cx),
            None => Poll::Ready(None),
        }
    }

    fn is_end_stream(&self) -> bool {
        self.inner.as_ref().is_none_or(HttpBody::is_end_stream)
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.as_ref().map(HttpBody::size_hint).unwrap_or_else(|| SizeHint::with_exact(0))
    }
}

impl Drop for Tracked {
    fn drop(&mut self) {
        // Only a body nobody began to read: one cut off mid-way (too large, too slow) is
        // already answered by its own limit, and the connection closes.
        if let (false, Some(body), Some(back)) = (self.polled, self.inner.take(), self.back.take())
            && !body.is_end_stream()
        {
            let _ = back.send(body);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_an_http1_body_within_the_limit_that_nobody_waits_on_is_read_when_refused() {
        let l = Linger::new(1000, Duration::from_secs(1));
        let req = |headers: &[(&str, &str)], version: Version| {
            let mut b = http::Request::builder().method("POST").uri("/v1/jobs").version(version);
            for (k, v) in headers {
                b = b.header(*k, *v);
            }
            b.body(()).unwrap()
        };
        let h1 = Version::HTTP_11;
        assert!(l.wants(&req(&[("content-length", "1000")], h1)));
        assert!(l.wants(&req(&[("content-length", "60000")], h1)), "the multipart margin");
        assert!(!l.wants(&req(&[("content-length", "70000")], h1)), "a 413 closes");
        assert!(!l.wants(&req(&[("content-length", "0")], h1)));
        assert!(!l.wants(&req(&[("content-length", "x")], h1)));
        assert!(!l.wants(&req(&[], h1)), "no body");
        assert!(l.wants(&req(&[("transfer-encoding", "chunked")], h1)));
        let waits = [("content-length", "10"), ("expect", "100-continue")];
        assert!(!l.wants(&req(&waits, h1)));
        assert!(!l.wants(&req(&[("content-length", "10")], Version::HTTP_2)));
    }
}
