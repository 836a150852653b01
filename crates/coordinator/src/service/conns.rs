//! Connections: every one the farm's listeners accept (gRPC and the live view) is
//! registered here until it closes, so that no stranger can exhaust the descriptors or
//! queue honest callers behind a flood. This is before tokens and TLS: it holds for anyone
//! who can reach the port.
//!
//! - A connection must *greet* within [`GREETING`]: the HTTP/2 preface on plaintext gRPC,
//!   the first byte of a TLS ClientHello under TLS (and the whole handshake within
//!   [`HANDSHAKE`]). One that does not is closed. Greetings run in a task each: accepting
//!   never waits for one.
//! - At most `cap` are open. At the cap a new connection is still accepted and the one
//!   least worth keeping is closed: the oldest that has not greeted, else the oldest that
//!   never made a request, else the one idle longest. A connection with a request in
//!   flight (a worker's work stream, a client's watch) is never closed; when every one has
//!   one, the new connection is refused instead.
//! - Accept errors (out of descriptors, say) are waited out with a backoff, never retried
//!   in a busy loop.
//!
//! Closing a connection shuts its socket down (`shutdown(2)`) under the table's lock. An
//! entry exists exactly while its socket is open (a [`Socket`] drops its registration
//! before its descriptor), so a descriptor number is never acted on once it may have been
//! reused.

use super::observe::Counted;
use crate::metrics::ServiceMetrics;
use std::collections::BTreeMap;
use std::future::Future;
use std::io;
use std::os::fd::{AsRawFd, RawFd};
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::watch;
use tokio_rustls::TlsAcceptor;
use tonic::codegen::http;

/// Time a new connection has to greet (the HTTP/2 preface, or a TLS ClientHello).
pub const GREETING: Duration = Duration::from_secs(5);
/// Time a TLS handshake may take.
pub const HANDSHAKE: Duration = Duration::from_secs(10);
/// Health watch streams open at once (anyone may open one: probes need no token).
pub const MAX_HEALTH_WATCHES: usize = 64;
/// Descriptors a default `--max-connections` leaves to the rest of the process: the state
/// store, frames being written, scene and frame streams, the live view, the metrics.
pub const RESERVED_DESCRIPTORS: u64 = 256;

const PREFACE: &[u8; 24] = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n";

/// The default cap on open connections: the descriptor limit (`RLIMIT_NOFILE`) less what
/// the rest of the process needs; half of a small limit.
pub fn default_max_connections() -> usize {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes the struct it is given.
    let ok = unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut r) } == 0;
    let limit = if ok { r.rlim_cur } else { 1024 };
    let left = if limit > 2 * RESERVED_DESCRIPTORS {
        limit - RESERVED_DESCRIPTORS
    } else {
        limit / 2
    };
    left.clamp(8, 1 << 20) as usize
}

struct Entry {
    fd: RawFd,
    /// Sent its preface, or finished its TLS handshake.
    greeted: bool,
    /// Requests made (those that count: not health checks) and in flight now.
    requests: u64,
    in_flight: u32,
    /// When it last ended a request, or was opened.
    last: Instant,
    /// Shut down to make room; no longer counted against the cap.
    closing: bool,
}

#[derive(Default)]
struct Table {
    next: u64,
    live: usize,
    open: BTreeMap<u64, Entry>,
}

/// The open connections of one listener, and its cap.
pub struct Conns {
    cap: usize,
    table: Mutex<Table>,
    /// Closed to make room for a newer one, and refused at the cap.
    evicted: AtomicU64,
    refused: AtomicU64,
    /// Closed without greeting in time.
    silent: AtomicU64,
}

/// What the metrics read: open connections, and the counters above.
#[derive(Clone, Copy, Debug, Default)]
pub struct ConnStats {
    pub open: u64,
    pub evicted: u64,
    pub refused: u64,
    pub silent: u64,
}

impl Conns {
    pub fn new(cap: usize) -> Arc<Conns> {
        Arc::new(Conns {
            cap: cap.max(1),
            table: Mutex::default(),
            evicted: AtomicU64::new(0),
            refused: AtomicU64::new(0),
            silent: AtomicU64::new(0),
        })
    }

    fn table(&self) -> MutexGuard<'_, Table> {
        self.table.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn stats(&self) -> ConnStats {
        ConnStats {
            open: self.table().live as u64,
            evicted: self.evicted.load(Ordering::Relaxed),
            refused: self.refused.load(Ordering::Relaxed),
            silent: self.silent.load(Ordering::Relaxed),
        }
    }

    /// Registers a new connection, closing another to make room at the cap; `None` (the
    /// new one is refused) when every open connection has a request in flight.
    fn admit(self: &Arc<Self>, tcp: TcpStream) -> Option<Socket> {
        let mut t = self.table();
        if t.live >= self.cap {
            let Some(id) = victim(&t.open) else {
                self.refused.fetch_add(1, Ordering::Relaxed);
                return None;
            };
            let e = t.open.get_mut(&id).expect("chosen from the table");
            // SAFETY: the entry exists, so its socket is open (see the module doc).
            unsafe { libc::shutdown(e.fd, libc::SHUT_RDWR) };
            e.closing = true;
            t.live -= 1;
            self.evicted.fetch_add(1, Ordering::Relaxed);
        }
        t.next += 1;
        let id = t.next;
        t.live += 1;
        t.open.insert(
            id,
            Entry {
                fd: tcp.as_raw_fd(),
                greeted: false,
                requests: 0,
                in_flight: 0,
                last: Instant::now(),
                closing: false,
            },
        );
        drop(t);
        Some(Socket {
            reg: Registration {
                id,
                conns: self.clone(),
            },
            tcp,
        })
    }

    fn greeted(&self, id: u64) {
        if let Some(e) = self.table().open.get_mut(&id) {
            e.greeted = true;
        }
    }

    /// A request on connection `id` starts; it ends when the guard is dropped.
    pub fn begin(self: &Arc<Self>, id: u64) -> Activity {
        if let Some(e) = self.table().open.get_mut(&id) {
            e.requests += 1;
            e.in_flight += 1;
        }
        Activity {
            conns: self.clone(),
            id,
        }
    }
}

/// The connection to close at the cap (see the module doc), if any may be.
fn victim(open: &BTreeMap<u64, Entry>) -> Option<u64> {
    let live = || open.iter().filter(|(_, e)| !e.closing);
    live()
        .find(|(_, e)| !e.greeted)
        .or_else(|| live().find(|(_, e)| e.requests == 0))
        .or_else(|| {
            live()
                .filter(|(_, e)| e.in_flight == 0)
                .min_by_key(|(_, e)| e.last)
        })
        .map(|(&id, _)| id)
}

/// A request in flight on a connection.
pub struct Activity {
    conns: Arc<Conns>,
    id: u64,
}

impl Drop for Activity {
    fn drop(&mut self) {
        if let Some(e) = self.conns.table().open.get_mut(&self.id) {
            e.in_flight = e.in_flight.saturating_sub(1);
            e.last = Instant::now();
        }
    }
}

/// A connection's entry, removed when it is dropped.
struct Registration {
    id: u64,
    conns: Arc<Conns>,
}

impl Drop for Registration {
    fn drop(&mut self) {
        let mut t = self.conns.table();
        if let Some(e) = t.open.remove(&self.id) {
            if !e.closing {
                t.live -= 1;
            }
        }
    }
}

/// An accepted socket and its registration. The registration is the first field, so it
/// is dropped (the entry removed) before the descriptor closes.
pub struct Socket {
    reg: Registration,
    tcp: TcpStream,
}

impl AsyncRead for Socket {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.tcp).poll_read(cx, buf)
    }
}

impl AsyncWrite for Socket {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.tcp).poll_write(cx, buf)
    }
    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.tcp).poll_write_vectored(cx, bufs)
    }
    fn is_write_vectored(&self) -> bool {
        self.tcp.is_write_vectored()
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.tcp).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.tcp).poll_shutdown(cx)
    }
}

/// What a request learns of its connection (tonic puts it in the request's extensions).
#[derive(Clone, Copy, Debug)]
pub struct ConnInfo {
    pub id: u64,
    pub remote: Option<std::net::SocketAddr>,
}

/// A greeted connection, plaintext (with the bytes its greeting read, to be read again)
/// or TLS.
pub struct Conn {
    pub info: ConnInfo,
    io: Io,
}

enum Io {
    Plain(Box<Prefixed<Counted<Socket>>>),
    Tls(Box<tokio_rustls::server::TlsStream<Counted<Socket>>>),
}

/// A stream whose first bytes were already read: they are read again first.
struct Prefixed<T> {
    head: Vec<u8>,
    pos: usize,
    inner: T,
}

impl<T: AsyncRead + Unpin> AsyncRead for Prefixed<T> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        if self.pos < self.head.len() {
            let n = buf.remaining().min(self.head.len() - self.pos);
            let start = self.pos;
            buf.put_slice(&self.head[start..start + n]);
            self.pos += n;
            return Poll::Ready(Ok(()));
        }
        Pin::new(&mut self.inner).poll_read(cx, buf)
    }
}

/// Forwards a method of the writing half to the connection's stream.
macro_rules! each_io {
    ($self:ident, $s:ident => $e:expr) => {
        match &mut $self.io {
            Io::Plain(p) => {
                let $s = Pin::new(&mut p.inner);
                $e
            }
            Io::Tls(t) => {
                let $s = Pin::new(t.as_mut());
                $e
            }
        }
    };
}

impl AsyncRead for Conn {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        match &mut self.io {
            Io::Plain(p) => Pin::new(p.as_mut()).poll_read(cx, buf),
            Io::Tls(t) => Pin::new(t.as_mut()).poll_read(cx, buf),
        }
    }
}

impl AsyncWrite for Conn {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        each_io!(self, s => s.poll_write(cx, buf))
    }
    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        each_io!(self, s => s.poll_write_vectored(cx, bufs))
    }
    fn is_write_vectored(&self) -> bool {
        match &self.io {
            Io::Plain(p) => p.inner.is_write_vectored(),
            Io::Tls(t) => t.is_write_vectored(),
        }
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        each_io!(self, s => s.poll_flush(cx))
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        each_io!(self, s => s.poll_shutdown(cx))
    }
}

impl tonic::transport::server::Connected for Conn {
    type ConnectInfo = ConnInfo;
    fn connect_info(&self) -> ConnInfo {
        self.info
    }
}

/// What a listener's connections must say first.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Greeting {
    /// gRPC: the HTTP/2 preface (plaintext) or a TLS handshake.
    Http2,
    /// The live view: a TLS handshake, or nothing (the request head has its own timeout).
    Http1,
}

/// How a listener accepts: its connections' table, TLS, and what they must say first.
pub struct Listen {
    pub conns: Arc<Conns>,
    pub tls: Option<TlsAcceptor>,
    pub greeting: Greeting,
    pub metrics: Arc<ServiceMetrics>,
}

/// Accepts on `listener` until `stopping` turns true, greeting each connection in a task
/// of its own and handing the greeted ones to `ready`.
pub async fn accept_loop(
    listener: TcpListener,
    listen: Arc<Listen>,
    ready: impl Fn(Conn) + Send + Sync + 'static,
    mut stopping: watch::Receiver<bool>,
) {
    let ready = Arc::new(ready);
    let mut backoff = Duration::from_millis(5);
    let mut warned: Option<Instant> = None;
    loop {
        let accepted = tokio::select! {
            r = listener.accept() => r,
            _ = stopping.changed() => break,
        };
        let tcp = match accepted {
            Ok((tcp, _)) => {
                backoff = Duration::from_millis(5);
                tcp
            }
            Err(e) => {
                // Out of descriptors, or a transient failure: wait it out, never spin.
                if warned.is_none_or(|t| t.elapsed() > Duration::from_secs(10)) {
                    tracing::warn!("accepting a connection failed ({e}); backing off");
                    warned = Some(Instant::now());
                }
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(Duration::from_secs(1));
                continue;
            }
        };
        let _ = tcp.set_nodelay(true);
        let remote = tcp.peer_addr().ok();
        let Some(socket) = listen.conns.admit(tcp) else {
            continue;
        };
        let (listen, ready) = (listen.clone(), ready.clone());
        tokio::spawn(async move {
            if let Some(conn) = greet(&listen, socket, remote).await {
                ready(conn);
            }
        });
    }
}

/// Waits for a connection's greeting (see the module doc); `None` closes it.
async fn greet(
    listen: &Listen,
    socket: Socket,
    remote: Option<std::net::SocketAddr>,
) -> Option<Conn> {
    let id = socket.reg.id;
    let silent = || {
        listen.conns.silent.fetch_add(1, Ordering::Relaxed);
    };
    let io = match (&listen.tls, listen.greeting) {
        (Some(acceptor), _) => {
            let mut first = [0u8; 1];
            match tokio::time::timeout(GREETING, socket.tcp.peek(&mut first)).await {
                Ok(Ok(n)) if n > 0 => {}
                Ok(_) => return None,
                Err(_) => {
                    silent();
                    return None;
                }
            }
            let counted = Counted::new(socket, listen.metrics.clone());
            match tokio::time::timeout(HANDSHAKE, acceptor.accept(counted)).await {
                Ok(Ok(tls)) => Io::Tls(Box::new(tls)),
                Ok(Err(e)) => {
                    tracing::debug!(conn = id, "TLS handshake failed: {e}");
                    return None;
                }
                Err(_) => {
                    silent();
                    return None;
                }
            }
        }
        (None, Greeting::Http2) => {
            let mut counted = Counted::new(socket, listen.metrics.clone());
            let mut head = vec![0u8; PREFACE.len()];
            match tokio::time::timeout(GREETING, read_head(&mut counted, &mut head)).await {
                Ok(true) => {}
                Ok(false) => return None,
                Err(_) => {
                    silent();
                    return None;
                }
            }
            if head != PREFACE {
                let tls = head[0] == 0x16;
                tracing::debug!(
                    conn = id,
                    "closed: not the HTTP/2 preface{}",
                    if tls {
                        " (a TLS client on a plaintext listener)"
                    } else {
                        ""
                    }
                );
                return None;
            }
            Io::Plain(Box::new(Prefixed {
                head,
                pos: 0,
                inner: counted,
            }))
        }
        (None, Greeting::Http1) => Io::Plain(Box::new(Prefixed {
            head: Vec::new(),
            pos: 0,
            inner: Counted::new(socket, listen.metrics.clone()),
        })),
    };
    listen.conns.greeted(id);
    Some(Conn {
        info: ConnInfo { id, remote },
        io,
    })
}

/// Reads exactly `head.len()` bytes; false at end of stream or on an error.
async fn read_head(s: &mut Counted<Socket>, head: &mut [u8]) -> bool {
    s.read_exact(head).await.is_ok()
}

/// A response body that holds guards (a request's [`Activity`], a health watch's slot)
/// until the response is over.
pub struct Guarded<B, G> {
    inner: B,
    _guard: G,
}

impl<B, G> Guarded<B, G> {
    pub fn new(inner: B, guard: G) -> Self {
        Guarded {
            inner,
            _guard: guard,
        }
    }
}

impl<B: http_body::Body + Unpin, G: Unpin> http_body::Body for Guarded<B, G> {
    type Data = B::Data;
    type Error = B::Error;
    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<B::Data>, B::Error>>> {
        Pin::new(&mut self.inner).poll_frame(cx)
    }
    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }
    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}

/// A health watch's slot among [`MAX_HEALTH_WATCHES`].
pub struct WatchSlot(Arc<AtomicUsize>);

impl Drop for WatchSlot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

/// Puts [`Active`] in front of the gRPC services (after the token check).
#[derive(Clone)]
pub struct ActivityLayer {
    pub conns: Arc<Conns>,
    pub watches: Arc<AtomicUsize>,
}

impl<S> tower::Layer<S> for ActivityLayer {
    type Service = Active<S>;
    fn layer(&self, inner: S) -> Active<S> {
        Active {
            inner,
            conns: self.conns.clone(),
            watches: self.watches.clone(),
        }
    }
}

/// Counts each farm request as its connection's activity until its response ends (so a
/// connection serving a stream is never closed to make room), and caps health watches.
/// Health checks do not count: anyone may make them.
#[derive(Clone)]
pub struct Active<S> {
    inner: S,
    conns: Arc<Conns>,
    watches: Arc<AtomicUsize>,
}

type BoxFuture<T, E> = Pin<Box<dyn Future<Output = Result<T, E>> + Send>>;
type Guards = (Option<Activity>, Option<WatchSlot>);

impl<S, B> tower::Service<http::Request<B>> for Active<S>
where
    S: tower::Service<http::Request<B>, Response = http::Response<tonic::body::Body>>
        + Clone
        + Send
        + 'static,
    S::Future: Send + 'static,
    B: Send + 'static,
{
    type Response = http::Response<tonic::body::Body>;
    type Error = S::Error;
    type Future = BoxFuture<Self::Response, Self::Error>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<B>) -> Self::Future {
        let path = req.uri().path();
        let mut slot = None;
        if path == "/grpc.health.v1.Health/Watch" {
            if self.watches.fetch_add(1, Ordering::Relaxed) >= MAX_HEALTH_WATCHES {
                self.watches.fetch_sub(1, Ordering::Relaxed);
                let s = tonic::Status::resource_exhausted(format!(
                    "{MAX_HEALTH_WATCHES} health watches are open already; use Health/Check"
                ));
                return Box::pin(async move { Ok(s.into_http()) });
            }
            slot = Some(WatchSlot(self.watches.clone()));
        }
        let activity = (!path.starts_with("/grpc.health.v1.Health/"))
            .then(|| req.extensions().get::<ConnInfo>().map(|c| c.id))
            .flatten()
            .map(|id| self.conns.begin(id));
        let guards: Guards = (activity, slot);
        // The service that was made ready is the one that is called.
        let clone = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, clone);
        Box::pin(async move {
            let resp = inner.call(req).await?;
            Ok(resp.map(|b| tonic::body::Body::new(Guarded::new(b, guards))))
        })
    }
}

/// The connection metrics, read at each scrape.
#[derive(Debug)]
pub struct ConnCollector(pub Arc<Conns>);

impl prometheus_client::collector::Collector for ConnCollector {
    fn encode(
        &self,
        mut e: prometheus_client::encoding::DescriptorEncoder,
    ) -> Result<(), std::fmt::Error> {
        use prometheus_client::encoding::EncodeMetric;
        use prometheus_client::metrics::counter::ConstCounter;
        use prometheus_client::metrics::gauge::ConstGauge;
        let s = self.0.stats();
        let g = ConstGauge::new(s.open as i64);
        g.encode(e.encode_descriptor(
            "connections",
            "gRPC connections open (greeting or served)",
            None,
            g.metric_type(),
        )?)?;
        for (name, help, v) in [
            (
                "connections_evicted",
                "Connections closed to make room for a new one at --max-connections",
                s.evicted,
            ),
            (
                "connections_refused",
                "New connections refused at --max-connections (every open one was busy)",
                s.refused,
            ),
            (
                "connections_silent",
                "Connections closed for not greeting (HTTP/2 preface, TLS ClientHello) in time",
                s.silent,
            ),
        ] {
            let c = ConstCounter::new(v);
            c.encode(e.encode_descriptor(name, help, None, c.metric_type())?)?;
        }
        Ok(())
    }
}

impl std::fmt::Debug for Conns {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Conns {{ cap: {}, {:?} }}", self.cap, self.stats())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(greeted: bool, requests: u64, in_flight: u32, age_ms: u64) -> Entry {
        Entry {
            fd: -1,
            greeted,
            requests,
            in_flight,
            last: Instant::now() - Duration::from_millis(age_ms),
            closing: false,
        }
    }

    #[test]
    fn the_victim_is_silent_first_then_unused_then_idle_longest_never_busy() {
        let mut open = BTreeMap::new();
        open.insert(1, entry(true, 5, 1, 900));
        open.insert(2, entry(true, 3, 0, 100));
        open.insert(3, entry(true, 2, 0, 500));
        assert_eq!(victim(&open), Some(3), "idle longest");
        open.insert(4, entry(true, 0, 0, 10));
        assert_eq!(victim(&open), Some(4), "never made a request");
        open.insert(5, entry(false, 0, 0, 0));
        open.insert(6, entry(false, 0, 0, 0));
        assert_eq!(victim(&open), Some(5), "the oldest silent one");
        open.get_mut(&5).unwrap().closing = true;
        assert_eq!(
            victim(&open),
            Some(6),
            "one already closing is not chosen again"
        );
        let busy: BTreeMap<u64, Entry> = [(1, entry(true, 1, 1, 0)), (2, entry(true, 9, 2, 0))]
            .into_iter()
            .collect();
        assert_eq!(
            victim(&busy),
            None,
            "a request in flight keeps its connection"
        );
    }
}
