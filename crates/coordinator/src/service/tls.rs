//! TLS on the farm's listeners: the acceptor for the farm's certificate and key (and its
//! client CA, for mutual TLS), the same for gRPC (ALPN `h2`) and the live view
//! (`http/1.1`). The handshakes themselves run in `conns`, with its timeouts.

use crate::{CoordinatorError, ServerTls};
use std::sync::Arc;
use tokio_rustls::rustls::{self, pki_types};
use tokio_rustls::TlsAcceptor;

fn bad(what: &str, part: &str, e: impl std::fmt::Display) -> CoordinatorError {
    CoordinatorError::Tls(format!("{what}: {part}: {e}"))
}

/// The acceptor for `t`, offering `alpn`; `what` names the listener in errors.
pub fn acceptor(t: &ServerTls, alpn: &[u8], what: &str) -> Result<TlsAcceptor, CoordinatorError> {
    use pki_types::pem::PemObject;
    let certs = pki_types::CertificateDer::pem_slice_iter(&t.cert_pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| bad(what, "--tls-cert", e))?;
    let key = pki_types::PrivateKeyDer::from_pem_slice(&t.key_pem)
        .map_err(|e| bad(what, "--tls-key", e))?;
    // ring, as tonic's TLS uses: every listener offers the same suites.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let builder = rustls::ServerConfig::builder_with_provider(provider.clone())
        .with_safe_default_protocol_versions()
        .map_err(|e| bad(what, "protocol versions", e))?;
    let builder = match &t.client_ca_pem {
        Some(ca) => {
            let mut roots = rustls::RootCertStore::empty();
            for c in pki_types::CertificateDer::pem_slice_iter(ca) {
                roots
                    .add(c.map_err(|e| bad(what, "--client-ca", e))?)
                    .map_err(|e| bad(what, "--client-ca", e))?;
            }
            let v = rustls::server::WebPkiClientVerifier::builder_with_provider(
                Arc::new(roots),
                provider,
            )
            .build()
            .map_err(|e| bad(what, "--client-ca", e))?;
            builder.with_client_cert_verifier(v)
        }
        None => builder.with_no_client_auth(),
    };
    let mut cfg = builder
        .with_single_cert(certs, key)
        .map_err(|e| bad(what, "certificate and key", e))?;
    cfg.alpn_protocols = vec![alpn.to_vec()];
    Ok(TlsAcceptor::from(Arc::new(cfg)))
}
