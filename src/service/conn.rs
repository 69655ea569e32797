//! Connection hygiene for both listeners: a cap on open connections, an idle timeout (no
//! request in flight for `idle_timeout_s`, which also closes a connection that never sends
//! one), a limit on how long a response may stay unread by its client, and, for HTTP/1, a
//! header-read timeout and a whole-request timeout.
//!
//! Every accepted stream is wrapped in [`Tracked`], whose reads watch the connection's
//! [`ConnTrack`]: the count of requests in flight (kept by [`TrackLayer`] on gRPC and by the
//! HTTP accept loop, each response body holding an [`Active`] guard until it is dropped) and
//! the responses whose last frame their reader has not taken. When a rule is broken the read
//! fails, and hyper closes the connection.

use std::collections::HashMap;
use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};

/// Connections may exceed the cap by this many; those are served with a one-second idle
/// timeout (and on HTTP only the health routes), so probes still get an answer.
pub const RESERVE_CONNECTIONS: usize = 32;
/// Idle timeout of a connection over the cap.
pub const RESERVE_IDLE: Duration = Duration::from_secs(1);

/// The open connections of one listener and the rules they live by.
#[derive(Debug)]
pub struct Listener {
    pub name: &'static str,
    pub max_connections: usize,
    pub idle: Duration,
    pub unread: Duration,
    open: AtomicUsize,
    /// Connections refused (over cap and reserve) and closed by a rule, for metrics.
    pub refused: AtomicU64,
    pub closed_idle: AtomicU64,
    pub closed_unread: AtomicU64,
}

/// Whether a new connection is served in full, on the reserve, or refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    Full,
    Reserve,
    Refused,
}

impl Listener {
    pub fn new(
        name: &'static str,
        max_connections: usize,
        idle: Duration,
        unread: Duration,
    ) -> Self {
        Listener {
            name,
            max_connections,
            idle,
            unread,
            open: AtomicUsize::new(0),
            refused: AtomicU64::new(0),
            closed_idle: AtomicU64::new(0),
            closed_unread: AtomicU64::new(0),
        }
    }

    /// Connections open now.
    pub fn open(&self) -> usize {
        self.open.load(Ordering::Relaxed)
    }

    /// Takes a slot for a new connection, or says it is refused.
    pub fn admit(self: &Arc<Self>) -> (Admission, Option<Arc<ConnTrack>>) {
        let n = self.open.fetch_add(1, Ordering::SeqCst);
        let admission = if n < self.max_connections {
            Admission::Full
        } else if n < self.max_connections + RESERVE_CONNECTIONS {
            Admission::Reserve
        } else {
            self.open.fetch_sub(1, Ordering::SeqCst);
            self.refused.fetch_add(1, Ordering::Relaxed);
            return (Admission::Refused, None);
        };
        let idle = if admission == Admission::Full {
            self.idle
        } else {
            RESERVE_IDLE
        };
        let track = Arc::new(ConnTrack {
            listener: self.clone(),
            idle,
            active: AtomicUsize::new(0),
            idle_since: Mutex::new(Instant::now()),
            unread_since: Mutex::new(HashMap::new()),
            next_body: AtomicU64::new(0),
        });
        (admission, Some(track))
    }
}

/// One connection's requests in flight and unread responses.
#[derive(Debug)]
pub struct ConnTrack {
    listener: Arc<Listener>,
    idle: Duration,
    active: AtomicUsize,
    idle_since: Mutex<Instant>,
    unread_since: Mutex<HashMap<u64, Instant>>,
    next_body: AtomicU64,
}

impl Drop for ConnTrack {
    fn drop(&mut self) {
        self.listener.open.fetch_sub(1, Ordering::SeqCst);
    }
}

/// Why a connection is closed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Keep,
    Idle,
    Unread,
}

impl ConnTrack {
    /// A request starts: the connection is not idle until its response body is dropped.
    pub fn begin(self: &Arc<Self>) -> Active {
        self.active.fetch_add(1, Ordering::SeqCst);
        Active {
            track: self.clone(),
            id: self.next_body.fetch_add(1, Ordering::Relaxed),
        }
    }

    /// Whether the connection breaks a rule at `now`.
    pub fn verdict(&self, now: Instant) -> Verdict {
        let unread = self.listener.unread;
        if self
            .unread_since
            .lock()
            .map(|m| m.values().any(|&t| now.duration_since(t) >= unread))
            .unwrap_or(false)
        {
            return Verdict::Unread;
        }
        if self.active.load(Ordering::SeqCst) == 0
            && self
                .idle_since
                .lock()
                .map(|t| now.duration_since(*t) >= self.idle)
                .unwrap_or(false)
        {
            return Verdict::Idle;
        }
        Verdict::Keep
    }

    /// How often the reader re-checks the rules.
    fn check_every(&self) -> Duration {
        self.idle
            .min(self.listener.unread)
            .min(Duration::from_secs(1))
    }
}

/// Held by a request (then by its response body) while it is in flight.
#[derive(Debug)]
pub struct Active {
    track: Arc<ConnTrack>,
    id: u64,
}

impl Active {
    /// A frame was handed to the reader: from now on, until the next poll, it is unread.
    fn frame_given(&self) {
        if let Ok(mut m) = self.track.unread_since.lock() {
            m.insert(self.id, Instant::now());
        }
    }
    /// The reader asks for more.
    fn polled(&self) {
        if let Ok(mut m) = self.track.unread_since.lock() {
            m.remove(&self.id);
        }
    }
}

impl Drop for Active {
    fn drop(&mut self) {
        self.polled();
        if self.track.active.fetch_sub(1, Ordering::SeqCst) == 1
            && let Ok(mut t) = self.track.idle_since.lock()
        {
            *t = Instant::now();
        }
    }
}

/// An accepted stream whose reads enforce its connection's rules.
pub struct Tracked<T> {
    inner: T,
    track: Arc<ConnTrack>,
    timer: Pin<Box<tokio::time::Sleep>>,
}

impl<T> Tracked<T> {
    pub fn new(inner: T, track: Arc<ConnTrack>) -> Self {
        let timer = Box::pin(tokio::time::sleep(track.check_every()));
        Tracked {
            inner,
            track,
            timer,
        }
    }

    pub fn track(&self) -> &Arc<ConnTrack> {
        &self.track
    }
}

impl<T: AsyncRead + Unpin> AsyncRead for Tracked<T> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = &mut *self;
        if let Poll::Ready(r) = Pin::new(&mut this.inner).poll_read(cx, buf) {
            return Poll::Ready(r);
        }
        while this.timer.as_mut().poll(cx).is_ready() {
            let now = Instant::now();
            let l = &this.track.listener;
            match this.track.verdict(now) {
                Verdict::Keep => {
                    let next = tokio::time::Instant::from_std(now + this.track.check_every());
                    this.timer.as_mut().reset(next);
                }
                Verdict::Idle => {
                    l.closed_idle.fetch_add(1, Ordering::Relaxed);
                    return Poll::Ready(Err(io::Error::new(
                        io::ErrorKind::TimedOut,
                        format!(
                            "{}: no request for {:?} (idle timeout)",
                            l.name, this.track.idle
                        ),
                    )));
                }
                Verdict::Unread => {
                    l.closed_unread.fetch_add(1, Ordering::Relaxed);
                    return Poll::Ready(Err(io::Error::new(
                        io::ErrorKind::TimedOut,
                        format!("{}: a response left unread for {:?}", l.name, l.unread),
                    )));
                }
            }
        }
        Poll::Pending
    }
}

impl<T: AsyncWrite + Unpin> AsyncWrite for Tracked<T> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write(cx, buf)
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write_vectored(cx, bufs)
    }
    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }
}

/// What a gRPC request learns of its connection: the peer and the connection's tracker.
#[derive(Debug, Clone)]
pub struct TrackInfo {
    pub remote_addr: Option<std::net::SocketAddr>,
    pub track: Arc<ConnTrack>,
}

impl tonic::transport::server::Connected for Tracked<tokio::net::TcpStream> {
    type ConnectInfo = TrackInfo;
    fn connect_info(&self) -> TrackInfo {
        TrackInfo {
            remote_addr: self.inner.peer_addr().ok(),
            track: self.track.clone(),
        }
    }
}

/// A response body that keeps its request in flight until dropped and tells the tracker
/// whether its reader keeps up.
pub struct TrackedBody<B> {
    inner: Pin<Box<B>>,
    active: Option<Active>,
}

impl<B> TrackedBody<B> {
    pub fn new(inner: B, active: Option<Active>) -> Self {
        TrackedBody {
            inner: Box::pin(inner),
            active,
        }
    }
}

impl<B: http_body::Body> http_body::Body for TrackedBody<B> {
    type Data = B::Data;
    type Error = B::Error;
    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<B::Data>, B::Error>>> {
        if let Some(a) = &self.active {
            a.polled();
        }
        let r = self.inner.as_mut().poll_frame(cx);
        match &r {
            Poll::Ready(Some(Ok(_))) => {
                if let Some(a) = &self.active {
                    a.frame_given();
                }
            }
            Poll::Ready(None) | Poll::Ready(Some(Err(_))) => {
                self.active = None;
            }
            Poll::Pending => {}
        }
        r
    }
    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }
    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}

/// The tower layer that counts gRPC requests in flight on their connection.
#[derive(Debug, Clone, Copy, Default)]
pub struct TrackLayer;

impl<S> tower::Layer<S> for TrackLayer {
    type Service = TrackService<S>;
    fn layer(&self, inner: S) -> TrackService<S> {
        TrackService { inner }
    }
}

/// See [`TrackLayer`].
#[derive(Debug, Clone)]
pub struct TrackService<S> {
    inner: S,
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

impl<S, ReqBody, ResBody> tower::Service<http::Request<ReqBody>> for TrackService<S>
where
    S: tower::Service<http::Request<ReqBody>, Response = http::Response<ResBody>>,
    S::Future: Send + 'static,
{
    type Response = http::Response<TrackedBody<ResBody>>;
    type Error = S::Error;
    type Future = BoxFuture<Result<Self::Response, S::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), S::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<ReqBody>) -> Self::Future {
        let ext = req.extensions();
        let track = ext.get::<TrackInfo>().map(|i| i.track.clone()).or_else(|| {
            ext.get::<tonic::transport::server::TlsConnectInfo<TrackInfo>>()
                .map(|i| i.get_ref().track.clone())
        });
        let active = track.map(|t| t.begin());
        let fut = self.inner.call(req);
        Box::pin(async move {
            let resp = fut.await?;
            Ok(resp.map(|b| TrackedBody::new(b, active)))
        })
    }
}

/// HTTP timeouts beyond the connection rules.
#[derive(Debug, Clone, Copy)]
pub struct HttpTimeouts {
    pub header_read: Duration,
    pub request: Duration,
}

/// Serves `app` on `listener` until `stop`: each connection tracked (cap, idle, unread), its
/// header read within `timeouts.header_read`, each request answered within
/// `timeouts.request` (else 408 with the JSON error); connections over the cap get
/// `reserve_app` (the health routes). On `stop` the listener closes, every connection is
/// asked to finish gracefully, and the call returns once they have (at most 5 s later).
pub async fn serve_http<L>(
    mut listener: L,
    rules: Arc<Listener>,
    app: axum::Router,
    reserve_app: axum::Router,
    timeouts: HttpTimeouts,
    stop: tokio_util::sync::CancellationToken,
) where
    L: axum::serve::Listener,
{
    use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
    loop {
        let (io, _addr) = tokio::select! {
            _ = stop.cancelled() => break,
            a = listener.accept() => a,
        };
        let (admission, track) = rules.admit();
        let Some(track) = track else {
            drop(io);
            continue;
        };
        let router = if admission == Admission::Full {
            app.clone()
        } else {
            reserve_app.clone()
        };
        let conn_track = track.clone();
        let request_timeout = timeouts.request;
        let svc = tower::service_fn(move |req: http::Request<hyper::body::Incoming>| {
            let active = conn_track.begin();
            let router = router.clone();
            async move {
                use tower::ServiceExt;
                let req = req.map(axum::body::Body::new);
                let resp = match tokio::time::timeout(request_timeout, router.oneshot(req)).await {
                    Ok(r) => r.unwrap_or_else(|e| match e {}),
                    Err(_) => request_timed_out(request_timeout),
                };
                Ok::<_, std::convert::Infallible>(
                    resp.map(|b| axum::body::Body::new(TrackedBody::new(b, Some(active)))),
                )
            }
        });
        let io = TokioIo::new(Tracked::new(io, track));
        let stop = stop.clone();
        let header_read = timeouts.header_read;
        tokio::spawn(async move {
            let mut builder = hyper_util::server::conn::auto::Builder::new(TokioExecutor::new());
            builder
                .http1()
                .timer(TokioTimer::new())
                .header_read_timeout(header_read);
            builder.http2().timer(TokioTimer::new());
            let conn = builder.serve_connection_with_upgrades(
                io,
                hyper_util::service::TowerToHyperService::new(svc),
            );
            let mut conn = std::pin::pin!(conn);
            tokio::select! {
                _ = conn.as_mut() => return,
                _ = stop.cancelled() => conn.as_mut().graceful_shutdown(),
            }
            let _ = tokio::time::timeout(Duration::from_secs(5), conn).await;
        });
    }
    let t = Instant::now();
    while rules.open() > 0 && t.elapsed() < Duration::from_secs(5) {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The 408 answer of a request that outlived `request_timeout_s`.
fn request_timed_out(limit: Duration) -> axum::response::Response {
    use axum::response::IntoResponse;
    let body = serde_json::json!({
        "error": format!(
            "the request did not complete within {:.1} s (request_timeout_s); a body sent too slowly is cut off here",
            limit.as_secs_f64()
        ),
        "code": "DeadlineExceeded",
        "reason": "CANCELLED",
        "field": null,
    });
    (
        http::StatusCode::REQUEST_TIMEOUT,
        [(http::header::CONTENT_TYPE, "application/json")],
        format!("{body:#}\n"),
    )
        .into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cap_admits_then_reserves_then_refuses() {
        let l = Arc::new(Listener::new(
            "test",
            2,
            Duration::from_secs(60),
            Duration::from_secs(10),
        ));
        let mut held = Vec::new();
        for _ in 0..2 {
            let (a, t) = l.admit();
            assert_eq!(a, Admission::Full);
            held.push(t.unwrap());
        }
        for _ in 0..RESERVE_CONNECTIONS {
            let (a, t) = l.admit();
            assert_eq!(a, Admission::Reserve);
            held.push(t.unwrap());
        }
        assert_eq!(l.admit().0, Admission::Refused);
        assert_eq!(l.open(), 2 + RESERVE_CONNECTIONS);
        held.clear();
        assert_eq!(l.open(), 0);
        assert_eq!(l.admit().0, Admission::Full);
    }

    #[test]
    fn idle_and_unread_verdicts() {
        let l = Arc::new(Listener::new(
            "test",
            4,
            Duration::from_millis(50),
            Duration::from_millis(80),
        ));
        let (_, t) = l.admit();
        let t = t.unwrap();
        let now = Instant::now();
        assert_eq!(t.verdict(now), Verdict::Keep);
        assert_eq!(t.verdict(now + Duration::from_millis(60)), Verdict::Idle);
        // A request in flight is never idle; a frame left unread is.
        let a = t.begin();
        assert_eq!(t.verdict(now + Duration::from_millis(60)), Verdict::Keep);
        a.frame_given();
        assert_eq!(
            t.verdict(Instant::now() + Duration::from_millis(90)),
            Verdict::Unread
        );
        a.polled();
        assert_eq!(
            t.verdict(Instant::now() + Duration::from_millis(40)),
            Verdict::Keep
        );
        drop(a);
        assert_eq!(
            t.verdict(Instant::now() + Duration::from_millis(60)),
            Verdict::Idle
        );
    }
}
