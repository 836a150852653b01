//! The house's rules that a test can hold: each crate's `# Layout` names each of its
//! modules, and no package declares a dependency its code never names.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The workspace's member crates, by directory.
fn crates() -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(root().join("crates"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("Cargo.toml").is_file())
        .collect();
    out.sort();
    assert!(out.len() >= 5, "{out:?}");
    out
}

/// The modules a source file declares from files of their own (`mod name;`).
fn mod_items(text: &str) -> Vec<String> {
    text.lines()
        .map(str::trim)
        .filter_map(|l| {
            let l = l.strip_suffix(';')?;
            let rest = ["pub(crate) mod ", "pub(super) mod ", "pub mod ", "mod "]
                .iter()
                .find_map(|p| l.strip_prefix(p))?;
            Some(rest.trim().to_string())
        })
        .collect()
}

#[test]
fn each_crates_layout_names_each_of_its_modules() {
    for c in crates() {
        let lib = c.join("src/lib.rs");
        let text = std::fs::read_to_string(&lib).unwrap();
        let doc: Vec<&str> = text.lines().filter_map(|l| l.strip_prefix("//!")).collect();
        let at = doc.iter().position(|l| l.contains("# Layout"));
        let Some(at) = at else {
            panic!("{}: no `# Layout` section in its crate doc", lib.display());
        };
        let layout = doc[at..].join("\n");
        let mods = mod_items(&text);
        assert!(!mods.is_empty(), "{}: no modules found", lib.display());
        for m in mods {
            assert!(
                layout.contains(&format!("`{m}`")) || layout.contains(&format!("`{m}::")),
                "{}: module `{m}` is not named in its `# Layout`",
                lib.display()
            );
        }
    }
}

/// The dependencies a manifest declares, each section's names (`name = ...` and
/// `name.workspace = true` forms).
fn declared(manifest: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut section = String::new();
    for line in manifest.lines().map(str::trim) {
        if let Some(h) = line.strip_prefix('[') {
            section = h.trim_end_matches(']').to_string();
            continue;
        }
        if !matches!(
            &section[..],
            "dependencies" | "dev-dependencies" | "build-dependencies"
        ) || line.is_empty()
            || line.starts_with('#')
        {
            continue;
        }
        let name = line
            .split(['=', '.'])
            .next()
            .unwrap()
            .trim()
            .trim_matches('"');
        out.push((section.clone(), name.to_string()));
    }
    out
}

/// Every `.rs` file's text under `dir` (none if it is absent), and `build.rs`.
fn sources(package: &Path) -> String {
    let mut text = String::new();
    let mut stack: Vec<PathBuf> = ["src", "tests", "benches", "examples", "build.rs"]
        .iter()
        .map(|d| package.join(d))
        .collect();
    while let Some(p) = stack.pop() {
        if p.is_dir() {
            stack.extend(std::fs::read_dir(&p).unwrap().map(|e| e.unwrap().path()));
        } else if p.is_file() && p.extension().is_some_and(|e| e == "rs") {
            text.push_str(&std::fs::read_to_string(&p).unwrap());
        }
    }
    text
}

/// Dependencies no source names, and why each is declared.
const NAMED_ELSEWHERE: &[(&str, &str)] = &[
    // The gRPC code protox and tonic-prost-build generate into OUT_DIR calls it.
    ("tonic-prost", "the generated gRPC code's codec"),
];

#[test]
fn no_package_declares_a_dependency_its_code_never_names() {
    let mut packages = vec![root()];
    packages.extend(crates());
    for package in packages {
        let manifest = std::fs::read_to_string(package.join("Cargo.toml")).unwrap();
        let code = sources(&package);
        for (section, name) in declared(&manifest) {
            if NAMED_ELSEWHERE.iter().any(|(n, _)| *n == name) {
                continue;
            }
            let ident = name.replace('-', "_");
            let named = [
                format!("{ident}::"),
                format!("use {ident}"),
                format!("{ident}!"),
            ]
            .iter()
            .any(|form| code.contains(form.as_str()));
            assert!(
                named,
                "{}: [{section}] declares `{name}`, which no source of the package names",
                package.display()
            );
        }
    }
}

/// The README is a newcomer's front door: at most 400 lines, the architecture within its
/// first 150 (measurements beyond the current figures live in docs/).
#[test]
fn the_readme_is_short_and_shows_the_architecture_early() {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let lines: Vec<&str> = readme.lines().collect();
    assert!(lines.len() <= 400, "README.md has {} lines", lines.len());
    let at = lines
        .iter()
        .position(|l| l.starts_with("## ") && (l.contains("Architecture") || l.contains("Layout")));
    assert!(
        at.is_some_and(|i| i < 150),
        "README.md: no Architecture or Layout heading in its first 150 lines"
    );
}

/// The layers: the core knows no other rackfocus crate, the scene reader and the protocol
/// only the core, the bundle crate is where protocol and scenes meet, and the coordinator
/// and the worker meet only over the protocol (neither names the other). Dev-dependencies
/// (tests) are free.
#[test]
fn each_crate_depends_only_on_the_layers_below_it() {
    let allowed: &[(&str, &[&str])] = &[
        ("core", &[]),
        ("scene", &["rackfocus-core"]),
        ("proto", &["rackfocus-core"]),
        (
            "bundle",
            &["rackfocus-core", "rackfocus-scene", "rackfocus-proto"],
        ),
        (
            "coordinator",
            &[
                "rackfocus-core",
                "rackfocus-scene",
                "rackfocus-proto",
                "rackfocus-bundle",
            ],
        ),
        (
            "worker",
            &["rackfocus-core", "rackfocus-proto", "rackfocus-bundle"],
        ),
    ];
    for (dir, ok) in allowed {
        let path = root().join("crates").join(dir).join("Cargo.toml");
        let manifest = std::fs::read_to_string(&path).unwrap();
        for (section, name) in declared(&manifest) {
            if section == "dev-dependencies" || !name.starts_with("rackfocus") {
                continue;
            }
            assert!(
                ok.contains(&name.as_str()),
                "crates/{dir} depends on {name}, which is not a layer below it"
            );
        }
    }
}
