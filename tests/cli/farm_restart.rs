//! A coordinator that dies or is stopped mid-job, as real processes: `kill -9` with a
//! `submit` waiting and two workers, then a restart with the same flags, must give the frame
//! `render` gives, with a bounded number of units traced twice; SIGTERM checkpoints
//! everything; bad state folders are refused with exit 2 and left alone.

use crate::farm::*;
use crate::util::{eventually, run, stderr};
use std::path::Path;
use std::time::{Duration, Instant};

fn units_done(url: &str) -> (u64, u64) {
    let st = status(url);
    let j = &st["jobs"][0];
    (
        j["units_done"].as_u64().unwrap_or(0),
        j["units_total"].as_u64().unwrap_or(0),
    )
}

/// The address a coordinator wrote to its address file.
fn address(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("coordinator.addr"))
        .unwrap()
        .trim()
        .to_string()
}

fn stop_worker(mut w: Proc) -> serde_json::Value {
    signal(&w.0, libc::SIGTERM);
    let s = wait_exit(&mut w.0, Duration::from_secs(30)).expect("the worker stops");
    assert!(s.success());
    let mut out = String::new();
    use std::io::Read;
    w.0.stdout.take().unwrap().read_to_string(&mut out).unwrap();
    serde_json::from_str(out.trim()).expect("the worker's --json summary")
}

#[test]
fn a_coordinator_killed_mid_job_resumes_and_the_frame_is_exact() {
    let dir = tempfile::tempdir().unwrap();
    let size = ["--width", "640", "--height", "360", "--spp", "256"];
    let reference = render_reference(dir.path(), &spheres(), &size);
    // Long enough that the kill usually falls between checkpoints (work is traced again).
    let flags = ["--checkpoint-interval", "5"];
    let (mut coord, url) = coordinator(dir.path(), &flags);
    let listen = address(dir.path());
    let workers = [worker(&url, 1, true), worker(&url, 1, true)];
    let out = dir.path().join("resumed.exr");
    let mut args = vec!["--samples-per-unit", "16", "--tile", "32"];
    args.extend_from_slice(&size);
    let job = submit(dir.path(), &url, &spheres(), &out, &args);

    // Once a third of the job is merged and a checkpoint holds some of it: pause the workers (what they were sending
    // lands), read what a crash would lose, and kill the coordinator.
    let t0 = Instant::now();
    let total = loop {
        let st = status(&url);
        let done = st["jobs"][0]["units_done"].as_u64().unwrap_or(0);
        let total = st["jobs"][0]["units_total"].as_u64().unwrap_or(0);
        let unchecked = st["units_not_checkpointed"].as_u64().unwrap_or(0);
        // ... and a checkpoint already holds part of it.
        if total > 0 && done * 3 >= total && unchecked < done {
            break total;
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "no progress");
        std::thread::sleep(Duration::from_millis(50));
    };
    for w in &workers {
        signal(&w.0, libc::SIGSTOP);
    }
    std::thread::sleep(Duration::from_millis(300));
    let st = status(&url);
    let before = st["jobs"][0]["units_done"].as_u64().unwrap();
    let unchecked = st["units_not_checkpointed"].as_u64().unwrap();
    // Result checks trace a unit twice by design: those settled, and those still open
    // (held, never merged) when the coordinator dies.
    let checks = |st: &serde_json::Value| {
        st["checks_passed"].as_u64().unwrap() + st["checks_pending"].as_u64().unwrap()
    };
    let checked_before = checks(&st);
    signal(&coord.0, libc::SIGKILL);
    let _ = coord.0.wait();
    drop(coord);
    for w in &workers {
        signal(&w.0, libc::SIGCONT);
    }
    std::thread::sleep(Duration::from_millis(1000));

    let (_coord, url2) = coordinator_on(dir.path(), &listen, &flags);
    assert_eq!(url, url2);
    let (restored, _) = units_done(&url);
    let err = finish(job, Duration::from_secs(300));
    assert!(
        same_file(&reference, &out),
        "the resumed frame differs from `render`: {err}"
    );
    let traced: u64 = workers
        .into_iter()
        .map(|w| stop_worker(w)["units_traced"].as_u64().unwrap())
        .sum();
    // Traced twice: merged after the last checkpoint (the coordinator said how many), or
    // leased when it died (at most two a worker: twice its one thread).
    let twice = traced.saturating_sub(total);
    let checked = checked_before + checks(&status(&url));
    let bound = unchecked + 2 * 2 + checked;
    eprintln!(
        "{total} units; {before} merged when killed, {unchecked} of them not yet checkpointed, \
         {restored} restored; {traced} traced: {twice} traced twice (bound {bound} = \
         {unchecked} + 4 in flight + {checked} checks)"
    );
    assert!(
        twice <= bound,
        "{twice} units traced twice, more than {bound}"
    );
    assert!(restored > 0, "the checkpoint held merged units");
    assert_eq!(status(&url)["determinism_violations"], 0);
}

/// An adaptive job's stages and chosen pixels survive a kill -9: the restarted coordinator
/// goes on from the checkpointed stage and the frame is `render`'s.
#[test]
fn an_adaptive_job_resumes_its_stages_after_a_kill() {
    let dir = tempfile::tempdir().unwrap();
    let size = [
        "--width",
        "320",
        "--height",
        "180",
        "--spp",
        "512",
        "--noise-threshold",
        "0.02",
    ];
    let reference = render_reference(dir.path(), &spheres(), &size);
    let flags = ["--checkpoint-interval", "1"];
    let (mut coord, url) = coordinator(dir.path(), &flags);
    let listen = address(dir.path());
    let workers = [worker(&url, 1, false), worker(&url, 1, false)];
    let out = dir.path().join("adaptive.exr");
    let mut args = vec!["--samples-per-unit", "16", "--tile", "32"];
    args.extend_from_slice(&size);
    let job = submit(dir.path(), &url, &spheres(), &out, &args);
    // Once a third of the units are merged (converged tiles count): pause the workers so
    // nothing finishes meanwhile, let a checkpoint (every second) take what is merged, and
    // kill the coordinator.
    let t0 = Instant::now();
    let total = loop {
        let (done, total) = units_done(&url);
        if total > 0 && done * 3 >= total {
            break total;
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "no progress");
        std::thread::sleep(Duration::from_millis(50));
    };
    for w in &workers {
        signal(&w.0, libc::SIGSTOP);
    }
    eventually(
        Duration::from_secs(30),
        "no checkpoint took what is merged",
        || (status(&url)["units_not_checkpointed"].as_u64() == Some(0)).then_some(()),
    );
    signal(&coord.0, libc::SIGKILL);
    let _ = coord.0.wait();
    drop(coord);
    for w in &workers {
        signal(&w.0, libc::SIGCONT);
    }
    let (_coord, _) = coordinator_on(dir.path(), &listen, &flags);
    let (restored, _) = units_done(&url);
    let err = finish(job, Duration::from_secs(300));
    // Stage 0 (samples 0..16) is 1 of the 32 sample ranges at 16 a unit: more restored
    // means the checkpoint held a decided stage (and the tiles it let stop).
    assert!(
        restored > total / 32,
        "the checkpoint held a decided stage ({restored} of {total})"
    );
    assert!(
        restored < total,
        "killed before the end ({restored} of {total})"
    );
    eprintln!("adaptive: {restored} of {total} units restored");
    assert!(
        same_file(&reference, &out),
        "the resumed adaptive frame differs from `render`: {err}"
    );
    drop(workers);
}

#[test]
fn sigterm_checkpoints_everything_and_a_restart_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let size = ["--width", "320", "--height", "180", "--spp", "128"];
    let reference = render_reference(dir.path(), &spheres(), &size);
    // A checkpoint interval far longer than the test: only SIGTERM's checkpoint can save.
    let flags = ["--checkpoint-interval", "600"];
    let (mut coord, url) = coordinator(dir.path(), &flags);
    let listen = address(dir.path());
    let w = worker(&url, 1, false);
    let out = dir.path().join("detached.exr");
    let mut args = vec!["--samples-per-unit", "16", "--detach"];
    args.extend_from_slice(&size);
    let o = run(
        &[
            &["submit", &spheres(), "--coordinator", &url, "-o"][..],
            &[out.to_str().unwrap()],
            &args[..],
        ]
        .concat(),
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let t0 = Instant::now();
    let before = loop {
        let (done, total) = units_done(&url);
        if done * 4 >= total && total > 0 {
            break done;
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "no progress");
        std::thread::sleep(Duration::from_millis(50));
    };
    drop(w);
    let t = Instant::now();
    signal(&coord.0, libc::SIGTERM);
    let s = wait_exit(&mut coord.0, Duration::from_secs(10)).expect("stops within seconds");
    assert!(s.success());
    eprintln!(
        "coordinator stopped {:.2} s after SIGTERM",
        t.elapsed().as_secs_f64()
    );

    let (_coord, url) = coordinator_on(dir.path(), &listen, &flags);
    let (restored, _) = units_done(&url);
    assert!(
        restored >= before,
        "restored {restored} of the {before} merged"
    );
    let _w = worker(&url, 1, false);
    let t0 = Instant::now();
    while status(&url)["jobs"][0]["state"] != "done" {
        assert!(t0.elapsed() < Duration::from_secs(120), "the job finishes");
        std::thread::sleep(Duration::from_millis(100));
    }
    let frame = dir.path().join("frames/job-1/frame_0001.exr");
    assert!(same_file(&reference, &frame));
}

#[test]
fn bad_state_folders_are_refused_with_exit_2_and_left_alone() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("not-a-folder");
    std::fs::write(&file, "a user's file").unwrap();
    let o = run(
        &[
            "coordinator",
            "--listen",
            "127.0.0.1:0",
            "--state-dir",
            file.to_str().unwrap(),
        ],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--state-dir"), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "a user's file");

    let state = dir.path().join("state");
    std::fs::create_dir(&state).unwrap();
    std::fs::write(state.join("state.sqlite3"), "not a database").unwrap();
    let o = run(
        &[
            "coordinator",
            "--listen",
            "127.0.0.1:0",
            "--state-dir",
            state.to_str().unwrap(),
        ],
        dir.path(),
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("unreadable"), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(state.join("state.sqlite3")).unwrap(),
        "not a database"
    );

    for (flag, value) in [
        ("--max-memory", "lots"),
        ("--checkpoint-interval", "0"),
        ("--backup-factor", "0.5"),
    ] {
        let o = run(
            &["coordinator", "--listen", "127.0.0.1:0", flag, value],
            dir.path(),
        );
        assert_eq!(o.status.code(), Some(2), "{flag} {value}");
        assert!(stderr(&o).contains(flag), "{}", stderr(&o));
    }
}

#[test]
fn animate_on_a_farm_rides_out_a_coordinator_restart() {
    let dir = tempfile::tempdir().unwrap();
    let scene = crate::util::repo()
        .join("scenes/focus-pull.toml")
        .to_string_lossy()
        .to_string();
    let size = [
        "--frames", "8", "--width", "160", "--height", "90", "--spp", "64",
    ];
    let flags = ["--checkpoint-interval", "0.5"];
    let (mut coord, url) = coordinator(dir.path(), &flags);
    let listen = address(dir.path());
    let _workers = [worker(&url, 1, false), worker(&url, 1, false)];
    let mut args = vec![
        "animate",
        &scene,
        "-o",
        "anim",
        "--coordinator",
        &url,
        "--no-preview",
        "--samples-per-unit",
        "8",
    ];
    args.extend_from_slice(&size);
    let mut anim = Proc(
        std::process::Command::new(crate::util::bin())
            .args(&args)
            .current_dir(dir.path())
            .stdin(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // Kill the coordinator once two frames are written and a checkpoint holds them.
    let t0 = Instant::now();
    loop {
        let st = status(&url);
        let frames = st["jobs"][0]["frames_done"].as_u64().unwrap_or(0);
        let done = st["jobs"][0]["units_done"].as_u64().unwrap_or(0);
        if frames >= 2 && st["units_not_checkpointed"].as_u64().unwrap_or(0) < done {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "no progress");
        std::thread::sleep(Duration::from_millis(50));
    }
    signal(&coord.0, libc::SIGKILL);
    let _ = coord.0.wait();
    drop(coord);
    std::thread::sleep(Duration::from_millis(1000));
    let (_coord, _) = coordinator_on(dir.path(), &listen, &flags);
    let s = wait_exit(&mut anim.0, Duration::from_secs(300)).expect("animate finishes");
    let mut err = String::new();
    use std::io::Read;
    anim.0
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(s.success(), "{err}");
    assert!(
        err.contains("lost the coordinator") && err.contains("is back"),
        "animate saw the restart: {err}"
    );
    for k in 1..=8u32 {
        let r = format!("r{k}.exr");
        let kk = k.to_string();
        let mut args = vec!["render", scene.as_str(), "--frame", &kk, "-o", &r];
        args.extend_from_slice(&size);
        let o = run(&args, dir.path());
        assert!(o.status.success(), "{}", stderr(&o));
        let want = std::fs::read(dir.path().join(&r)).unwrap();
        let got = std::fs::read(dir.path().join(format!("anim/frame_{k:04}.exr"))).unwrap();
        assert!(
            got == want,
            "frame {k} differs from render --frame {k}: {err}"
        );
    }
}
