//! `rackfocus health`: asks a coordinator's gRPC health service whether it is serving, for
//! container health checks and Kubernetes exec probes (whose own gRPC probe speaks neither
//! TLS nor tokens). Exit 0 when SERVING, 1 when not serving or unreachable, 2 for bad
//! flags or files.

use super::client::block_on;
use anyhow::Result;
use std::process::ExitCode;
use std::time::Duration;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::HealthCheckRequest;

#[derive(clap::Args)]
pub struct HealthArgs {
    /// The coordinator's URL.
    #[arg(
        long,
        env = "RACKFOCUS_COORDINATOR",
        default_value = "http://127.0.0.1:7878"
    )]
    coordinator: String,
    /// The service asked about ("" asks about the server as a whole).
    #[arg(long, default_value = "rackfocus.v1.RenderFarm")]
    service: String,
    /// Seconds to wait for the answer, connecting included.
    #[arg(long, default_value_t = 3.0)]
    timeout: f64,
    #[command(flatten)]
    access: super::access::AccessArgs,
}

pub fn run(a: HealthArgs) -> Result<ExitCode> {
    if !(a.timeout.is_finite() && a.timeout > 0.0 && a.timeout <= 3600.0) {
        anyhow::bail!(
            "--timeout must be a number of seconds from 0 to 3600, not {}",
            a.timeout
        );
    }
    let access = a.access.load()?;
    let endpoint = access
        .endpoint(&a.coordinator)?
        .connect_timeout(Duration::from_secs_f64(a.timeout));
    let url = a.coordinator.clone();
    let ca_given = access.ca_pem.is_some();
    let service = a.service.clone();
    // Health checking needs no token, but a token given is sent (as every command does).
    let bearer = access.bearer();
    let asked = async move {
        let channel = endpoint.connect().await.map_err(|e| {
            let chain = rackfocus_proto::error_chain(&e);
            rackfocus_proto::access::explain_connect_error(&url, &chain, ca_given)
        })?;
        let answer = HealthClient::with_interceptor(channel, bearer)
            .check(HealthCheckRequest { service })
            .await
            .map_err(|s| format!("{}: {}", s.code(), s.message()))?;
        Ok::<_, String>(answer.into_inner().status())
    };
    let verdict =
        block_on(
            async move { tokio::time::timeout(Duration::from_secs_f64(a.timeout), asked).await },
        )?;
    let (code, line) = match verdict {
        Ok(Ok(ServingStatus::Serving)) => (0, "SERVING".to_string()),
        Ok(Ok(s)) => (
            1,
            format!(
                "the coordinator at {} is {}",
                a.coordinator,
                s.as_str_name()
            ),
        ),
        Ok(Err(why)) => (
            1,
            format!("the coordinator at {} did not answer: {why}", a.coordinator),
        ),
        Err(_) => (
            1,
            format!(
                "the coordinator at {} did not answer within {} s",
                a.coordinator, a.timeout
            ),
        ),
    };
    if code == 0 {
        println!("{line}");
    } else {
        eprintln!("rackfocus health: {line}");
    }
    Ok(ExitCode::from(code))
}
