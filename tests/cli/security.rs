//! Who may call what, over which transport: real coordinator, worker and client processes
//! on loopback with tokens of two roles, TLS and mutual TLS (certificates made here with
//! rcgen), and the refusal to serve an exposed farm without them.

use crate::farm::{self, coordinator_on, finish, render_reference, same_file, spheres, Proc};
use crate::util::{bin, run, stderr};
use rackfocus_proto::access::{ClientAccess, Secret};
use rackfocus_proto::v1;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;
use tonic::Code;

const WORKER_TOKEN: &str = "worker-token-0123456789abcdef0123456789abcdef";
const CLIENT_TOKEN: &str = "client-token-0123456789abcdef0123456789abcdef";
const WRONG_TOKEN: &str = "wrong-token-0123456789abcdef0123456789abcdef00";

struct Files {
    worker: PathBuf,
    client: PathBuf,
}

impl Files {
    /// The coordinator's flags that name these files.
    fn flags(&self) -> [&str; 4] {
        [
            "--worker-token-file",
            path(&self.worker),
            "--client-token-file",
            path(&self.client),
        ]
    }
}

fn token_files(dir: &Path) -> Files {
    let worker = dir.join("worker.tokens");
    let client = dir.join("client.tokens");
    std::fs::write(&worker, format!("# workers\n{WORKER_TOKEN}\n")).unwrap();
    std::fs::write(&client, format!("{CLIENT_TOKEN}\n")).unwrap();
    use std::os::unix::fs::PermissionsExt;
    for f in [&worker, &client] {
        std::fs::set_permissions(f, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    Files { worker, client }
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Calls one RPC of the farm with an empty request; the code it was answered with.
async fn call(c: &mut rackfocus_proto::access::FarmClient, rpc: &str) -> Code {
    let code = |r: Result<(), tonic::Status>| r.err().map_or(Code::Ok, |s| s.code());
    match rpc {
        "Register" => code(c.register(v1::RegisterRequest::default()).await.map(drop)),
        "Work" => code(c.work(v1::WorkRequest::default()).await.map(drop)),
        "Heartbeat" => code(c.heartbeat(v1::HeartbeatRequest::default()).await.map(drop)),
        "Report" => code(c.report(v1::UnitResult::default()).await.map(drop)),
        "ReportFailure" => code(c.report_failure(v1::UnitFailure::default()).await.map(drop)),
        "Leave" => code(c.leave(v1::LeaveRequest::default()).await.map(drop)),
        "FetchScene" => code(
            c.fetch_scene(v1::FetchSceneRequest::default())
                .await
                .map(drop),
        ),
        "UploadScene" => code(
            c.upload_scene(tokio_stream::iter(Vec::<v1::Chunk>::new()))
                .await
                .map(drop),
        ),
        "Submit" => code(c.submit(v1::SubmitRequest::default()).await.map(drop)),
        "Watch" => code(c.watch(v1::WatchRequest::default()).await.map(drop)),
        "FetchFrame" => code(
            c.fetch_frame(v1::FetchFrameRequest::default())
                .await
                .map(drop),
        ),
        "Cancel" => code(c.cancel(v1::CancelRequest::default()).await.map(drop)),
        "Status" => code(c.status(v1::StatusRequest::default()).await.map(drop)),
        other => panic!("no such RPC {other}"),
    }
}

const WORKER_RPCS: [&str; 7] = [
    "Register",
    "Work",
    "Heartbeat",
    "Report",
    "ReportFailure",
    "Leave",
    "FetchScene",
];
const CLIENT_RPCS: [&str; 6] = [
    "UploadScene",
    "Submit",
    "Watch",
    "FetchFrame",
    "Cancel",
    "Status",
];

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

async fn client(url: &str, token: Option<&str>) -> rackfocus_proto::access::FarmClient {
    let access = ClientAccess {
        token: token.map(|t| Secret::new(t.to_string())),
        ..Default::default()
    };
    let ch = access.endpoint(url).unwrap().connect().await.unwrap();
    access.client(ch)
}

#[test]
fn every_rpc_refuses_no_token_a_wrong_one_and_the_other_roles() {
    let dir = tempfile::tempdir().unwrap();
    let t = token_files(dir.path());
    let (_c, url) = farm::coordinator(dir.path(), &t.flags());
    rt().block_on(async {
        for (token, allowed) in [
            (None, &[][..]),
            (Some(WRONG_TOKEN), &[][..]),
            (Some(WORKER_TOKEN), &WORKER_RPCS[..]),
            (Some(CLIENT_TOKEN), &CLIENT_RPCS[..]),
        ] {
            let mut c = client(&url, token).await;
            for rpc in WORKER_RPCS.iter().chain(CLIENT_RPCS.iter()) {
                let got = call(&mut c, rpc).await;
                let who = token.map_or("no token", |t| &t[..6]);
                if allowed.contains(rpc) {
                    assert!(
                        !matches!(got, Code::Unauthenticated | Code::PermissionDenied),
                        "{rpc} with {who}: refused ({got:?})"
                    );
                } else {
                    let want = match token {
                        Some(WORKER_TOKEN) | Some(CLIENT_TOKEN) => Code::PermissionDenied,
                        _ => Code::Unauthenticated,
                    };
                    assert_eq!(got, want, "{rpc} with {who}");
                }
            }
        }
        // Health checking stays open for probes.
        let ch = tonic::transport::Endpoint::from_shared(url.clone())
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut h = tonic_health::pb::health_client::HealthClient::new(ch);
        let r = h
            .check(tonic_health::pb::HealthCheckRequest {
                service: String::new(),
            })
            .await
            .expect("health needs no token");
        assert_eq!(r.into_inner().status, 1, "SERVING");
    });

    // The CLI says which flag or variable to set.
    let o = run(
        &["status", "--coordinator", &url, "--connect-timeout", "1"],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("RACKFOCUS_TOKEN"), "{}", stderr(&o));
    let o = Command::new(bin())
        .args(["status", "--coordinator", &url, "--connect-timeout", "1"])
        .env("RACKFOCUS_TOKEN", WORKER_TOKEN)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--client-token-file"), "{}", stderr(&o));
    // A worker with a client token is refused and exits, saying why.
    let o = Command::new(bin())
        .args(["worker", "--coordinator", &url, "--log", "warn"])
        .args(["--token-file", path(&t.client)])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("worker tokens"), "{}", stderr(&o));
}

/// A CA, and a leaf it signed for `names` (server) or a client certificate.
struct Pki {
    ca: PathBuf,
    cert: PathBuf,
    key: PathBuf,
}

fn pki(dir: &Path, tag: &str, names: &[&str]) -> Pki {
    use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, Issuer, KeyPair};
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params
        .distinguished_name
        .push(DnType::CommonName, format!("rackfocus test CA {tag}"));
    let ca_key = KeyPair::generate().unwrap();
    let ca_cert = ca_params.self_signed(&ca_key).unwrap();
    let issuer = Issuer::new(ca_params, ca_key);
    let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
    let mut leaf = CertificateParams::new(names).unwrap();
    leaf.distinguished_name
        .push(DnType::CommonName, format!("rackfocus test {tag}"));
    let key = KeyPair::generate().unwrap();
    let cert = leaf.signed_by(&key, &issuer).unwrap();
    let p = Pki {
        ca: dir.join(format!("{tag}-ca.pem")),
        cert: dir.join(format!("{tag}.pem")),
        key: dir.join(format!("{tag}.key")),
    };
    std::fs::write(&p.ca, ca_cert.pem()).unwrap();
    std::fs::write(&p.cert, cert.pem()).unwrap();
    std::fs::write(&p.key, key.serialize_pem()).unwrap();
    p
}

fn status_with(url: &str, extra: &[&str]) -> std::process::Output {
    Command::new(bin())
        .args(["status", "--coordinator", url, "--connect-timeout", "2"])
        .args(extra)
        .env("RACKFOCUS_TOKEN", CLIENT_TOKEN)
        .output()
        .unwrap()
}

#[test]
fn tls_and_mutual_tls_work_over_https_and_fail_clearly_otherwise() {
    let dir = tempfile::tempdir().unwrap();
    let t = token_files(dir.path());
    let server = pki(dir.path(), "server", &["localhost", "127.0.0.1"]);
    let other = pki(dir.path(), "other", &["localhost"]);
    let clients = pki(dir.path(), "client", &["rackfocus-client"]);
    let tokens = t.flags();
    let tls = [
        "--tls-cert",
        path(&server.cert),
        "--tls-key",
        path(&server.key),
    ];
    let (_c, url) = coordinator_on(dir.path(), "127.0.0.1:0", &[&tokens[..], &tls[..]].concat());
    let https = url.replace("http://127.0.0.1:", "https://localhost:");
    let ca = ["--tls-ca", path(&server.ca)];

    let o = status_with(&https, &ca);
    assert!(o.status.success(), "TLS status: {}", stderr(&o));
    // `health` (the probes' command) speaks TLS, and needs no token.
    let o = run(
        &[
            "health",
            "--coordinator",
            &https,
            "--tls-ca",
            path(&server.ca),
        ],
        Path::new("."),
    );
    assert_eq!(o.status.code(), Some(0), "TLS health: {}", stderr(&o));
    let o = run(
        &[
            "health",
            "--coordinator",
            &https,
            "--tls-ca",
            path(&other.ca),
        ],
        Path::new("."),
    );
    assert_eq!(o.status.code(), Some(1), "wrong CA: {}", stderr(&o));
    assert!(
        stderr(&o).contains("not signed by the CA"),
        "{}",
        stderr(&o)
    );
    let o = status_with(&url, &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("https://"),
        "plaintext URL: {}",
        stderr(&o)
    );
    let o = status_with(&https, &["--tls-ca", path(&other.ca)]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("not signed by the CA"),
        "wrong CA: {}",
        stderr(&o)
    );
    let o = status_with(&url.replace("http://", "ftp://"), &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("ftp://"), "{}", stderr(&o));

    // Mutual TLS: a caller without a certificate from the client CA is turned away.
    let dir2 = tempfile::tempdir().unwrap();
    let mtls = [&tls[..], &["--client-ca", path(&clients.ca)]].concat();
    let (_m, murl) = coordinator_on(
        dir2.path(),
        "127.0.0.1:0",
        &[&tokens[..], &mtls[..]].concat(),
    );
    let mhttps = murl.replace("http://127.0.0.1:", "https://localhost:");
    let o = status_with(&mhttps, &ca);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).to_lowercase().contains("certificate"),
        "no client certificate: {}",
        stderr(&o)
    );
    let id = [
        "--tls-cert",
        path(&clients.cert),
        "--tls-key",
        path(&clients.key),
    ];
    let o = status_with(&mhttps, &[&ca[..], &id[..]].concat());
    assert!(o.status.success(), "mTLS status: {}", stderr(&o));

    // A frame rendered through tokens and mutual TLS is the frame `render` makes.
    let size = ["--width", "40", "--height", "30", "--spp", "8"];
    let reference = render_reference(dir2.path(), &spheres(), &size);
    let _w = Proc(
        Command::new(bin())
            .args([
                "worker",
                "--coordinator",
                &mhttps,
                "--threads",
                "1",
                "--log",
                "warn",
            ])
            .args(["--token-file", path(&t.worker)])
            .args([&ca[..], &id[..]].concat())
            .stdin(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let out = dir2.path().join("mtls.exr");
    let p = Proc(
        Command::new(bin())
            .args(["submit", &spheres(), "--coordinator", &mhttps, "-o"])
            .arg(&out)
            .args(size)
            .args(["--token-file", path(&t.client)])
            .args([&ca[..], &id[..]].concat())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    finish(p, Duration::from_secs(120));
    assert!(
        same_file(&reference, &out),
        "the mTLS frame differs from render's"
    );
}

#[test]
fn an_exposed_listener_without_tokens_and_tls_refuses_to_start() {
    let dir = tempfile::tempdir().unwrap();
    let t = token_files(dir.path());
    let out = dir.path().join("frames");
    let start = |extra: &[&str]| {
        Command::new(bin())
            .args(["coordinator", "--listen", "0.0.0.0:0", "--log", "warn"])
            .arg("--output-dir")
            .arg(&out)
            .args(extra)
            .stdin(Stdio::null())
            .output()
            .unwrap()
    };
    let o = start(&[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--insecure"), "{}", stderr(&o));
    let o = start(&t.flags());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("TLS (--tls-cert"), "{}", stderr(&o));
    assert!(!out.exists(), "nothing is created by a refused start");
}

/// A worker with a valid token that returns zero radiance (with the right sample counts,
/// so every check of shape passes) for each unit it is given, until it is cut off.
async fn lying_worker(url: String) -> u64 {
    use rackfocus_core::film::{Aovs, Film};
    let mut c = client(&url, Some(WORKER_TOKEN)).await;
    let reg = c
        .register(v1::RegisterRequest {
            name: "liar".into(),
            threads: 2,
            protocol_version: rackfocus_proto::PROTOCOL_VERSION,
            build_id: rackfocus_core::build_id().into(),
            capacity: 4,
        })
        .await
        .unwrap()
        .into_inner();
    let token = reg.session_token.clone();
    let mut units = c
        .work(v1::WorkRequest {
            worker_id: reg.worker_id,
            session_token: token.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    while let Ok(Ok(Some(u))) = tokio::time::timeout(Duration::from_secs(5), units.message()).await
    {
        let t = u.tile.unwrap();
        let mut film = Film::new(t.x0, t.y0, t.width, t.height, Aovs::default());
        for p in &mut film.pixels {
            p.count = u.s1 - u.s0;
        }
        let (px, aov) = rackfocus_proto::encode_film(&film);
        let _ = c
            .report(v1::UnitResult {
                worker_id: reg.worker_id,
                job_id: u.job_id,
                unit_id: u.unit_id,
                attempt: u.attempt,
                frame: u.frame,
                tile: u.tile,
                s0: u.s0,
                s1: u.s1,
                pixel_sums: px.into(),
                aov_sums: aov.into(),
                trace_seconds: 0.01,
                session_token: token.clone(),
                run_id: u.run_id,
                scene_hash: u.scene_hash.clone(),
                ..Default::default()
            })
            .await;
        let _ = c
            .heartbeat(v1::HeartbeatRequest {
                worker_id: reg.worker_id,
                stats: None,
                session_token: token.clone(),
            })
            .await;
    }
    reg.worker_id
}

#[test]
fn a_worker_with_a_valid_token_returning_wrong_sums_is_quarantined_and_named() {
    let dir = tempfile::tempdir().unwrap();
    let t = token_files(dir.path());
    let (_c, url) = farm::coordinator(dir.path(), &t.flags());
    let size = ["--width", "48", "--height", "32", "--spp", "16"];
    let reference = render_reference(dir.path(), &spheres(), &size);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let liar = rt.spawn(lying_worker(url.clone()));
    std::thread::sleep(Duration::from_millis(300));
    let honest: Vec<Proc> = (0..2)
        .map(|_| {
            Proc(
                Command::new(bin())
                    .args([
                        "worker",
                        "--coordinator",
                        &url,
                        "--threads",
                        "1",
                        "--log",
                        "warn",
                    ])
                    .env("RACKFOCUS_TOKEN", WORKER_TOKEN)
                    .stdin(Stdio::null())
                    .spawn()
                    .unwrap(),
            )
        })
        .collect();
    std::thread::sleep(Duration::from_millis(500));
    let out = dir.path().join("checked.exr");
    let p = Proc(
        Command::new(bin())
            .args(["submit", &spheres(), "--coordinator", &url, "-o"])
            .arg(&out)
            .args(size)
            .args(["--tile", "16", "--samples-per-unit", "4"])
            .env("RACKFOCUS_TOKEN", CLIENT_TOKEN)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    finish(p, Duration::from_secs(120));
    assert!(
        same_file(&reference, &out),
        "the checked frame differs from render's"
    );
    let liar_id = rt.block_on(liar).unwrap();
    let o = status_with(&url, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = crate::util::stdout(&o);
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with(&format!("worker {liar_id} ")))
        .unwrap_or_else(|| panic!("no line for the liar in:\n{text}"));
    assert!(line.ends_with(", quarantined"), "{line}");
    let o = status_with(&url, &["--json"]);
    let st = crate::util::json(&o);
    let w = st["workers"]
        .as_array()
        .unwrap()
        .iter()
        .find(|w| w["id"] == liar_id)
        .unwrap();
    assert_eq!(w["quarantined"], true);
    assert_eq!(w["quarantine"]["job"], 1);
    assert_ne!(w["quarantine"]["digest"], w["quarantine"]["agreed_digest"]);
    assert!(st["checks_failed"].as_u64().unwrap() >= 1);
    drop(honest);
}

/// Issue 28, case 7: an `http://` URL against a TLS coordinator is named as such whatever
/// the failure looks like (a submit's upload saw only "operation was canceled"), and an
/// `https://` URL without `--tls-ca` is not blamed on a CA never given.
#[test]
fn tls_mistakes_are_named_whatever_the_failure() {
    let dir = tempfile::tempdir().unwrap();
    let t = token_files(dir.path());
    let server = pki(dir.path(), "server", &["localhost", "127.0.0.1"]);
    let tls = [
        "--tls-cert",
        path(&server.cert),
        "--tls-key",
        path(&server.key),
    ];
    let (_c, url) = coordinator_on(
        dir.path(),
        "127.0.0.1:0",
        &[&t.flags()[..], &tls[..]].concat(),
    );
    let o = Command::new(bin())
        .args(["submit", &spheres(), "--coordinator", &url, "-o"])
        .arg(dir.path().join("x.exr"))
        .args([
            "--width",
            "16",
            "--height",
            "16",
            "--spp",
            "1",
            "--connect-timeout",
            "2",
        ])
        .env("RACKFOCUS_TOKEN", CLIENT_TOKEN)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("use https://"), "{}", stderr(&o));
    let https = url.replace("http://127.0.0.1:", "https://localhost:");
    let o = status_with(&https, &[]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(e.contains("not signed by a CA this system trusts"), "{e}");
    assert!(!e.contains("the CA given"), "{e}");
}
