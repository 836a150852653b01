//! The README's figures are the ones `docs/make-figures.sh` and the scripts beside it write:
//! every figure in any section of the README must appear, verbatim, in one of those files.
//!
//! A figure is a number with a decimal point or thousands separators (0.0085, 1,690, 5.2),
//! or any number given as a percentage, a ratio or in a unit of memory, time or millions
//! (28%, 3x, 21 MiB, 9.2 ms, 4.8 M). Plain integers (64 spp, 320x240, 9 runs, 2 cores) are
//! settings, and so is anything in a code span (`--verify-fraction 0.02`); a number right
//! after "within " is a test's tolerance, not a measurement, and a licence's version
//! (Apache-2.0, CC-BY 3.0) is part of its name.

use crate::util::repo;

/// The files docs/make-figures.sh writes (directly or through the scripts it runs), and
/// docs/accuracy/adaptive.sh's reports.
const FIGURE_FILES: &[&str] = &[
    "docs/accuracy/adaptive/spheres/README.md",
    "docs/accuracy/adaptive/spheres/bound.txt",
    "docs/accuracy/adaptive/cornell/README.md",
    "docs/accuracy/adaptive/cornell/bound.txt",
    "docs/accuracy/adaptive/bunny/README.md",
    "docs/accuracy/adaptive/bunny/bound.txt",
    "docs/perf/speed.md",
    "docs/perf/instructions.txt",
    "docs/perf/criterion.md",
    "docs/perf/ablations.md",
    "docs/perf/exr-compression.txt",
    "docs/perf/peers.md",
    "docs/accuracy/README.md",
    "docs/accuracy/stress.md",
    "docs/accuracy/pbrt-v4/README.md",
    "docs/accuracy/media/README.md",
    "docs/accuracy/motion/README.md",
    "docs/accuracy/hair/README.md",
    "docs/accuracy/spectral-albedo.txt",
    "docs/perf/spectral.md",
    "docs/cluster/overhead.md",
    "docs/cluster/capacity.txt",
    "docs/cluster/animate.txt",
    "docs/cluster/model.txt",
    "docs/cluster/soak.md",
    "docs/cluster/soak-fraction-0.02.md",
];

const UNITS: &[&str] = &["%", "x", " MiB", " KiB", " GiB", " ms", " M", " G"];

fn is_num_char(c: char) -> bool {
    c.is_ascii_digit() || c == '.' || c == ','
}

/// The numbers of `text` as tokens: maximal runs of digits, '.' and ',' that start with a
/// digit, without a trailing '.' or ',', each with the text before and after it.
fn numbers(text: &str) -> Vec<(&str, &str, &str)> {
    let mut out = Vec::new();
    let b = text.as_bytes();
    let mut i = 0;
    while i < b.len() {
        let starts = b[i].is_ascii_digit() && (i == 0 || !is_num_char(b[i - 1] as char));
        if !starts {
            i += 1;
            continue;
        }
        let mut j = i;
        while j < b.len() && is_num_char(b[j] as char) {
            j += 1;
        }
        let tok = text[i..j].trim_end_matches(['.', ',']);
        out.push((&text[..i], tok, &text[i + tok.len()..]));
        i = j;
    }
    out
}

fn is_figure(before: &str, tok: &str, after: &str) -> bool {
    const NAMES: &[&str] = &["within ", "Apache-", "CC-BY ", "licenses/by/"];
    if NAMES.iter().any(|n| before.ends_with(n)) {
        return false;
    }
    let interior = |c: char| tok.trim_end_matches(c).contains(c);
    if interior('.') || interior(',') {
        return true;
    }
    UNITS.iter().any(|u| {
        after.starts_with(u)
            && !after[u.len()..]
                .chars()
                .next()
                .is_some_and(|c| c.is_ascii_alphanumeric())
    })
}

/// The README text of one section, up to the next heading of the same or a higher level,
/// with code spans removed.
fn section<'a>(readme: &'a str, heading: &str) -> String {
    let level = heading.split(' ').next().unwrap().len();
    let start = readme
        .lines()
        .position(|l| l == heading)
        .unwrap_or_else(|| panic!("README has no section {heading:?}"));
    let body: Vec<&'a str> = readme
        .lines()
        .skip(start + 1)
        .take_while(|l| {
            let hashes = l.chars().take_while(|&c| c == '#').count();
            !(hashes > 0 && hashes <= level && l[hashes..].starts_with(' '))
        })
        .collect();
    let text = body.join("\n");
    // Drop code spans: `...`.
    text.split('`')
        .enumerate()
        .filter(|(k, _)| k % 2 == 0)
        .map(|(_, s)| s)
        .collect::<Vec<_>>()
        .join(" ")
}

/// Every section of the README: its `##` headings (a `###` is inside one).
fn sections(readme: &str) -> Vec<&str> {
    readme.lines().filter(|l| l.starts_with("## ")).collect()
}

fn readme_figures(readme: &str) -> Vec<String> {
    let mut figures = Vec::new();
    for h in sections(readme) {
        let text = section(readme, h);
        for (before, tok, after) in numbers(&text) {
            if is_figure(before, tok, after) && !figures.iter().any(|f| f == tok) {
                figures.push(tok.to_string());
            }
        }
    }
    figures
}

#[test]
fn the_figure_rule_tells_figures_from_settings() {
    let text = "64 spp at 320x240: 4.8 M samples, 1,690 a sample, 28% less, 1.184x, 3x, 21 MiB, 9 runs, 2 cores, 9.2 ms, 1e7, within 1.5 px, Apache-2.0, CC-BY 3.0";
    let figs: Vec<&str> = numbers(text)
        .into_iter()
        .filter(|(b, t, a)| is_figure(b, t, a))
        .map(|(_, t, _)| t)
        .collect();
    assert_eq!(figs, ["4.8", "1,690", "28", "1.184", "3", "21", "9.2"]);
    let readme = "# x\n## Accuracy\nRMSE 0.0085 with `--spp 0.5`.\n### Sub\n1.5x\n## Next\n7.25\n";
    assert_eq!(readme_figures(readme), ["0.0085", "1.5", "7.25"]);
}

#[test]
fn every_figure_in_the_readme_is_in_a_file_a_figure_script_writes() {
    let root = repo();
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let mut files = String::new();
    for f in FIGURE_FILES {
        let text = std::fs::read_to_string(root.join(f))
            .unwrap_or_else(|e| panic!("{f}: {e} (docs/make-figures.sh writes it)"));
        files.push_str(&text);
        files.push('\n');
    }
    let known: std::collections::HashSet<&str> =
        numbers(&files).into_iter().map(|(_, t, _)| t).collect();
    let figures = readme_figures(&readme);
    assert!(figures.len() > 30, "only {} figures found", figures.len());
    let missing: Vec<&String> = figures
        .iter()
        .filter(|f| !known.contains(f.as_str()))
        .collect();
    assert!(
        missing.is_empty(),
        "README figures that no file docs/make-figures.sh writes contains: {missing:?}"
    );
}
