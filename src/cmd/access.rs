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
                let tokens = read_tokens(f, "--token-file")?;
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
                let worker = read_tokens(w, "--worker-token-file")?;
                let client = read_tokens(c, "--client-token-file")?;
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

/// A token file's tokens; a file others can read is warned of (not refused).
pub fn read_tokens(path: &std::path::Path, flag: &str) -> Result<Vec<String>> {
    let tokens = access::read_token_file(path).context(flag.to_string())?;
    if let Some(w) = exposure_warning(path) {
        eprintln!("rackfocus: warning: {flag} {w}");
    }
    Ok(tokens)
}

/// Why a secret file is worth a warning: readable by others, or by a group this process
/// is not in (whoever can read it holds its tokens). Not refused: Kubernetes mounts secrets
/// 0644 unless the volume's `defaultMode` says otherwise, and with `fsGroup` a secret is
/// readable by the pod's own group, which is not warned of.
pub fn exposure_warning(path: &std::path::Path) -> Option<String> {
    use std::os::unix::fs::MetadataExt;
    let meta = std::fs::metadata(path).ok()?;
    let mode = meta.mode() & 0o777;
    let others = mode & 0o004 != 0;
    let group = mode & 0o040 != 0 && !in_own_groups(meta.gid());
    (others || group).then(|| {
        format!(
            "{} is readable by {} (mode {mode:04o}): whoever can read it holds its tokens; \
             chmod 600 it (in Kubernetes, give the secret volume defaultMode: 0400)",
            path.display(),
            if others { "others" } else { "its group" }
        )
    })
}

/// Whether `gid` is this process's group or one of its supplementary groups.
fn in_own_groups(gid: u32) -> bool {
    // SAFETY: getegid has no preconditions; getgroups writes at most `n` ids.
    if unsafe { libc::getegid() } == gid {
        return true;
    }
    let mut groups = vec![0 as libc::gid_t; 256];
    let n = unsafe { libc::getgroups(groups.len() as i32, groups.as_mut_ptr()) };
    n > 0 && groups[..n as usize].contains(&gid)
}
