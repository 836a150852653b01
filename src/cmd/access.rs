//! The security flags: a worker's or client's token and TLS files, the coordinator's token
//! files and certificate, and `rackfocus token`, which makes a token.

use anyhow::{bail, Context, Result};
use rackfocus_coordinator::{ServerTls, Tokens};
use rackfocus_proto::access::{self, ClientAccess, Secret, TOKEN_ENV};
use std::path::PathBuf;

/// How a worker or client proves who it is and checks the coordinator.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct AccessArgs {
    /// A file holding this side's token (its first token line); otherwise the
    /// RACKFOCUS_TOKEN environment variable, if set.
    #[arg(long, value_name = "FILE", env = "RACKFOCUS_TOKEN_FILE")]
    token_file: Option<PathBuf>,
    /// The CA certificate (PEM) that signed the coordinator's certificate, for an https://
    /// coordinator [default: the system's roots].
    #[arg(long, value_name = "PEM", env = "RACKFOCUS_TLS_CA")]
    tls_ca: Option<PathBuf>,
    /// This side's certificate chain (PEM), for a coordinator that requires one (--client-ca).
    #[arg(
        long,
        value_name = "PEM",
        requires = "tls_key",
        env = "RACKFOCUS_TLS_CERT"
    )]
    tls_cert: Option<PathBuf>,
    /// The key (PEM) of --tls-cert.
    #[arg(
        long,
        value_name = "PEM",
        requires = "tls_cert",
        env = "RACKFOCUS_TLS_KEY"
    )]
    tls_key: Option<PathBuf>,
}

impl AccessArgs {
    /// Reads the files named; every error names its flag and file.
    pub fn load(&self) -> Result<ClientAccess> {
        let token = match &self.token_file {
            Some(f) => {
                let tokens = access::read_token_file(f).context("--token-file")?;
                Some(tokens[0].clone())
            }
            None => match std::env::var(TOKEN_ENV) {
                Ok(t) if !t.trim().is_empty() => {
                    let t = t.trim().to_string();
                    access::check_token(&t).map_err(|m| anyhow::anyhow!("{TOKEN_ENV}: {m}"))?;
                    Some(t)
                }
                _ => None,
            },
        };
        let ca_pem = match &self.tls_ca {
            Some(p) => Some(access::read_pem("--tls-ca", p)?),
            None => None,
        };
        let identity = match (&self.tls_cert, &self.tls_key) {
            (Some(c), Some(k)) => Some((
                access::read_pem("--tls-cert", c)?,
                access::read_pem("--tls-key", k)?,
            )),
            _ => None,
        };
        Ok(ClientAccess {
            token: token.map(Secret::new),
            ca_pem,
            identity,
        })
    }
}

/// Who may call the coordinator, and its TLS.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct ServerAccessArgs {
    /// Tokens that may act as workers (register, take units, report), one a line.
    /// With it, every request needs a token; give the same file to --client-token-file for
    /// one token of both roles.
    #[arg(long, value_name = "FILE", requires = "client_token_file")]
    worker_token_file: Option<PathBuf>,
    /// Tokens that may act as clients (submit, watch, fetch frames, cancel, status), one a line.
    #[arg(long, value_name = "FILE", requires = "worker_token_file")]
    client_token_file: Option<PathBuf>,
    /// The coordinator's certificate chain (PEM): it serves TLS only (https://).
    #[arg(long, value_name = "PEM", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// The key (PEM) of --tls-cert.
    #[arg(long, value_name = "PEM", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Require every caller to present a certificate signed by this CA (mutual TLS).
    #[arg(long, value_name = "PEM", requires = "tls_cert")]
    client_ca: Option<PathBuf>,
    /// Serve a non-loopback address without tokens or TLS: anyone who can reach the port
    /// can submit jobs and report results.
    #[arg(long)]
    pub insecure: bool,
}

impl ServerAccessArgs {
    pub fn tokens(&self) -> Result<Option<Tokens>> {
        match (&self.worker_token_file, &self.client_token_file) {
            (Some(w), Some(c)) => {
                let worker = access::read_token_file(w).context("--worker-token-file")?;
                let client = access::read_token_file(c).context("--client-token-file")?;
                Ok(Some(Tokens::new(&worker, &client)))
            }
            (None, None) => Ok(None),
            _ => bail!("--worker-token-file and --client-token-file go together"),
        }
    }

    pub fn tls(&self) -> Result<Option<ServerTls>> {
        let (Some(cert), Some(key)) = (&self.tls_cert, &self.tls_key) else {
            return Ok(None);
        };
        Ok(Some(ServerTls {
            cert_pem: access::read_pem("--tls-cert", cert)?,
            key_pem: access::read_pem("--tls-key", key)?,
            client_ca_pem: match &self.client_ca {
                Some(p) => Some(access::read_pem("--client-ca", p)?),
                None => None,
            },
        }))
    }
}

/// A new token: 256 random bits as 64 hex digits.
pub fn new_token() -> Result<String> {
    let mut bytes = [0u8; 32];
    getrandom::fill(&mut bytes).map_err(|e| anyhow::anyhow!("no randomness: {e}"))?;
    Ok(rackfocus_proto::hex(&bytes))
}

/// `rackfocus token`: prints a new token, for a token file.
#[derive(clap::Args)]
pub struct TokenArgs {}

pub fn run_token(_: TokenArgs) -> Result<()> {
    println!("{}", new_token()?);
    Ok(())
}
