//! Who may call what, and how a connection is secured: bearer tokens of two roles, the
//! rule that maps each RPC to the role it needs, and the client side of TLS (the URL's
//! scheme decides: `https://` is TLS or nothing, `http://` is plaintext, nothing else).
//!
//! The coordinator checks tokens in one tower layer (`rackfocus_coordinator`); workers and
//! clients send theirs through [`Bearer`], an interceptor on every call of a
//! [`FarmClient`].

use crate::v1::render_farm_client::RenderFarmClient;
use crate::MAX_MESSAGE_BYTES;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use std::time::Duration;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};

/// The environment variable a worker or client reads its token from (`--token-file` wins).
pub const TOKEN_ENV: &str = "RACKFOCUS_TOKEN";

/// Shortest token accepted: 128 bits as hex. `rackfocus token` makes 256-bit ones.
pub const MIN_TOKEN_CHARS: usize = 32;

/// Largest token or certificate file read.
const MAX_SECRET_FILE: u64 = 1 << 20;

/// The two kinds of caller a coordinator tells apart.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// Registers, receives units, reports results, fetches scenes.
    Worker,
    /// Uploads scenes, submits, watches, fetches frames, cancels, reads status.
    Client,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Worker => "worker",
            Role::Client => "client",
        }
    }
    /// The coordinator's flag that names this role's tokens.
    pub fn flag(self) -> &'static str {
        match self {
            Role::Worker => "--worker-token-file",
            Role::Client => "--client-token-file",
        }
    }
}

/// What a request must carry to reach its handler.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Need {
    /// Nothing: gRPC health checking, for load balancers and probes.
    Open,
    /// A token of this role.
    Role(Role),
    /// A token of either role (a path no handler serves: it is answered UNIMPLEMENTED, but
    /// only to a caller who holds a token).
    AnyToken,
}

/// The gRPC path prefix of the farm service.
pub const FARM_SERVICE: &str = "/rackfocus.v1.RenderFarm/";

/// What the request for `path` (`/package.Service/Method`) must carry.
pub fn need(path: &str) -> Need {
    if path.starts_with("/grpc.health.v1.Health/") {
        return Need::Open;
    }
    let Some(method) = path.strip_prefix(FARM_SERVICE) else {
        return Need::AnyToken;
    };
    match method {
        "Register" | "Work" | "Heartbeat" | "Report" | "ReportFailure" | "Leave" | "FetchScene" => {
            Need::Role(Role::Worker)
        }
        "UploadScene" | "Submit" | "Watch" | "FetchFrame" | "Cancel" | "Status" => {
            Need::Role(Role::Client)
        }
        _ => Need::AnyToken,
    }
}

/// A token as the coordinator keeps it: its SHA-256, so comparisons take the same time
/// whatever the presented token's length and content.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct TokenDigest([u8; 32]);

impl TokenDigest {
    pub fn of(token: &str) -> TokenDigest {
        TokenDigest(Sha256::digest(token.as_bytes()).into())
    }
    pub fn matches(&self, other: &TokenDigest) -> bool {
        same_secret(&self.0, &other.0)
    }
}

impl std::fmt::Debug for TokenDigest {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("TokenDigest(..)")
    }
}

/// Compares two 256-bit secrets in time that does not depend on where they differ.
pub fn same_secret(a: &[u8; 32], b: &[u8; 32]) -> bool {
    let mut diff = 0u8;
    for (x, y) in a.iter().zip(b) {
        diff |= x ^ y;
    }
    std::hint::black_box(diff) == 0
}

/// The token in an `authorization: Bearer TOKEN` header value.
pub fn bearer_token(header: &[u8]) -> Option<&str> {
    let s = std::str::from_utf8(header).ok()?;
    let (scheme, token) = s.split_once(' ')?;
    scheme
        .eq_ignore_ascii_case("bearer")
        .then(|| token.trim())
        .filter(|t| !t.is_empty())
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AccessError {
    #[error("{path}: {message}")]
    File { path: PathBuf, message: String },
    #[error("{what}: {message}")]
    Setting { what: String, message: String },
}

fn file_err(path: &Path, message: impl Into<String>) -> AccessError {
    AccessError::File {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Reads a small secret file: regular files only, at most 1 MiB.
pub fn read_secret_file(path: &Path) -> Result<Vec<u8>, AccessError> {
    let meta = std::fs::metadata(path).map_err(|e| file_err(path, e.to_string()))?;
    if !meta.is_file() {
        return Err(file_err(path, "not a regular file"));
    }
    if meta.len() > MAX_SECRET_FILE {
        return Err(file_err(
            path,
            format!("{} bytes: larger than 1 MiB", meta.len()),
        ));
    }
    std::fs::read(path).map_err(|e| file_err(path, e.to_string()))
}

/// Checks one token: visible ASCII without spaces (it travels in an HTTP header), at
/// least [`MIN_TOKEN_CHARS`] long.
pub fn check_token(token: &str) -> Result<(), String> {
    if let Some(c) = token.chars().find(|c| !c.is_ascii_graphic()) {
        return Err(format!(
            "a token may hold only visible ASCII without spaces, found {c:?}"
        ));
    }
    if token.len() < MIN_TOKEN_CHARS {
        return Err(format!(
            "a token of {} characters is too short (at least {MIN_TOKEN_CHARS}; `rackfocus token` makes one)",
            token.len()
        ));
    }
    Ok(())
}

/// The tokens of a coordinator's token file: one a line; blank lines and lines starting
/// with `#` are skipped. Several lines let tokens be rotated without a flag day.
pub fn read_token_file(path: &Path) -> Result<Vec<String>, AccessError> {
    let bytes = read_secret_file(path)?;
    let text = String::from_utf8(bytes).map_err(|_| file_err(path, "not UTF-8 text"))?;
    let mut tokens = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let t = line.trim();
        if t.is_empty() || t.starts_with('#') {
            continue;
        }
        check_token(t).map_err(|m| file_err(path, format!("line {}: {m}", i + 1)))?;
        tokens.push(t.to_string());
    }
    if tokens.is_empty() {
        return Err(file_err(path, "holds no token"));
    }
    Ok(tokens)
}

/// Reads a PEM file (a certificate chain, a key or a CA bundle).
pub fn read_pem(flag: &str, path: &Path) -> Result<Vec<u8>, AccessError> {
    let bytes = read_secret_file(path).map_err(|e| AccessError::Setting {
        what: flag.to_string(),
        message: e.to_string(),
    })?;
    if !bytes.windows(11).any(|w| w == b"-----BEGIN ") {
        return Err(AccessError::Setting {
            what: format!("{flag} {}", path.display()),
            message: "not a PEM file (no -----BEGIN line)".into(),
        });
    }
    Ok(bytes)
}

/// A secret that never prints.
#[derive(Clone, PartialEq, Eq)]
pub struct Secret(String);

impl Secret {
    pub fn new(s: String) -> Secret {
        Secret(s)
    }
    pub fn expose(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Secret(..)")
    }
}

/// How a worker or client reaches the coordinator: its token and its TLS material.
#[derive(Clone, Debug, Default)]
pub struct ClientAccess {
    /// Sent as `authorization: Bearer TOKEN` on every call.
    pub token: Option<Secret>,
    /// The CA that signed the coordinator's certificate (PEM); `None` with `https://`:
    /// the system's roots.
    pub ca_pem: Option<Vec<u8>>,
    /// This side's certificate chain and key (PEM), for a coordinator that asks for one.
    pub identity: Option<(Vec<u8>, Vec<u8>)>,
}

impl ClientAccess {
    /// The interceptor that adds this token to every request.
    pub fn bearer(&self) -> Bearer {
        Bearer(self.token.as_ref().map(|t| {
            format!("Bearer {}", t.expose())
                .parse()
                .expect("a checked token is a valid header value")
        }))
    }

    /// The endpoint for `url`, with TLS exactly when the scheme is `https`.
    pub fn endpoint(&self, url: &str) -> Result<Endpoint, AccessError> {
        let bad = |message: String| AccessError::Setting {
            what: format!("coordinator URL {url:?}"),
            message,
        };
        let uri: tonic::codegen::http::Uri = url.parse().map_err(|e| {
            bad(format!(
                "not a URL ({e}); expected http://HOST:PORT or https://HOST:PORT"
            ))
        })?;
        let scheme = uri.scheme_str().unwrap_or("");
        if uri.host().is_none() {
            return Err(bad(
                "no host; expected http://HOST:PORT or https://HOST:PORT".into(),
            ));
        }
        let tls = match scheme {
            "http" => {
                if self.ca_pem.is_some() || self.identity.is_some() {
                    return Err(bad(
                        "TLS files were given but the URL is http:// (plaintext): use https://"
                            .into(),
                    ));
                }
                false
            }
            "https" => true,
            "" => {
                return Err(bad(
                    "no scheme: write http://HOST:PORT or https://HOST:PORT".into(),
                ))
            }
            other => {
                return Err(bad(format!(
                "scheme {other}:// is not spoken here: use http:// (plaintext) or https:// (TLS)"
            )))
            }
        };
        let mut endpoint = Endpoint::from(uri)
            .connect_timeout(Duration::from_secs(3))
            .tcp_nodelay(true)
            .http2_keep_alive_interval(Duration::from_secs(5))
            .keep_alive_timeout(Duration::from_secs(10));
        if tls {
            let mut cfg = ClientTlsConfig::new();
            cfg = match &self.ca_pem {
                Some(ca) => cfg.ca_certificate(Certificate::from_pem(ca)),
                None => cfg.with_native_roots(),
            };
            if let Some((cert, key)) = &self.identity {
                cfg = cfg.identity(Identity::from_pem(cert, key));
            }
            endpoint = endpoint
                .tls_config(cfg)
                .map_err(|e| bad(format!("TLS settings: {}", crate::error_chain(&e))))?;
        }
        Ok(endpoint)
    }

    /// A client on `channel` that sends this token and takes messages up to the limit.
    pub fn client(&self, channel: Channel) -> FarmClient {
        RenderFarmClient::with_interceptor(channel, self.bearer())
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES)
    }
}

/// Adds `authorization: Bearer TOKEN` to every request (nothing when there is no token).
#[derive(Clone)]
pub struct Bearer(Option<MetadataValue<Ascii>>);

impl tonic::service::Interceptor for Bearer {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(v) = &self.0 {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

/// The channel every farm client uses: a connection that adds the caller's token.
pub type FarmChannel = InterceptedService<Channel, Bearer>;
/// The farm's client as workers and clients hold it.
pub type FarmClient = RenderFarmClient<FarmChannel>;

/// A connection failure as a user reads it, with what to try when it is a TLS mismatch;
/// `ca_given`: whether the caller trusts a CA of its own (`--tls-ca`) or the system's.
pub fn explain_connect_error(url: &str, chain: &str, ca_given: bool) -> String {
    let lower = chain.to_ascii_lowercase();
    let hint = if url.starts_with("https://") {
        if lower.contains("unknownissuer") && ca_given {
            Some("the coordinator's certificate is not signed by the CA given (--tls-ca)")
        } else if lower.contains("unknownissuer") {
            Some(
                "the coordinator's certificate is not signed by a CA this system trusts: give \
                 the CA that signed it with --tls-ca",
            )
        } else if lower.contains("notvalidforname") || lower.contains("not valid for name") {
            Some("the coordinator's certificate does not name this host")
        } else if lower.contains("invalid peer certificate") {
            Some("the coordinator's certificate was not accepted: check it and --tls-ca")
        } else if lower.contains("certificaterequired") || lower.contains("certificate required") {
            Some("the coordinator requires a client certificate: give --tls-cert and --tls-key")
        } else if lower.contains("corrupt message")
            || lower.contains("invalidcontenttype")
            || lower.contains("invalid content type")
        {
            Some("the coordinator does not speak TLS: is it plaintext (http://)?")
        } else {
            None
        }
    } else if lower.contains("connection reset") || lower.contains("frame with invalid size") {
        Some("if the coordinator uses TLS, the URL must be https://")
    } else {
        None
    };
    match hint {
        Some(h) => format!("{chain} ({h})"),
        None => chain.to_string(),
    }
}

/// A status's message and, for a transport failure, the errors beneath it (where a TLS
/// alert is told).
pub fn status_chain(s: &tonic::Status) -> String {
    match std::error::Error::source(s) {
        Some(e) => format!("{}: {}", s.message(), crate::error_chain(e)),
        None => s.message().to_string(),
    }
}

/// What to say when an `http://` URL reaches a coordinator that speaks only TLS.
pub const PLAINTEXT_TO_TLS: &str =
    "the coordinator speaks TLS and this URL is http:// (plaintext): use https://";

/// Whether the server at an `http://` URL answers plaintext HTTP/2 with a TLS alert, as a
/// TLS-only coordinator does: one connection, the HTTP/2 preface, at most 7 bytes back
/// within a second. Asked only after a call failed, to say why.
pub async fn speaks_tls(url: &str) -> bool {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let Ok(uri) = url.parse::<tonic::codegen::http::Uri>() else {
        return false;
    };
    let (Some(host), Some(port)) = (uri.host(), uri.port_u16()) else {
        return false;
    };
    if uri.scheme_str() != Some("http") {
        return false;
    }
    let host = host
        .trim_start_matches('[')
        .trim_end_matches(']')
        .to_string();
    let probe = async move {
        let mut s = tokio::net::TcpStream::connect((host.as_str(), port))
            .await
            .ok()?;
        s.write_all(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n")
            .await
            .ok()?;
        let mut b = [0u8; 7];
        let n = s.read(&mut b).await.ok()?;
        // A TLS record: content type 21 (alert), protocol version 3.x.
        Some(n >= 2 && b[0] == 0x15 && b[1] == 0x03)
    };
    matches!(
        tokio::time::timeout(Duration::from_secs(1), probe).await,
        Ok(Some(true))
    )
}

/// True if an error chain is a TLS verdict that retrying cannot change (bad certificate,
/// wrong CA, a required client certificate missing).
pub fn is_tls_verdict(chain: &str) -> bool {
    let lower = chain.to_ascii_lowercase();
    [
        "invalid peer certificate",
        "unknownissuer",
        "notvalidforname",
        "certificaterequired",
        "certificate required",
        "bad certificate",
        "badcertificate",
    ]
    .iter()
    .any(|s| lower.contains(s))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_rpc_has_a_role_and_health_is_open() {
        assert_eq!(need("/grpc.health.v1.Health/Check"), Need::Open);
        assert_eq!(
            need("/rackfocus.v1.RenderFarm/Report"),
            Need::Role(Role::Worker)
        );
        assert_eq!(
            need("/rackfocus.v1.RenderFarm/Status"),
            Need::Role(Role::Client)
        );
        assert_eq!(need("/rackfocus.v1.RenderFarm/Nope"), Need::AnyToken);
        assert_eq!(need("/other.Service/Status"), Need::AnyToken);
        // Every RPC of the service, from its descriptor, is given a role.
        let set = <prost_types::FileDescriptorSet as prost::Message>::decode(
            crate::v1::FILE_DESCRIPTOR_SET,
        )
        .unwrap();
        let service = set
            .file
            .iter()
            .flat_map(|f| f.service.iter())
            .find(|s| s.name() == "RenderFarm")
            .unwrap();
        for m in &service.method {
            let path = format!("{FARM_SERVICE}{}", m.name());
            assert!(matches!(need(&path), Need::Role(_)), "{path} has no role");
        }
    }

    #[test]
    fn bearer_headers_and_digests() {
        assert_eq!(bearer_token(b"Bearer abc"), Some("abc"));
        assert_eq!(bearer_token(b"bearer  abc "), Some("abc"));
        assert_eq!(bearer_token(b"Basic abc"), None);
        assert_eq!(bearer_token(b"Bearer "), None);
        let a = TokenDigest::of("a".repeat(40).as_str());
        assert!(a.matches(&TokenDigest::of("a".repeat(40).as_str())));
        assert!(!a.matches(&TokenDigest::of("a".repeat(41).as_str())));
    }

    #[test]
    fn urls_say_what_is_wrong() {
        let plain = ClientAccess::default();
        assert!(plain.endpoint("http://127.0.0.1:1").is_ok());
        assert!(plain.endpoint("https://127.0.0.1:1").is_ok());
        for (url, says) in [
            ("ftp://127.0.0.1:1", "ftp://"),
            ("127.0.0.1:1", "no scheme"),
            ("http://", "not a URL"),
        ] {
            let e = plain.endpoint(url).unwrap_err().to_string();
            assert!(e.contains(says), "{url}: {e}");
        }
        let tls = ClientAccess {
            ca_pem: Some(b"-----BEGIN CERTIFICATE-----".to_vec()),
            ..Default::default()
        };
        let e = tls.endpoint("http://127.0.0.1:1").unwrap_err().to_string();
        assert!(e.contains("use https://"), "{e}");
    }

    #[test]
    fn token_files_are_checked_line_by_line() {
        let dir = std::env::temp_dir().join(format!("rf-tokens-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("t");
        std::fs::write(
            &f,
            format!("# farm\n\n{}\n{}\n", "x".repeat(32), "y".repeat(64)),
        )
        .unwrap();
        assert_eq!(read_token_file(&f).unwrap().len(), 2);
        std::fs::write(&f, "short\n").unwrap();
        let e = read_token_file(&f).unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("too short"), "{e}");
        std::fs::write(&f, "# nothing\n").unwrap();
        assert!(read_token_file(&f)
            .unwrap_err()
            .to_string()
            .contains("no token"));
        assert!(read_token_file(&dir)
            .unwrap_err()
            .to_string()
            .contains("not a regular file"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
