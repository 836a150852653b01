//! deploy/, checked without a container runtime or a cluster: the Kubernetes manifests
//! against the Kubernetes schemas (strictly) and the compose file against the compose
//! specification, where the validators are installed (`.ci/run` installs them); the
//! kustomizations' files; and the farms the compose file and the manifests describe, run
//! as local processes with their exact command lines and environment. Only what a
//! container would give differently is changed: container paths become folders of the
//! test (secrets from `deploy/make-secrets.sh`), service names become `localhost`, and
//! fixed ports become free ones. The frames must equal `render`'s.

use crate::farm::{finish, render_reference, same_file, signal, wait_exit, Proc};
use crate::ops::{http_get, sample};
use crate::util::{bin, repo, run, skip, stderr, tool};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use yaml_rust2::{Yaml, YamlLoader};

/// The Kubernetes versions the manifests are validated against: the oldest with every
/// field they use as stable (`backoffLimitPerIndex`: 1.33) and the newest the pinned
/// validator knows.
const KUBERNETES: [&str; 2] = ["1.33.0", "1.37.0"];

fn yaml(path: &Path) -> Vec<Yaml> {
    let text = std::fs::read_to_string(path).unwrap();
    YamlLoader::load_from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn strs(y: &Yaml) -> Vec<String> {
    y.as_vec()
        .map(|v| {
            v.iter()
                .filter_map(|s| s.as_str())
                .map(str::to_string)
                .collect()
        })
        .unwrap_or_default()
}

fn manifests() -> Vec<PathBuf> {
    let mut out = Vec::new();
    for dir in ["deploy/k8s", "deploy/k8s/animation"] {
        for e in std::fs::read_dir(repo().join(dir)).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().to_string();
            if name.ends_with(".yaml") && name != "kustomization.yaml" {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

#[test]
fn the_manifests_validate_strictly_against_the_kubernetes_schemas() {
    let Some(kv) = tool("kubernetes-validate", "it validates the manifests offline") else {
        return;
    };
    let files = manifests();
    assert!(files.len() >= 8, "{files:?}");
    for k in KUBERNETES {
        let o = Command::new(&kv)
            .args(["--strict", "-k", k])
            .args(&files)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "Kubernetes {k}:\n{}{}",
            stderr(&o),
            crate::util::stdout(&o)
        );
    }
    // The validator is strict: a field Kubernetes does not know fails it.
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(repo().join("deploy/k8s/worker-deployment.yaml")).unwrap();
    let bad = dir.path().join("bad.yaml");
    std::fs::write(
        &bad,
        text.replace("  replicas: 2\n", "  replicas: 2\n  replica: 3\n"),
    )
    .unwrap();
    let o = Command::new(&kv)
        .args(["--strict", "-k", KUBERNETES[1]])
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!o.status.success(), "an unknown field passed");
}

#[test]
fn the_compose_file_follows_the_compose_specification() {
    let Some(cj) = tool(
        "check-jsonschema",
        "it carries the compose specification's schema",
    ) else {
        return;
    };
    let compose = repo().join("deploy/compose.yaml");
    let o = Command::new(&cj)
        .args(["--builtin-schema", "vendor.compose-spec"])
        .arg(&compose)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{}{}",
        stderr(&o),
        crate::util::stdout(&o)
    );
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("compose.yaml");
    let text = std::fs::read_to_string(&compose).unwrap();
    std::fs::write(
        &bad,
        text.replace(
            "    stop_grace_period: 30s\n",
            "    stop_grace_perod: 30s\n",
        ),
    )
    .unwrap();
    let o = Command::new(&cj)
        .args(["--builtin-schema", "vendor.compose-spec"])
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!o.status.success(), "a misspelt key passed");
}

/// Runs deploy/make-secrets.sh into `dir`; `None` (with a reason) without openssl.
fn make_secrets(dir: &Path) -> Option<PathBuf> {
    tool("openssl", "make-secrets.sh makes the certificates with it")?;
    let secrets = dir.join("secrets");
    let o = Command::new("bash")
        .arg(repo().join("deploy/make-secrets.sh"))
        .arg(&secrets)
        .env("RACKFOCUS", bin())
        .output()
        .unwrap();
    assert!(o.status.success(), "make-secrets.sh: {}", stderr(&o));
    // It never overwrites what a user has.
    let again = Command::new("bash")
        .arg(repo().join("deploy/make-secrets.sh"))
        .arg(&secrets)
        .env("RACKFOCUS", bin())
        .output()
        .unwrap();
    assert_eq!(again.status.code(), Some(2), "{}", stderr(&again));
    assert!(
        stderr(&again).contains("not overwriting"),
        "{}",
        stderr(&again)
    );
    Some(secrets)
}

/// The secretGenerator of a kustomization: secret name -> (key -> file in secrets/).
fn generated_secrets(k: &Yaml) -> BTreeMap<String, BTreeMap<String, String>> {
    let mut out = BTreeMap::new();
    for g in k["secretGenerator"].as_vec().into_iter().flatten() {
        let mut keys = BTreeMap::new();
        for f in strs(&g["files"]) {
            let (key, file) = f.split_once('=').unwrap();
            keys.insert(
                key.to_string(),
                file.trim_start_matches("secrets/").to_string(),
            );
        }
        out.insert(g["name"].as_str().unwrap().to_string(), keys);
    }
    out
}

#[test]
fn the_kustomizations_name_every_manifest_and_the_secrets_make_secrets_writes() {
    let dir = tempfile::tempdir().unwrap();
    for sub in ["deploy/k8s", "deploy/k8s/animation"] {
        let k = &yaml(&repo().join(sub).join("kustomization.yaml"))[0];
        let listed = strs(&k["resources"]);
        let mut present: Vec<String> = std::fs::read_dir(repo().join(sub))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
            .filter(|n| n.ends_with(".yaml") && n != "kustomization.yaml")
            .collect();
        present.sort();
        let mut sorted = listed.clone();
        sorted.sort();
        assert_eq!(sorted, present, "{sub}: resources and files differ");
    }
    let Some(secrets) = make_secrets(dir.path()) else {
        return;
    };
    let k = &yaml(&repo().join("deploy/k8s/kustomization.yaml"))[0];
    for (name, keys) in generated_secrets(k) {
        for file in keys.values() {
            assert!(
                secrets.join(file).is_file(),
                "{name}: make-secrets.sh wrote no {file}"
            );
        }
    }
    let compose = &yaml(&repo().join("deploy/compose.yaml"))[0];
    for (name, s) in compose["secrets"].as_hash().unwrap() {
        let file = s["file"].as_str().unwrap().trim_start_matches("./secrets/");
        assert!(
            secrets.join(file).is_file(),
            "{name:?}: make-secrets.sh wrote no {file}"
        );
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("0.0.0.0:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// How container paths, names and ports map onto this test's processes: substring
/// replacements applied in order (longest first).
#[derive(Clone, Default)]
struct Local(Vec<(String, String)>);

impl Local {
    fn add(&mut self, from: impl Into<String>, to: impl Into<String>) {
        self.0.push((from.into(), to.into()));
        self.0.sort_by_key(|(f, _)| std::cmp::Reverse(f.len()));
    }
    /// One pass over `s`: at each position the longest match is replaced, and what a
    /// replacement wrote is never matched again.
    fn apply(&self, s: &str) -> String {
        let mut out = String::new();
        let mut rest = s;
        while let Some(c) = rest.chars().next() {
            match self.0.iter().find(|(f, _)| rest.starts_with(f.as_str())) {
                Some((f, t)) => {
                    out.push_str(t);
                    rest = &rest[f.len()..];
                }
                None => {
                    out.push(c);
                    rest = &rest[c.len_utf8()..];
                }
            }
        }
        out
    }
}

/// Starts `rackfocus ARGS` (a container's args after the entry point) with `env`.
fn start(args: &[String], env: &[(String, String)], local: &Local) -> Proc {
    let child = Command::new(bin())
        .args(args.iter().map(|a| local.apply(a)))
        .envs(env.iter().map(|(k, v)| (k.clone(), local.apply(v))))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    Proc(child)
}

/// Runs a probe command (`rackfocus health ...`) until it exits 0.
fn wait_healthy(probe: &[String], env: &[(String, String)], local: &Local) {
    assert_eq!(
        probe.first().map(String::as_str),
        Some("rackfocus"),
        "{probe:?}"
    );
    let t = Instant::now();
    loop {
        let o = Command::new(bin())
            .args(probe[1..].iter().map(|a| local.apply(a)))
            .envs(env.iter().map(|(k, v)| (k.clone(), local.apply(v))))
            .output()
            .unwrap();
        if o.status.success() {
            return;
        }
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "never healthy: {}",
            stderr(&o)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Submits a small spheres-dof with the client environment and checks the frame; then
/// reads the coordinator's metrics with the metrics token.
fn submit_and_check(
    dir: &Path,
    env: &[(String, String)],
    local: &Local,
    metrics: u16,
    token: &str,
) {
    let size = ["--width", "160", "--height", "120", "--spp", "32"];
    let scene = repo().join("scenes/spheres-dof.toml");
    let reference = render_reference(dir, scene.to_str().unwrap(), &size);
    let out = dir.join("farm.exr");
    let sub = Command::new(bin())
        .arg("submit")
        .arg(&scene)
        .args(size)
        .arg("-o")
        .arg(&out)
        .envs(env.iter().map(|(k, v)| (k.clone(), local.apply(v))))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    finish(Proc(sub), Duration::from_secs(180));
    assert!(
        same_file(&reference, &out),
        "the farm's frame differs from render's"
    );
    check_view(local, env);
    let addr = format!("127.0.0.1:{metrics}");
    assert_eq!(http_get(&addr, "/metrics", None).0, 401);
    let (code, body) = http_get(&addr, "/metrics", Some(token));
    assert_eq!(code, 200, "{body}");
    assert!(
        sample(&body, "rackfocus_units_merged_total", "").unwrap() > 0.0,
        "{body}"
    );
}

/// The live view answers over TLS: the farm's JSON with the client token, 401 without
/// (through curl, where installed).
fn check_view(local: &Local, env: &[(String, String)]) {
    let Some(curl) = tool("curl", "it fetches the live view over TLS") else {
        return;
    };
    let get = |k: &str| {
        env.iter()
            .find(|(n, _)| n == k)
            .map(|(_, v)| local.apply(v))
            .unwrap()
    };
    let (ca, token_file) = (get("RACKFOCUS_TLS_CA"), get("RACKFOCUS_TOKEN_FILE"));
    let token = std::fs::read_to_string(token_file).unwrap();
    let url = local.apply("https://localhost:8080/api/farm");
    let fetch = |auth: Option<&str>| {
        let mut c = Command::new(&curl);
        c.args(["-s", "-w", "\n%{http_code}", "--cacert", &ca, &url]);
        if let Some(t) = auth {
            c.args(["-H", &format!("Authorization: Bearer {}", t.trim())]);
        }
        let o = c.output().unwrap();
        crate::util::stdout(&o)
    };
    let body = fetch(Some(&token));
    assert!(
        body.ends_with("\n200") && body.contains("\"jobs\""),
        "the view: {body}"
    );
    assert!(fetch(None).ends_with("\n401"), "the view without a token");
}

/// Stops a process with SIGTERM and checks it exits cleanly within `grace`.
fn stop_within(mut p: Proc, grace: Duration, what: &str) {
    signal(&p.0, libc::SIGTERM);
    let s =
        wait_exit(&mut p.0, grace).unwrap_or_else(|| panic!("{what} outlived its grace period"));
    assert!(s.success(), "{what}: {s}");
}

fn env_of(y: &Yaml) -> Vec<(String, String)> {
    if let Some(h) = y.as_hash() {
        return h
            .iter()
            .map(|(k, v)| {
                (
                    k.as_str().unwrap().to_string(),
                    v.as_str().unwrap().to_string(),
                )
            })
            .collect();
    }
    y.as_vec()
        .into_iter()
        .flatten()
        .map(|e| {
            (
                e["name"].as_str().unwrap().into(),
                e["value"].as_str().unwrap().into(),
            )
        })
        .collect()
}

fn seconds(s: &str) -> Duration {
    let (n, unit) = s.split_at(s.find(|c: char| !c.is_ascii_digit()).unwrap_or(s.len()));
    let n: u64 = n.parse().unwrap();
    Duration::from_secs(if unit == "m" { n * 60 } else { n })
}

#[test]
fn the_compose_farm_run_as_processes_renders_what_render_renders() {
    let dir = tempfile::tempdir().unwrap();
    let Some(secrets) = make_secrets(dir.path()) else {
        return;
    };
    let compose = &yaml(&repo().join("deploy/compose.yaml"))[0];
    let svc = &compose["services"];
    let mut local = Local::default();
    for (name, s) in compose["secrets"].as_hash().unwrap() {
        let file = s["file"].as_str().unwrap().trim_start_matches("./secrets/");
        local.add(
            format!("/run/secrets/{}", name.as_str().unwrap()),
            secrets.join(file).to_str().unwrap(),
        );
    }
    local.add("/data", dir.path().join("data").to_str().unwrap());
    let (grpc, metrics) = (free_port(), free_port());
    local.add("0.0.0.0:7878", format!("0.0.0.0:{grpc}"));
    local.add(
        "https://localhost:7878",
        format!("https://localhost:{grpc}"),
    );
    local.add(
        "https://coordinator:7878",
        format!("https://localhost:{grpc}"),
    );
    let view = free_port();
    local.add("0.0.0.0:8080", format!("0.0.0.0:{view}"));
    local.add(
        "https://localhost:8080",
        format!("https://localhost:{view}"),
    );
    let mut coord_local = local.clone();
    coord_local.add("0.0.0.0:9100", format!("0.0.0.0:{metrics}"));

    let coord_env = env_of(&svc["coordinator"]["environment"]);
    let coordinator = start(
        &strs(&svc["coordinator"]["command"]),
        &coord_env,
        &coord_local,
    );
    // The image's HEALTHCHECK, with the coordinator's environment.
    let dockerfile = std::fs::read_to_string(repo().join("deploy/Dockerfile")).unwrap();
    let check: Vec<String> = dockerfile
        .lines()
        .skip_while(|l| !l.starts_with("HEALTHCHECK"))
        .find_map(|l| l.trim().strip_prefix("CMD "))
        .map(|json| serde_json::from_str(json).unwrap())
        .expect("the Dockerfile has a HEALTHCHECK");
    wait_healthy(&check, &coord_env, &coord_local);
    let workers: Vec<Proc> = (0..2)
        .map(|_| {
            let mut l = local.clone();
            l.add("0.0.0.0:9100", format!("0.0.0.0:{}", free_port()));
            start(&strs(&svc["worker"]["command"]), &[], &l)
        })
        .collect();
    let token = std::fs::read_to_string(secrets.join("metrics-token")).unwrap();
    submit_and_check(
        dir.path(),
        &env_of(&svc["client"]["environment"]),
        &local,
        metrics,
        token.trim(),
    );
    let grace = seconds(svc["worker"]["stop_grace_period"].as_str().unwrap());
    for w in workers {
        stop_within(w, grace, "a worker");
    }
    let grace = seconds(svc["coordinator"]["stop_grace_period"].as_str().unwrap());
    stop_within(coordinator, grace, "the coordinator");
}

/// A pod template's container and how its paths map here: secret mounts to the files of
/// the kustomization's secretGenerator, other volumes to folders of the test.
fn pod(manifest: &str, dir: &Path, secrets: &Path, local: &mut Local) -> Yaml {
    let k = &yaml(&repo().join("deploy/k8s/kustomization.yaml"))[0];
    let generated = generated_secrets(k);
    let doc = yaml(&repo().join("deploy/k8s").join(manifest)).remove(0);
    let spec = &doc["spec"]["template"]["spec"];
    let c = spec["containers"][0].clone();
    for m in c["volumeMounts"].as_vec().unwrap() {
        let mount = m["mountPath"].as_str().unwrap();
        let name = m["name"].as_str().unwrap();
        let vol = spec["volumes"]
            .as_vec()
            .into_iter()
            .flatten()
            .find(|v| v["name"].as_str() == Some(name));
        match vol.map(|v| &v["secret"]) {
            Some(s) if !s.is_badvalue() => {
                let keys = &generated[s["secretName"].as_str().unwrap()];
                for (key, file) in keys {
                    local.add(
                        format!("{mount}/{key}"),
                        secrets.join(file).to_str().unwrap(),
                    );
                }
            }
            _ => {
                let d = dir.join(format!("volume-{name}"));
                std::fs::create_dir_all(&d).unwrap();
                local.add(mount, d.to_str().unwrap());
            }
        }
    }
    doc
}

#[test]
fn the_kubernetes_farm_run_as_processes_renders_what_render_renders() {
    let dir = tempfile::tempdir().unwrap();
    let Some(secrets) = make_secrets(dir.path()) else {
        return;
    };
    let (grpc, metrics) = (free_port(), free_port());
    let mut base = Local::default();
    base.add("0.0.0.0:7878", format!("0.0.0.0:{grpc}"));
    base.add(
        "https://localhost:7878",
        format!("https://localhost:{grpc}"),
    );
    base.add(
        "https://rackfocus-coordinator:7878",
        format!("https://localhost:{grpc}"),
    );
    let view = free_port();
    base.add("0.0.0.0:8080", format!("0.0.0.0:{view}"));
    base.add(
        "https://localhost:8080",
        format!("https://localhost:{view}"),
    );
    let mut cl = base.clone();
    cl.add("0.0.0.0:9100", format!("0.0.0.0:{metrics}"));
    let sts = pod(
        "coordinator-statefulset.yaml",
        &dir.path().join("coordinator"),
        &secrets,
        &mut cl,
    );
    let c = &sts["spec"]["template"]["spec"]["containers"][0];
    let env = env_of(&c["env"]);
    let coordinator = start(&strs(&c["args"]), &env, &cl);
    wait_healthy(&strs(&c["readinessProbe"]["exec"]["command"]), &env, &cl);
    wait_healthy(&strs(&c["livenessProbe"]["exec"]["command"]), &env, &cl);
    let mut workers = Vec::new();
    let mut grace = Duration::ZERO;
    for i in 0..2 {
        let mut wl = base.clone();
        wl.add("0.0.0.0:9100", format!("0.0.0.0:{}", free_port()));
        let d = pod(
            "worker-deployment.yaml",
            &dir.path().join(format!("worker-{i}")),
            &secrets,
            &mut wl,
        );
        let spec = &d["spec"]["template"]["spec"];
        grace = Duration::from_secs(spec["terminationGracePeriodSeconds"].as_i64().unwrap() as u64);
        workers.push(start(
            &strs(&spec["containers"][0]["args"]),
            &env_of(&spec["containers"][0]["env"]),
            &wl,
        ));
    }
    assert!(
        grace >= Duration::from_secs(30),
        "workers need at least 30 s to finish their units"
    );
    // A client outside the cluster, as docs/deploy.md gives it (through a port-forward).
    let client = [
        (
            "RACKFOCUS_COORDINATOR".to_string(),
            format!("https://localhost:{grpc}"),
        ),
        (
            "RACKFOCUS_TLS_CA".to_string(),
            secrets.join("ca.crt").to_str().unwrap().to_string(),
        ),
        (
            "RACKFOCUS_TOKEN_FILE".to_string(),
            secrets.join("client-token").to_str().unwrap().to_string(),
        ),
    ];
    let token = std::fs::read_to_string(secrets.join("metrics-token")).unwrap();
    submit_and_check(dir.path(), &client, &base, metrics, token.trim());
    for w in workers {
        stop_within(w, grace, "a worker");
    }
    let g = sts["spec"]["template"]["spec"]["terminationGracePeriodSeconds"]
        .as_i64()
        .unwrap();
    stop_within(
        coordinator,
        Duration::from_secs(g as u64),
        "the coordinator",
    );
}

#[test]
fn the_indexed_job_renders_its_frame_as_render_does() {
    let dir = tempfile::tempdir().unwrap();
    let job = yaml(&repo().join("deploy/k8s/animation/render-job.yaml")).remove(0);
    let c = &job["spec"]["template"]["spec"]["containers"][0];
    let command = strs(&c["command"]);
    let args = strs(&c["args"]);
    assert_eq!(command, ["/bin/sh", "-c"]);
    // The ConfigMap holds the scene as scene.toml (docs/deploy.md creates it from
    // scenes/focus-pull.toml); /frames is the shared volume.
    let scene_dir = dir.path().join("scene");
    std::fs::create_dir_all(&scene_dir).unwrap();
    std::fs::copy(
        repo().join("scenes/focus-pull.toml"),
        scene_dir.join("scene.toml"),
    )
    .unwrap();
    let frames = dir.path().join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    let mut local = Local::default();
    local.add("/scene/", format!("{}/", scene_dir.display()));
    local.add("/frames/", format!("{}/", frames.display()));
    local.add("exec rackfocus ", format!("exec {} ", bin().display()));
    for index in [0, 6] {
        let o = Command::new(&command[0])
            .arg(&command[1])
            .arg(local.apply(&args[0]))
            .env("JOB_COMPLETION_INDEX", index.to_string())
            .output()
            .unwrap();
        assert!(o.status.success(), "index {index}: {}", stderr(&o));
        let frame = index + 1;
        let want = dir.path().join(format!("want-{frame}.exr"));
        // The same file as the pod's (the EXR's metadata names the scene's path).
        let scene = scene_dir.join("scene.toml");
        let f = frame.to_string();
        let r = run(
            &[
                "render",
                scene.to_str().unwrap(),
                "--frame",
                &f,
                "-o",
                want.to_str().unwrap(),
            ],
            dir.path(),
        );
        assert!(r.status.success(), "{}", stderr(&r));
        let got = frames.join(format!("frame_{frame:04}.exr"));
        assert!(
            same_file(&std::fs::read(&want).unwrap(), &got),
            "frame {frame} differs"
        );
        assert!(frames.join(format!("frame_{frame:04}.png")).is_file());
    }
    let completions = job["spec"]["completions"].as_i64().unwrap();
    let text = std::fs::read_to_string(repo().join("scenes/focus-pull.toml")).unwrap();
    assert!(
        text.contains(&format!("frames = {completions}")),
        "completions != the scene's frames"
    );
}

#[test]
fn the_image_builds_and_runs_where_a_container_runtime_is() {
    let engine = Command::new("docker").arg("info").output();
    if !engine.as_ref().is_ok_and(|o| o.status.success()) {
        skip("no container engine answers `docker info` (only a client, or none): the image is not built here");
        return;
    }
    let o = Command::new("docker")
        .args([
            "build",
            "-f",
            "deploy/Dockerfile",
            "-t",
            "rackfocus:test",
            ".",
        ])
        .current_dir(repo())
        .output()
        .unwrap();
    assert!(o.status.success(), "docker build: {}", stderr(&o));
    let o = Command::new("docker")
        .args(["run", "--rm", "rackfocus:test", "--version"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let o = Command::new("docker")
        .args(["run", "--rm", "--entrypoint", "id", "rackfocus:test", "-u"])
        .output()
        .unwrap();
    assert_eq!(
        crate::util::stdout(&o).trim(),
        "10001",
        "the image runs as its own user"
    );
}
