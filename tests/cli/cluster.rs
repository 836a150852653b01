//! The render farm as real processes on loopback ports: `cluster` and `render` agree bit
//! for bit whatever the layout; workers killed or paused mid-job change nothing; scenes
//! travel as bytes and are built once per worker; bad input and unreachable coordinators
//! get clear messages; Ctrl-C leaves no process behind.

use crate::farm::*;
use crate::util::{bin, eventually, repo, run, stderr, write};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn cluster_is_bit_identical_to_render_for_any_layout() {
    let dir = tempfile::tempdir().unwrap();
    let size = ["--width", "96", "--height", "64", "--spp", "16"];
    let reference = render_reference(dir.path(), &spheres(), &size);
    // (workers, tile, samples per unit, threads per worker): every value of each factor
    // appears, in different company.
    let layouts = [
        (1, 16, 1, 1),
        (2, 32, 7, 2),
        (3, 61, 64, 1),
        (5, 16, 64, 1),
        (2, 61, 1, 1),
        (3, 32, 7, 2),
        (5, 61, 7, 2),
    ];
    each_layout_is_render(dir.path(), &reference, &layouts, &size);
}

/// Runs `cluster` on spheres-dof with each layout (workers, tile, samples per unit, threads
/// per worker) and `flags`, and requires each frame to be `render`'s bytes, `reference`.
fn each_layout_is_render(
    dir: &Path,
    reference: &[u8],
    layouts: &[(u32, u32, u32, u32)],
    flags: &[&str],
) {
    each_layout_renders(dir, &spheres(), reference, layouts, flags)
}

/// `each_layout_is_render` of `scene`.
fn each_layout_renders(
    dir: &Path,
    scene: &str,
    reference: &[u8],
    layouts: &[(u32, u32, u32, u32)],
    flags: &[&str],
) {
    for (w, tile, spu, t) in layouts {
        let out = dir.join(format!("c-{w}-{tile}-{spu}-{t}.exr"));
        let mut args: Vec<String> = ["cluster", scene, "--workers", &w.to_string()]
            .into_iter()
            .map(String::from)
            .collect();
        for (flag, v) in [
            ("--threads", t),
            ("--tile", tile),
            ("--samples-per-unit", spu),
        ] {
            args.extend([flag.to_string(), v.to_string()]);
        }
        args.extend(["-o".to_string(), out.to_string_lossy().to_string()]);
        args.extend(flags.iter().map(|s| s.to_string()));
        let args: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
        let r = run(&args, dir);
        assert!(r.status.success(), "{args:?}: {}", stderr(&r));
        assert!(same_file(reference, &out), "{args:?} differs from `render`");
    }
}

#[test]
fn workers_killed_at_random_moments_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let size = ["--width", "320", "--height", "180", "--spp", "192"];
    let reference = render_reference(dir.path(), &spheres(), &size);
    let (_coord, url) = coordinator(dir.path(), &["--lease-timeout", "2"]);
    let mut workers: Vec<Proc> = (0..3).map(|_| worker(&url, 1, false)).collect();
    let out = dir.path().join("killed.exr");
    let mut args = vec!["--samples-per-unit", "16"];
    args.extend_from_slice(&size);
    let mut job = submit(dir.path(), &url, &spheres(), &out, &args);
    let mut rng = Rng::from_time();
    let mut kills = 0;
    while kills < 4 {
        std::thread::sleep(Duration::from_millis(150 + rng.below(400)));
        if job.0.try_wait().unwrap().is_some() {
            break;
        }
        let victim = rng.below(workers.len() as u64) as usize;
        signal(&workers[victim].0, libc::SIGKILL);
        let _ = workers[victim].0.wait();
        workers[victim] = worker(&url, 1, false);
        kills += 1;
    }
    assert!(
        kills >= 2,
        "the job ended before the faults: make it longer"
    );
    let _ = wait_exit(&mut job.0, Duration::from_secs(120)).expect("the job completes");
    let err = finish(job, Duration::from_secs(1));
    assert!(
        same_file(&reference, &out),
        "differs after {kills} kills: {err}"
    );
    let st = status(&url);
    assert_eq!(st["determinism_violations"], 0);
}

#[test]
fn a_worker_paused_past_its_lease_corrupts_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let size = ["--width", "320", "--height", "180", "--spp", "128"];
    let reference = render_reference(dir.path(), &spheres(), &size);
    let (_coord, url) = coordinator(
        dir.path(),
        &["--lease-timeout", "0.8", "--heartbeat-interval", "0.1"],
    );
    let a = worker(&url, 1, false);
    let _b = worker(&url, 1, false);
    let out = dir.path().join("paused.exr");
    let mut args = vec!["--samples-per-unit", "16"];
    args.extend_from_slice(&size);
    let job = submit(dir.path(), &url, &spheres(), &out, &args);
    // Paused while it holds units (once both workers do); resumed once they have lapsed.
    let holding = |st: &serde_json::Value| {
        st["workers"].as_array().is_some_and(|ws| {
            ws.len() == 2 && ws.iter().all(|w| w["units_in_flight"].as_u64() > Some(0))
        })
    };
    eventually(
        Duration::from_secs(60),
        "the workers never both held units",
        || holding(&status(&url)).then_some(()),
    );
    signal(&a.0, libc::SIGSTOP);
    eventually(
        Duration::from_secs(30),
        "the paused worker's leases never lapsed",
        || (status(&url)["leases_expired"].as_u64() >= Some(1)).then_some(()),
    );
    signal(&a.0, libc::SIGCONT);
    finish(job, Duration::from_secs(120));
    assert!(same_file(&reference, &out));
    assert_eq!(status(&url)["determinism_violations"], 0);
}

const MESH_SCENE: &str = r#"
[camera]
look_from = [0, 0.6, -3]
look_at = [0, 0.4, 0]
vfov = 40
lens_radius = 0.05
focus_distance = 3
[image]
width = 64
height = 48
spp = 16
[environment]
radiance = [1, 1, 1]
[materials.white]
type = "diffuse"
albedo = [0.8, 0.8, 0.8]
[[shapes]]
type = "mesh"
file = "meshes/pyramid.obj"
material = "white"
"#;

const PYRAMID: &str = "v -1 0 -1\nv 1 0 -1\nv 1 0 1\nv -1 0 1\nv 0 1.2 0\n\
f 1 2 5\nf 2 3 5\nf 3 4 5\nf 4 1 5\nf 1 3 2\nf 1 4 3\n";

#[test]
fn a_mesh_scene_travels_as_bytes_and_is_built_once_per_worker() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("meshes")).unwrap();
    write(dir.path(), "meshes/pyramid.obj", PYRAMID);
    let scene = write(dir.path(), "mesh.toml", MESH_SCENE);
    let scene = scene.to_string_lossy().to_string();
    let reference = render_reference(dir.path(), &scene, &[]);
    let (_coord, url) = coordinator(dir.path(), &[]);
    // The workers run elsewhere: they can only have the mesh from the coordinator.
    let elsewhere = tempfile::tempdir().unwrap();
    let workers: Vec<Proc> = (0..2)
        .map(|_| {
            let mut c = Command::new(bin());
            c.current_dir(elsewhere.path())
                .args([
                    "worker",
                    "--coordinator",
                    &url,
                    "--threads",
                    "1",
                    "--json",
                    "--log",
                    "warn",
                ])
                .stdin(Stdio::null())
                .stdout(Stdio::piped());
            Proc(c.spawn().unwrap())
        })
        .collect();
    let out = dir.path().join("mesh.exr");
    finish(
        submit(
            dir.path(),
            &url,
            &scene,
            &out,
            &["--tile", "8", "--samples-per-unit", "4"],
        ),
        Duration::from_secs(60),
    );
    assert!(same_file(&reference, &out));
    let st = status(&url);
    assert_eq!(st["jobs"][0]["state"], "done");
    assert_eq!(st["workers"].as_array().unwrap().len(), 2);
    let mut traced = 0;
    for mut w in workers {
        signal(&w.0, libc::SIGTERM);
        let s = wait_exit(&mut w.0, Duration::from_secs(10)).expect("the worker leaves");
        assert!(s.success(), "a worker exits cleanly on SIGTERM");
        let mut text = String::new();
        use std::io::Read;
        w.0.stdout
            .take()
            .unwrap()
            .read_to_string(&mut text)
            .unwrap();
        let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
        if v["units_done"].as_u64().unwrap() > 0 {
            traced += 1;
            assert_eq!(v["scenes_fetched"], 1, "{v}");
            assert_eq!(v["scenes_built"], 1, "{v}");
        }
    }
    assert!(traced >= 1);
}

fn closed_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

#[test]
fn a_broken_scene_is_refused_before_anything_is_sent() {
    let dir = tempfile::tempdir().unwrap();
    let bad = write(
        dir.path(),
        "bad.toml",
        &MESH_SCENE.replace("meshes/pyramid.obj", "meshes/missing.obj"),
    );
    let url = format!("http://127.0.0.1:{}", closed_port());
    let o = run(
        &[
            "submit",
            &bad.to_string_lossy(),
            "--coordinator",
            &url,
            "-o",
            "x.exr",
        ],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(e.contains("missing.obj") && e.contains("bad.toml"), "{e}");
    assert!(
        !e.contains("cannot reach"),
        "the scene is checked first: {e}"
    );
    assert!(!dir.path().join("x.exr").exists());
}

#[test]
fn an_unreachable_coordinator_is_reported_and_retried() {
    let dir = tempfile::tempdir().unwrap();
    let url = format!("http://127.0.0.1:{}", closed_port());
    let o = run(
        &[
            "submit",
            &spheres(),
            "--coordinator",
            &url,
            "--connect-timeout",
            "1",
            "-o",
            "x.exr",
        ],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("cannot reach the coordinator") && e.contains("retrying"),
        "{e}"
    );

    let mut w = Command::new(bin())
        .args(["worker", "--coordinator", &url])
        .stdin(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Its stderr read as it comes: SIGTERM once it says it is retrying.
    let said = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    let reader = {
        let said = said.clone();
        let mut err = w.stderr.take().unwrap();
        std::thread::spawn(move || {
            use std::io::Read;
            let mut buf = [0u8; 4096];
            while let Ok(n @ 1..) = err.read(&mut buf) {
                said.lock()
                    .unwrap()
                    .push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        })
    };
    eventually(
        Duration::from_secs(20),
        "the worker never said it retries",
        || said.lock().unwrap().contains("retrying").then_some(()),
    );
    signal(&w, libc::SIGTERM);
    let s = wait_exit(&mut w, Duration::from_secs(10)).expect("the worker stops on SIGTERM");
    reader.join().unwrap();
    let e = said.lock().unwrap().clone();
    assert!(s.success(), "{e}");
    assert!(
        e.contains("cannot reach the coordinator") && e.contains("retrying"),
        "{e}"
    );
    assert!(!e.contains("panicked"), "{e}");
}

fn children_of(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(p) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) else {
            continue;
        };
        // Fields after the parenthesised command: state, then the parent's pid.
        if let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) {
            let f: Vec<&str> = rest.split_whitespace().collect();
            if f.get(1).and_then(|s| s.parse::<u32>().ok()) == Some(pid) {
                out.push(p);
            }
        }
    }
    out
}

fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            let state = s
                .rsplit_once(')')
                .map(|(_, r)| r.trim_start().chars().next());
            state != Some(Some('Z'))
        })
        .unwrap_or(false)
}

#[test]
fn ctrl_c_tears_the_local_cluster_down() {
    if !Path::new("/proc/self/stat").exists() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut c = Command::new(bin())
        .current_dir(dir.path())
        .args([
            "cluster",
            &spheres(),
            "--workers",
            "2",
            "--threads",
            "1",
            "--spp",
            "4096",
        ])
        .args(["-o", "never.exr"])
        .stdin(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    let kids = loop {
        let k = children_of(c.id());
        if k.len() >= 2 {
            break k;
        }
        assert!(t.elapsed() < Duration::from_secs(20), "no workers started");
        std::thread::sleep(Duration::from_millis(50));
    };
    signal(&c, libc::SIGINT);
    let s = wait_exit(&mut c, Duration::from_secs(20)).expect("cluster stops on Ctrl-C");
    assert_eq!(s.code(), Some(130));
    let t = Instant::now();
    while kids.iter().any(|&k| alive(k)) {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "workers left behind: {kids:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        !dir.path().join("never.exr").exists(),
        "no half-written output"
    );
}

#[test]
fn detached_submit_returns_a_job_id_and_the_coordinator_stops_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let (mut coord, url) = coordinator(dir.path(), &[]);
    // No workers: the job stays queued, and `--detach` does not wait for it.
    let o = run(
        &[
            "submit",
            &spheres(),
            "--coordinator",
            &url,
            "--detach",
            "-o",
            "later.exr",
        ],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let id: u64 = crate::util::stdout(&o).trim().parse().expect("a job id");
    let st = status(&url);
    assert_eq!(st["jobs"][0]["id"], id);
    assert_eq!(st["jobs"][0]["state"], "queued");
    signal(&coord.0, libc::SIGTERM);
    let s = wait_exit(&mut coord.0, Duration::from_secs(10)).expect("stops on SIGTERM");
    assert!(s.success());
    assert!(!dir.path().join("later.exr").exists());
}

#[test]
fn an_animated_frame_on_the_cluster_is_the_frame_render_writes() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo()
        .join("scenes/focus-pull.toml")
        .to_string_lossy()
        .to_string();
    let size = [
        "--width", "80", "--height", "45", "--spp", "8", "--frame", "30",
    ];
    let reference = render_reference(dir.path(), &scene, &size);
    let out = dir.path().join("f30.exr");
    let o = out.to_string_lossy().to_string();
    let mut args = vec![
        "cluster",
        &scene,
        "--workers",
        "2",
        "--threads",
        "1",
        "-o",
        &o,
    ];
    args.extend_from_slice(&size);
    let r = run(&args, dir.path());
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(same_file(&reference, &out));
    // Frame 30 is not frame 1: the focus moved.
    let f1 = dir.path().join("f1.exr").to_string_lossy().to_string();
    let r = run(
        &[
            "render", &scene, "--width", "80", "--height", "45", "--spp", "8", "-o", &f1,
        ],
        dir.path(),
    );
    assert!(r.status.success());
    let d = run(&["diff", &o, &f1], dir.path());
    assert_eq!(d.status.code(), Some(1), "{}", crate::util::stdout(&d));
    let bad = run(
        &["render", &scene, "--frame", "49", "-o", "x.exr"],
        dir.path(),
    );
    assert_eq!(bad.status.code(), Some(2));
    assert!(stderr(&bad).contains("48 frames"), "{}", stderr(&bad));
}

/// Adaptive sampling on a farm: the coordinator decides each stage from the merged sums,
/// workers trace only the pixels it names, and the frame is `render`'s, bit for bit.
#[test]
fn an_adaptive_cluster_render_is_bit_identical_to_render() {
    let dir = tempfile::tempdir().unwrap();
    let size = [
        "--width",
        "120",
        "--height",
        "80",
        "--spp",
        "128",
        "--noise-threshold",
        "0.03",
        "--min-spp",
        "8",
    ];
    let reference = render_reference(dir.path(), &spheres(), &size);
    let layouts = [(3, 16, 7, 1), (2, 61, 1, 1), (1, 32, 64, 1)];
    each_layout_is_render(dir.path(), &reference, &layouts, &size);
}

#[test]
fn a_farm_writes_the_compression_asked_for_as_render_does() {
    let dir = tempfile::tempdir().unwrap();
    let size = [
        "--width",
        "64",
        "--height",
        "48",
        "--spp",
        "8",
        "--exr-compression",
        "piz",
    ];
    let reference = render_reference(dir.path(), &spheres(), &size);
    let out = dir.path().join("piz.exr");
    let o = out.to_string_lossy().to_string();
    let mut args = vec!["cluster", "--workers", "2", "--threads", "1", "-o", &o];
    let scene = spheres();
    args.push(&scene);
    args.extend_from_slice(&size);
    let r = run(&args, dir.path());
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(
        same_file(&reference, &out),
        "the farm's piz EXR differs from render's"
    );
}

/// The spectral mode on a farm: `--spectral` reaches the coordinator and every worker in
/// the job's overrides, and the frame is `render --spectral`'s, bit for bit (and not the
/// RGB frame).
#[test]
fn a_spectral_cluster_render_is_bit_identical_to_render() {
    let dir = tempfile::tempdir().unwrap();
    let size = [
        "--width",
        "64",
        "--height",
        "48",
        "--spp",
        "24",
        "--spectral",
    ];
    let reference = render_reference(dir.path(), &spheres(), &size);
    let rgb = render_reference(dir.path(), &spheres(), &size[..6]);
    assert_ne!(reference, rgb, "--spectral changed nothing");
    each_layout_is_render(
        dir.path(),
        &reference,
        &[(2, 16, 5, 1), (1, 64, 24, 1)],
        &size,
    );
}

#[test]
fn a_cluster_render_through_media_is_bit_identical_to_render() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo().join("scenes/fog-box.pbrt");
    let scene = scene.to_str().unwrap();
    let size = ["--width", "48", "--height", "48", "--spp", "12"];
    let reference = render_reference(dir.path(), scene, &size);
    each_layout_renders(
        dir.path(),
        scene,
        &reference,
        &[(2, 16, 5, 1), (3, 48, 12, 2)],
        &size,
    );
    let mut spectral = size.to_vec();
    spectral.push("--spectral");
    let reference = render_reference(dir.path(), scene, &spectral);
    each_layout_renders(dir.path(), scene, &reference, &[(2, 16, 5, 1)], &spectral);
}
