//! `rackfocus dof`.

use crate::util::*;

#[test]
fn prints_the_thin_lens_limits() {
    let dir = tempfile::tempdir().unwrap();
    let o = run(
        &[
            "dof",
            "--focal-length",
            "50",
            "--f-number",
            "8",
            "--focus",
            "5",
            "--json",
        ],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let v = json(&o);
    let near = v["near_m"].as_f64().unwrap();
    let far = v["far_m"].as_f64().unwrap();
    let h = v["hyperfocal_m"].as_f64().unwrap();
    assert!((h - 10.4667).abs() < 1e-3, "{h}");
    assert!((near - 3.3894).abs() < 1e-3, "{near}");
    assert!((far - 9.5274).abs() < 1e-3, "{far}");
    // c = 0.03 mm over 36 mm at 1920 px is 1.6 px.
    assert!((v["coc_px"].as_f64().unwrap() - 1.6).abs() < 1e-9);
    let text = run(
        &[
            "dof",
            "--focal-length",
            "50",
            "--f-number",
            "8",
            "--focus",
            "5",
        ],
        dir.path(),
    );
    assert!(stdout(&text).contains("one-third rule"));
}

#[test]
fn beyond_the_hyperfocal_distance_the_far_limit_is_infinite() {
    let dir = tempfile::tempdir().unwrap();
    let o = run(
        &[
            "dof",
            "--focal-length",
            "24",
            "--f-number",
            "11",
            "--focus",
            "10",
            "--json",
        ],
        dir.path(),
    );
    let v = json(&o);
    assert_eq!(v["far_m"], "infinity");
}

#[test]
fn rejects_impossible_settings() {
    let dir = tempfile::tempdir().unwrap();
    for args in [
        vec![
            "dof",
            "--focal-length",
            "50",
            "--f-number",
            "0",
            "--focus",
            "5",
        ],
        vec![
            "dof",
            "--focal-length",
            "50",
            "--f-number",
            "2",
            "--focus",
            "0.01",
        ],
        vec![
            "dof",
            "--focal-length",
            "-5",
            "--f-number",
            "2",
            "--focus",
            "3",
        ],
    ] {
        let o = run(&args, dir.path());
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        assert!(stderr(&o).contains("error"), "{args:?}");
    }
}
