//! The view's HTTP/1.1 connections: accepted and greeted by `conns` (plaintext, or TLS with
//! the farm's certificate), each request counted as its connection's activity, a request
//! head that takes longer than [`REQUEST_HEAD`] dropped. Accepting never waits for a slot:
//! at the cap the connection least worth keeping is closed instead.

use super::super::conns::{accept_loop, Conn, Conns, Greeting, Guarded, Listen};
use crate::metrics::ServiceMetrics;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::watch;
use tokio_rustls::TlsAcceptor;
use tower::ServiceExt;

const REQUEST_HEAD: Duration = Duration::from_secs(10);

async fn connection(conn: Conn, conns: Arc<Conns>, app: axum::Router) {
    let id = conn.info.id;
    let svc = tower::service_fn(move |req: axum::http::Request<hyper::body::Incoming>| {
        let activity = conns.begin(id);
        let app = app.clone();
        async move {
            let resp = app.oneshot(req).await?;
            Ok::<_, std::convert::Infallible>(
                resp.map(|b| axum::body::Body::new(Guarded::new(b, activity))),
            )
        }
    });
    let conn = hyper::server::conn::http1::Builder::new()
        .timer(hyper_util::rt::TokioTimer::new())
        .header_read_timeout(REQUEST_HEAD)
        .serve_connection(
            hyper_util::rt::TokioIo::new(conn),
            hyper_util::service::TowerToHyperService::new(svc),
        );
    if let Err(e) = conn.await {
        tracing::debug!("live view connection: {e}");
    }
}

/// Accepts connections until `stopping` turns true.
pub async fn serve(
    listener: tokio::net::TcpListener,
    acceptor: Option<TlsAcceptor>,
    app: axum::Router,
    stopping: watch::Receiver<bool>,
    connections: usize,
    metrics: Arc<ServiceMetrics>,
) {
    let conns = Conns::new(connections);
    let listen = Arc::new(Listen {
        conns: conns.clone(),
        tls: acceptor,
        greeting: Greeting::Http1,
        metrics,
    });
    let ready = move |conn: Conn| {
        tokio::spawn(connection(conn, conns.clone(), app.clone()));
    };
    accept_loop(listener, listen, ready, stopping).await;
}
