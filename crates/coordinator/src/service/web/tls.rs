//! The view's own HTTP/1.1 server: plain on loopback or without TLS settings, TLS with the
//! farm's certificate (and its client CA, for mutual TLS) otherwise. Connections are
//! bounded, a handshake or a request head that takes too long is dropped.

use crate::{CoordinatorError, ServerTls};
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite};
use tokio::sync::{watch, Semaphore};
use tokio_rustls::rustls::{self, pki_types};
use tokio_rustls::TlsAcceptor;

const HANDSHAKE: Duration = Duration::from_secs(10);
const REQUEST_HEAD: Duration = Duration::from_secs(10);

fn bad(what: &str, e: impl std::fmt::Display) -> CoordinatorError {
    CoordinatorError::Tls(format!("the live view's TLS: {what}: {e}"))
}

/// The acceptor for the farm's certificate and key (and client CA).
pub fn acceptor(t: &ServerTls) -> Result<TlsAcceptor, CoordinatorError> {
    use pki_types::pem::PemObject;
    let certs = pki_types::CertificateDer::pem_slice_iter(&t.cert_pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| bad("--tls-cert", e))?;
    let key =
        pki_types::PrivateKeyDer::from_pem_slice(&t.key_pem).map_err(|e| bad("--tls-key", e))?;
    // The provider tonic's gRPC TLS uses (ring), so both listeners offer the same suites.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let builder = rustls::ServerConfig::builder_with_provider(provider.clone())
        .with_safe_default_protocol_versions()
        .map_err(|e| bad("protocol versions", e))?;
    let builder = match &t.client_ca_pem {
        Some(ca) => {
            let mut roots = rustls::RootCertStore::empty();
            for c in pki_types::CertificateDer::pem_slice_iter(ca) {
                roots
                    .add(c.map_err(|e| bad("--client-ca", e))?)
                    .map_err(|e| bad("--client-ca", e))?;
            }
            let v = rustls::server::WebPkiClientVerifier::builder_with_provider(
                Arc::new(roots),
                provider,
            )
            .build()
            .map_err(|e| bad("--client-ca", e))?;
            builder.with_client_cert_verifier(v)
        }
        None => builder.with_no_client_auth(),
    };
    let mut cfg = builder
        .with_single_cert(certs, key)
        .map_err(|e| bad("certificate and key", e))?;
    cfg.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(TlsAcceptor::from(Arc::new(cfg)))
}

async fn connection<I>(io: I, app: axum::Router)
where
    I: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    let svc = hyper_util::service::TowerToHyperService::new(app);
    let conn = hyper::server::conn::http1::Builder::new()
        .timer(hyper_util::rt::TokioTimer::new())
        .header_read_timeout(REQUEST_HEAD)
        .serve_connection(hyper_util::rt::TokioIo::new(io), svc);
    if let Err(e) = conn.await {
        tracing::debug!("live view connection: {e}");
    }
}

/// Accepts connections until `stopping` turns true.
pub async fn serve(
    listener: tokio::net::TcpListener,
    acceptor: Option<TlsAcceptor>,
    app: axum::Router,
    mut stopping: watch::Receiver<bool>,
    connections: usize,
) {
    let open = Arc::new(Semaphore::new(connections));
    loop {
        let permit = tokio::select! {
            p = open.clone().acquire_owned() => match p { Ok(p) => p, Err(_) => break },
            _ = stopping.changed() => break,
        };
        let tcp = tokio::select! {
            r = listener.accept() => match r {
                Ok((s, _)) => s,
                Err(e) => {
                    tracing::warn!("live view: accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            },
            _ = stopping.changed() => break,
        };
        let _ = tcp.set_nodelay(true);
        let (acceptor, app) = (acceptor.clone(), app.clone());
        tokio::spawn(async move {
            let _permit = permit;
            match acceptor {
                Some(a) => match tokio::time::timeout(HANDSHAKE, a.accept(tcp)).await {
                    Ok(Ok(tls)) => connection(tls, app).await,
                    Ok(Err(e)) => tracing::debug!("live view: TLS handshake failed: {e}"),
                    Err(_) => tracing::debug!("live view: TLS handshake timed out"),
                },
                None => connection(tcp, app).await,
            }
        });
    }
}
