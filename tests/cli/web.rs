//! The coordinator's live view (`--http`): its API obeys the farm's tokens and exposure
//! rule, and, end to end in headless Chromium (Debian's, driven by playwright-core; both
//! installed by `.ci/run`), the page lists the running job and its workers, draws the
//! frame half done with tiles outlined in each worker's colour (the screenshot), and the
//! picture changes as more units merge; the frame written is still `render`'s.

use crate::farm::{self, coordinator, finish, render_reference, same_file, signal, spheres, Proc};
use crate::ops::http_get;
use crate::util::{bin, repo, run, skip, stderr, tool, wait_file};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const CLIENT: &str = "client-token-0123456789abcdef0123456789abcdef";
const WORKER: &str = "worker-token-0123456789abcdef0123456789abcdef";

/// A coordinator with the view on a free loopback port: (process, gRPC URL, view address).
fn with_view(dir: &Path, extra: &[&str]) -> (Proc, String, String) {
    let f = dir.join("http.addr");
    let mut args = vec![
        "--http",
        "127.0.0.1:0",
        "--http-address-file",
        f.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let (c, url) = coordinator(dir, &args);
    let view = wait_file(&f);
    (c, url, view)
}

fn tokens(dir: &Path) -> [String; 4] {
    let (w, c) = (dir.join("worker.tokens"), dir.join("client.tokens"));
    std::fs::write(&w, format!("{WORKER}\n")).unwrap();
    std::fs::write(&c, format!("{CLIENT}\n")).unwrap();
    [
        "--worker-token-file".into(),
        w.to_string_lossy().into(),
        "--client-token-file".into(),
        c.to_string_lossy().into(),
    ]
}

#[test]
fn the_view_api_obeys_the_farms_tokens_and_exposure_rule() {
    let dir = tempfile::tempdir().unwrap();
    let t = tokens(dir.path());
    let t: Vec<&str> = t.iter().map(String::as_str).collect();
    let (_c, _url, view) = with_view(dir.path(), &t);
    // The page itself holds nothing of the farm's; the API does.
    let (code, body) = http_get(&view, "/", None);
    assert_eq!(code, 200);
    assert!(body.contains("rackfocus farm"), "{body}");
    assert_eq!(http_get(&view, "/app.js", None).0, 200);
    for path in [
        "/api/farm",
        "/api/events",
        "/api/jobs/1/frames/1/preview",
        "/api/jobs/1/frames/1/tiles",
    ] {
        assert_eq!(http_get(&view, path, None).0, 401, "{path} without a token");
        assert_eq!(
            http_get(&view, path, Some(WORKER)).0,
            401,
            "{path} with a worker token"
        );
    }
    let (code, body) = http_get(&view, "/api/farm", Some(CLIENT));
    assert_eq!(code, 200, "{body}");
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert!(
        v["jobs"].as_array().unwrap().is_empty() && v["workers"].is_array(),
        "{v}"
    );
    let (code, body) = http_get(&view, "/api/jobs/7/frames/1/preview", Some(CLIENT));
    assert_eq!(code, 404, "{body}");
    assert_eq!(http_get(&view, "/nothing", Some(CLIENT)).0, 404);

    // Off loopback without tokens and TLS the coordinator does not start (exit 2).
    let out = dir.path().join("frames2");
    let o = run(
        &[
            "coordinator",
            "--listen",
            "127.0.0.1:0",
            "--http",
            "0.0.0.0:0",
            "--output-dir",
            out.to_str().unwrap(),
        ],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("TLS"), "{}", stderr(&o));
}

/// What the browser test needs, or `None` with the reason printed.
fn browser() -> Option<(PathBuf, PathBuf)> {
    let chromium =
        std::env::var_os("CHROMIUM").map_or(PathBuf::from("/usr/bin/chromium"), PathBuf::from);
    if !chromium.is_file() {
        skip(&format!(
            "{} is absent (Debian's chromium; .ci/run installs it)",
            chromium.display()
        ));
        return None;
    }
    let node = tool("node", "it runs the browser script")?;
    if !repo()
        .join("tests/web/node_modules/playwright-core")
        .is_dir()
    {
        skip(
            "tests/web/node_modules has no playwright-core (npm ci in tests/web; .ci/run does it)",
        );
        return None;
    }
    Some((node, chromium))
}

fn worker(url: &str, name: &str) -> Proc {
    let child = Command::new(bin())
        .args([
            "worker",
            "--coordinator",
            url,
            "--log",
            "warn",
            "--threads",
            "1",
            "--name",
            name,
        ])
        .env("RACKFOCUS_TOKEN", WORKER)
        .stdin(Stdio::null())
        .spawn()
        .unwrap();
    Proc(child)
}

/// Waits until at least `fraction` of the job's units are merged.
fn wait_progress(view: &str, fraction: f64) {
    let t = Instant::now();
    loop {
        let (_, body) = http_get(view, "/api/farm", Some(CLIENT));
        let v: serde_json::Value = serde_json::from_str(&body).unwrap();
        let j = &v["jobs"][0];
        let (done, total) = (
            j["units_done"].as_f64().unwrap_or(0.0),
            j["units_total"].as_f64().unwrap_or(1.0),
        );
        if done >= fraction * total {
            return;
        }
        assert!(
            t.elapsed() < Duration::from_secs(120),
            "the job did not progress: {body}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn the_page_shows_the_frame_filling_in_with_tiles_coloured_by_worker() {
    let Some((node, chromium)) = browser() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let size = ["--width", "480", "--height", "270", "--spp", "256"];
    let reference = render_reference(dir.path(), &spheres(), &size);
    let t = tokens(dir.path());
    let t: Vec<&str> = t.iter().map(String::as_str).collect();
    let (_c, url, view) = with_view(
        dir.path(),
        &[&t[..], &["--samples-per-unit", "256"]].concat(),
    );
    let workers = [worker(&url, "alpha"), worker(&url, "beta")];
    let out = dir.path().join("farm.exr");
    let mut sub = Command::new(bin());
    sub.current_dir(dir.path())
        .args(["submit", &spheres(), "--coordinator", &url, "-o"])
        .arg(&out)
        .args(size)
        .env("RACKFOCUS_TOKEN", CLIENT)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let submit = Proc(sub.spawn().unwrap());

    // Half done, the workers pause: the page must show that state, whatever the machine.
    wait_progress(&view, 0.4);
    for w in &workers {
        signal(&w.0, libc::SIGSTOP);
    }
    let shot = std::env::var_os("RACKFOCUS_VIEW_SCREENSHOT")
        .map_or(dir.path().join("view.png"), PathBuf::from);
    let mut page = Command::new(node)
        .arg(repo().join("tests/web/view.mjs"))
        .arg(format!("http://{view}/"))
        .arg(&shot)
        .arg(CLIENT)
        .env("CHROMIUM", chromium)
        .current_dir(repo().join("tests/web"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(page.stdout.take().unwrap()).lines();
    let ready: serde_json::Value =
        serde_json::from_str(&lines.next().expect("the page got ready").unwrap()).unwrap();
    let names = ready["workers"].to_string();
    assert!(names.contains("alpha") && names.contains("beta"), "{ready}");
    assert!(
        ready["colours"].as_u64().unwrap() >= 2,
        "tiles in fewer than two colours: {ready}"
    );
    assert!(
        ready["caption"].as_str().unwrap().contains("running"),
        "{ready}"
    );
    assert!(
        std::fs::metadata(&shot).unwrap().len() > 10_000,
        "no screenshot"
    );

    for w in &workers {
        signal(&w.0, libc::SIGCONT);
    }
    writeln!(page.stdin.take().unwrap(), "go").unwrap();
    let changed = lines.next().expect("the picture changed").unwrap();
    assert!(changed.contains("\"changed\":true"), "{changed}");
    let status = farm::wait_exit(&mut page, Duration::from_secs(60)).expect("the browser closes");
    assert!(status.success());
    finish(submit, Duration::from_secs(180));
    assert!(
        same_file(&reference, &out),
        "the farm's frame differs from render's"
    );
}
