//! `--metrics-listen`: Prometheus text (OpenMetrics) on `GET /metrics`, for the coordinator
//! and for workers. The counters are the farm's own (see docs/metrics.md); this module only
//! serves them, over plain HTTP.
//!
//! Like the farm's port, a metrics port other hosts can reach is not open to anyone by
//! accident: it needs `--metrics-token-file` (the tokens a scraper presents as
//! `Authorization: Bearer TOKEN`, Prometheus' `authorization.credentials_file`) or an
//! explicit `--metrics-insecure`.
//!
//! Nobody can hold the port: at most [`MAX_CONNECTIONS`] are open (a new one closes the
//! oldest), a connection that sends nothing for [`FIRST_BYTE`] is closed, and none lives
//! longer than [`LIFETIME`] (a scraper connects again); accept errors wait before the next
//! try (axum's listener sleeps a second on a descriptor shortage).

use anyhow::{bail, Context, Result};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::IntoResponse;
use prometheus_client::registry::Registry;
use rackfocus_proto::access::{bearer_token, TokenDigest};
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context as TaskContext, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::sync::oneshot;

/// Metrics connections open at once; the oldest goes when a new one comes at the cap.
pub const MAX_CONNECTIONS: usize = 32;
/// A connection that has sent no byte by then is closed.
pub const FIRST_BYTE: Duration = Duration::from_secs(5);
/// No connection lives longer (keep-alive between scrapes included).
pub const LIFETIME: Duration = Duration::from_secs(120);

#[derive(clap::Args, Clone, Debug, Default)]
pub struct MetricsArgs {
    /// Serve Prometheus metrics on this address (`GET /metrics`), e.g. 127.0.0.1:9100.
    #[arg(long, value_name = "ADDR")]
    metrics_listen: Option<String>,
    /// Tokens that may read the metrics (one a line), presented as `Authorization: Bearer`;
    /// required for an address other hosts can reach, unless --metrics-insecure.
    #[arg(long, value_name = "FILE", requires = "metrics_listen")]
    metrics_token_file: Option<PathBuf>,
    /// Serve metrics on a non-loopback address to anyone who can reach it.
    #[arg(long, requires = "metrics_listen")]
    metrics_insecure: bool,
    /// Write the metrics address actually bound to this file (atomically) once listening.
    #[arg(long, value_name = "FILE", requires = "metrics_listen")]
    metrics_address_file: Option<PathBuf>,
}

/// What the metrics page answers with.
struct Page {
    registry: Registry,
    tokens: Option<Vec<TokenDigest>>,
}

/// A bound metrics port, not yet serving.
pub struct Metrics {
    listener: tokio::net::TcpListener,
    tokens: Option<Vec<TokenDigest>>,
}

impl MetricsArgs {
    /// Binds the metrics port (when asked for), after checking who could reach it; the
    /// caller fills a registry and calls [`Metrics::serve`].
    pub async fn bind(&self) -> Result<Option<Metrics>> {
        let Some(addr) = &self.metrics_listen else {
            return Ok(None);
        };
        let tokens = match &self.metrics_token_file {
            Some(f) => {
                let t = super::access::read_tokens(f, "--metrics-token-file")?;
                Some(t.iter().map(|t| TokenDigest::of(t)).collect())
            }
            None => None,
        };
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .with_context(|| format!("--metrics-listen {addr}: cannot listen"))?;
        let local = listener.local_addr()?;
        if !local.ip().is_loopback() && tokens.is_none() && !self.metrics_insecure {
            bail!(
                "--metrics-listen {addr} can be reached from other hosts: give \
                 --metrics-token-file (tokens a scraper presents as `Authorization: Bearer`), \
                 or --metrics-insecure to serve the metrics to anyone"
            );
        }
        if let Some(f) = &self.metrics_address_file {
            rackfocus_core::output::write_atomic(f, |tmp| {
                std::fs::write(tmp, format!("{local}\n")).map_err(|e| e.to_string())
            })
            .with_context(|| format!("--metrics-address-file {}", f.display()))?;
        }
        tracing::info!("metrics on http://{local}/metrics");
        Ok(Some(Metrics { listener, tokens }))
    }
}

impl Metrics {
    /// Serves `registry` until the process ends.
    pub fn serve(self, registry: Registry) {
        let page = Arc::new(Page {
            registry,
            tokens: self.tokens,
        });
        let app = axum::Router::new().route(
            "/metrics",
            axum::routing::get(move |h: HeaderMap| {
                let page = page.clone();
                async move { page.answer(&h) }
            }),
        );
        let listener = Capped {
            inner: self.listener,
            live: std::collections::VecDeque::new(),
        };
        tokio::spawn(async move {
            if let Err(e) = axum::serve(listener, app).await {
                tracing::error!("the metrics server stopped: {e}");
            }
        });
    }
}

impl Page {
    fn answer(&self, h: &HeaderMap) -> axum::response::Response {
        if let Some(tokens) = &self.tokens {
            let given = h
                .get(header::AUTHORIZATION)
                .and_then(|v| bearer_token(v.as_bytes()))
                .map(TokenDigest::of);
            // Every digest is compared, so the time taken does not tell which matched.
            let ok = given.is_some_and(|g| tokens.iter().fold(false, |f, d| d.matches(&g) | f));
            if !ok {
                return (
                    StatusCode::UNAUTHORIZED,
                    [(header::WWW_AUTHENTICATE, "Bearer")],
                    "metrics need `Authorization: Bearer TOKEN` with a token of --metrics-token-file\n",
                )
                    .into_response();
            }
        }
        let mut body = String::new();
        if let Err(e) = prometheus_client::encoding::text::encode(&mut body, &self.registry) {
            return (StatusCode::INTERNAL_SERVER_ERROR, format!("{e}\n")).into_response();
        }
        (
            [(
                header::CONTENT_TYPE,
                "application/openmetrics-text; version=1.0.0; charset=utf-8",
            )],
            body,
        )
            .into_response()
    }
}

/// The process's own resident memory and CPU time, read at each scrape.
#[derive(Debug)]
struct Process;

impl prometheus_client::collector::Collector for Process {
    fn encode(
        &self,
        mut e: prometheus_client::encoding::DescriptorEncoder,
    ) -> Result<(), std::fmt::Error> {
        use prometheus_client::encoding::EncodeMetric;
        use prometheus_client::metrics::counter::ConstCounter;
        use prometheus_client::metrics::gauge::ConstGauge;
        let cpu = ConstCounter::new(super::resources::cpu_seconds());
        cpu.encode(e.encode_descriptor(
            "process_cpu_seconds",
            "User and system CPU time of the process",
            None,
            cpu.metric_type(),
        )?)?;
        let rss = ConstGauge::new(resident_bytes() as i64);
        rss.encode(e.encode_descriptor(
            "process_resident_memory_bytes",
            "Resident memory of the process now",
            None,
            rss.metric_type(),
        )?)?;
        Ok(())
    }
}

/// Resident memory from /proc/self/statm (0 where there is none).
fn resident_bytes() -> u64 {
    let pages = std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1)?.parse::<u64>().ok())
        .unwrap_or(0);
    // SAFETY: sysconf has no preconditions.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) };
    pages * page.max(0) as u64
}

/// Adds the process's memory and CPU time to `registry`.
pub fn register_process(registry: &mut Registry) {
    registry.register_collector(Box::new(Process));
}

/// The metrics port's listener: accepted connections carry a switch the listener keeps, so
/// the oldest can be closed when the cap is reached.
struct Capped {
    inner: tokio::net::TcpListener,
    live: std::collections::VecDeque<oneshot::Sender<()>>,
}

impl axum::serve::Listener for Capped {
    type Io = Bounded;
    type Addr = std::net::SocketAddr;

    async fn accept(&mut self) -> (Bounded, std::net::SocketAddr) {
        let (stream, addr) = axum::serve::Listener::accept(&mut self.inner).await;
        self.live.retain(|s| !s.is_closed());
        while self.live.len() >= MAX_CONNECTIONS {
            if let Some(oldest) = self.live.pop_front() {
                let _ = oldest.send(());
            }
        }
        let (tx, rx) = oneshot::channel();
        self.live.push_back(tx);
        let io = Bounded {
            stream,
            closed: rx,
            ended: None,
            first_byte: Some(Box::pin(tokio::time::sleep(FIRST_BYTE))),
            lifetime: Box::pin(tokio::time::sleep(LIFETIME)),
        };
        (io, addr)
    }

    fn local_addr(&self) -> std::io::Result<std::net::SocketAddr> {
        self.inner.local_addr()
    }
}

/// A metrics connection that ends when the listener closes it, when it sent nothing by
/// [`FIRST_BYTE`], or at [`LIFETIME`].
struct Bounded {
    stream: tokio::net::TcpStream,
    closed: oneshot::Receiver<()>,
    /// Why it ended, once it has (the receiver is not polled again).
    ended: Option<(std::io::ErrorKind, &'static str)>,
    /// Until its first byte.
    first_byte: Option<Pin<Box<tokio::time::Sleep>>>,
    lifetime: Pin<Box<tokio::time::Sleep>>,
}

impl Bounded {
    /// Why the connection must end now, if it must.
    fn ended(&mut self, cx: &mut TaskContext<'_>) -> Option<std::io::Error> {
        use std::future::Future;
        use std::io::ErrorKind;
        if self.ended.is_none() {
            self.ended = if Pin::new(&mut self.closed).poll(cx).is_ready() {
                Some((ErrorKind::ConnectionAborted, "closed for a newer one"))
            } else if self.lifetime.as_mut().poll(cx).is_ready() {
                Some((ErrorKind::TimedOut, "connection lifetime reached"))
            } else if self
                .first_byte
                .as_mut()
                .is_some_and(|t| t.as_mut().poll(cx).is_ready())
            {
                Some((ErrorKind::TimedOut, "nothing sent"))
            } else {
                None
            };
        }
        self.ended.map(|(kind, why)| std::io::Error::new(kind, why))
    }
}

impl AsyncRead for Bounded {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut TaskContext<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        if let Some(e) = self.ended(cx) {
            return Poll::Ready(Err(e));
        }
        let before = buf.filled().len();
        let r = Pin::new(&mut self.stream).poll_read(cx, buf);
        if buf.filled().len() > before {
            self.first_byte = None;
        }
        r
    }
}

impl AsyncWrite for Bounded {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut TaskContext<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        if let Some(e) = self.ended(cx) {
            return Poll::Ready(Err(e));
        }
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut TaskContext<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }

    fn poll_shutdown(
        mut self: Pin<&mut Self>,
        cx: &mut TaskContext<'_>,
    ) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }
}
