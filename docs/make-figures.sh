#!/usr/bin/env bash
# Regenerates every performance and accuracy figure the README quotes, into files under docs/
# (the README quotes those files verbatim; tests/cli/figures.rs checks that it does):
#
#   docs/perf/speed.md           render --json on spheres-dof and bunny-dof: samples per
#                                CPU-second, samples per second, rays per sample, peak
#                                memory; 9 interleaved runs, median and range
#   docs/perf/instructions.txt   instructions per sample (callgrind; docs/perf/instructions.sh)
#   docs/perf/criterion.md       cargo bench -p rackfocus-core, one run
#   docs/perf/ablations.md       the defaults' measurements: Russian roulette depth, next-event
#                                estimation of a constant sky, pinhole against thin lens
#   docs/perf/exr-compression.txt  EXR compressions, time and size (docs/perf/exr-compression.sh)
#   docs/perf/peers.md           the peers' published figures and the targets, with sources
#   docs/perf/spectral.md        the spectral mode against RGB, samples per CPU-second
#                                (docs/perf/spectral.sh; coffee needs ../shared/data)
#   docs/accuracy/               run time against error (bench error) and stress.md
#   docs/cluster/                cluster overhead, capacity, animate, the crash-anywhere model
#                                and the soak (docs/cluster/make-figures.sh)
#   docs/accuracy/pbrt-v4/       the pbrt-v4 scenes against pbrt-v4's own renders
#                                (docs/accuracy/pbrt-v4.sh; needs ../shared/data)
#   docs/accuracy/media/         the fog box against pbrt-v4's render of it
#                                (docs/accuracy/media.sh)
#   docs/accuracy/motion/        killeroo-moving's motion blur against pbrt-v4's render
#                                (docs/accuracy/motion.sh; needs ../shared/data)
#   docs/accuracy/hair/          the hair scene against pbrt-v4's render of it
#                                (docs/accuracy/hair.sh)
#
# Usage: bash docs/make-figures.sh [PART...]   (from anywhere; builds in release mode)
# PARTs: accuracy speed ablations peers instructions exr criterion cluster pbrt spectral media
# motion hair; all of them when none is given (about 40 minutes on 2 cores). The others' files are
# kept.
set -euo pipefail
cd "$(dirname "$0")/.."
parts="${*:-accuracy speed ablations peers instructions exr criterion cluster pbrt spectral media motion hair}"
for p in $parts; do
  case " accuracy speed ablations peers instructions exr criterion cluster pbrt spectral media motion hair " in
    *" $p "*) ;;
    *) echo "make-figures.sh: unknown part '$p'" >&2; exit 2 ;;
  esac
done
want() { case " $parts " in *" $1 "*) return 0 ;; *) return 1 ;; esac; }
command -v jq >/dev/null || { echo "make-figures.sh: jq is not installed" >&2; exit 2; }
cargo build -q --release
R=target/release/rackfocus
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# Run time against error on spheres-dof (README: Accuracy), and numerical stability. The
# 4096-spp reference is cached in target/rackfocus-cache.
if want accuracy; then
  $R bench error scenes/spheres-dof.toml --spp 1,4,16,64,256 --reference-spp 4096 -o docs/accuracy
  $R bench stress -o docs/accuracy/stress.md
fi

# Render speed, whole processes, one and two threads interleaved.
if want speed; then
  $R bench speed scenes/spheres-dof.toml --runs 9 --threads 1,2 -o "$tmp/spheres.md"
  $R bench speed scenes/bunny-dof.toml --runs 5 --threads 1 -o "$tmp/bunny.md"
  { cat "$tmp/spheres.md"; echo; sed 1,2d "$tmp/bunny.md"; } > docs/perf/speed.md
fi

# Ablations at 64 spp against the same reference as docs/accuracy (these variants change the
# estimator, not the image it converges to); the pinhole has a reference of its own.
if want ablations; then
  ref=$(sed -n 's/.*cached as `\([^`]*\)`.*/\1/p' docs/accuracy/README.md)
  [ -f "$ref" ] || { echo "make-figures.sh: no reference at '$ref'" >&2; exit 1; }
  variant() { # name, sed expression on spheres-dof.toml
    sed "$2" scenes/spheres-dof.toml > "$tmp/$1.toml"
  }
  variant rr1 's/^max_depth = 5/max_depth = 5\nrr_depth = 1/'
  variant rr3 's/^max_depth = 5/max_depth = 5\nrr_depth = 3/'
  variant rr_never 's/^max_depth = 5/max_depth = 5\nrr_depth = 5/'
  variant nee_on 's/^max_depth = 5/max_depth = 5\nenvironment_nee = "on"/'
  variant pinhole 's/^lens_radius = 0.1/lens_radius = 0/'
  rmse() { # scene, sampler, extra bench error arguments -> RMSE at 64 spp
    $R bench error "$1" --spp 64 --sampler "$2" -o "$tmp/err" "${@:3}" >/dev/null 2>&1
    awk -F, 'NR == 2 { printf "%.4f", $5 }' "$tmp/err/results.csv"
  }
  rays() { # scene -> rays per sample at 64 spp
    $R render "$1" --spp 64 --json -o "$tmp/x.exr" | jq -r '.rays / .samples'
  }
  base_rays=$(rays "$tmp/rr3.toml")
  row() { # label, scene, rmse
    local r
    r=$(rays "$2")
    echo "| $1 | $3 | $(awk -v a="$r" -v b="$base_rays" 'BEGIN { printf "%.3f (%+.1f%%)", a, 100 * (a / b - 1) }') |"
  }
  {
    echo "# Ablations: spheres-dof, 320x240, 64 spp, Sobol"
    echo
    echo "RMSE against the 4096-spp reference of docs/accuracy (\`$ref\`); the pinhole against"
    echo "a 4096-spp reference of its own. Rays per sample against the default's."
    echo
    echo "| variant | RMSE | rays per sample (vs default) |"
    echo "|---|---|---|"
    row "Russian roulette after the first scattering event (rr_depth = 1, pbrt-v4's)" "$tmp/rr1.toml" "$(rmse "$tmp/rr1.toml" sobol --reference "$ref")"
    row "Russian roulette after the third (rr_depth = 3, the default)" "$tmp/rr3.toml" "$(rmse "$tmp/rr3.toml" sobol --reference "$ref")"
    row "no Russian roulette (rr_depth = max_depth = 5)" "$tmp/rr_never.toml" "$(rmse "$tmp/rr_never.toml" sobol --reference "$ref")"
    row "next-event estimation of the constant sky (environment_nee = \"on\")" "$tmp/nee_on.toml" "$(rmse "$tmp/nee_on.toml" sobol --reference "$ref")"
    row "independent sampler instead of Sobol" scenes/spheres-dof.toml "$(rmse scenes/spheres-dof.toml independent --reference "$ref")"
    row "pinhole (lens_radius = 0)" "$tmp/pinhole.toml" "$(rmse "$tmp/pinhole.toml" sobol --reference-spp 4096)"
  } > docs/perf/ablations.md
  cat docs/perf/ablations.md
fi

# The peers' figures were measured by others or in earlier sessions (they cannot all be
# built here); they are written down with their source, beside the targets.
want peers && cat > docs/perf/peers.md <<'EOF'
# Peers' figures and targets

Not measured by this script: where each figure comes from is given beside it.

| | Ray Tracing in One Weekend as published | RTIOW with a fast random generator | pbrt-v4 | source |
|---|---|---|---|---|
| samples per CPU-second, spheres-dof, one thread | 5.3 M | 9.6 M | 0.37 M | issue 14 (RTIOW built from its public source and run side by side); the project's brief (pbrt-v4) |
| instructions per sample | ~1,790 (29% in `rand()`) | ~1,340 | | issue 14 (callgrind) |
| RMSE at about 1 CPU-second (vs pbrt-v4 4096 spp) | 0.0148 | 0.0113 | 0.0176 | issue 14; the project's brief (pbrt-v4) |
| peak memory | 4 MiB | 4 MiB | | issue 14 |
| RMSE growth of spheres-dof moved by 1e6 | | | 3.4% | the project's brief |

rackfocus in issue 14's side-by-side run with RTIOW: 4.8 M samples per CPU-second, ~1,610
instructions per sample, RMSE 0.0086 at about 1 CPU-second, 18 MiB at peak.

Again on 2026-12-21 (rackfocus 6818e45; RTIOW as published, its world and camera set to
spheres-dof's and its sky to white, g++ -O3, built in a temporary folder): whole processes,
one thread, pinned, 9 pairs of `farm-bench`: rackfocus took 1.22x RTIOW's CPU time (1.311 s
against 1.079 s, medians: 3.75 M against 4.55 M samples per CPU-second, RTIOW's PPM writing
included).

Again on 2026-12-22 (rackfocus 5730e5e, the same RTIOW build), in a noisy hour: two calls of
`farm-bench`, pinned, gave rackfocus 0.98x and 0.92x RTIOW's CPU time (medians of 9 and 15
pairs: 1.158 s against 1.196 s, and 1.196 s against 1.314 s; the pairs' ratios ranged
0.83-1.10 and 0.68-1.10). About even, where the target is 1.5x faster.

Again on 2026-12-22, later (rackfocus 9345391; RTIOW rebuilt the same way): 11 pinned pairs,
rackfocus took 0.97x RTIOW's CPU time (1.095 s against 1.130 s, medians; the pairs' ratios
ranged 0.80-1.16). The same hour, against issue 14's main (574fc3b, built beside it):
bunny-dof at 64 spp took 0.71x its CPU time (4.061 s against 5.687 s, 7 pairs, 0.65-0.78),
1.40x its samples per CPU-second where the target is 3x; spheres-dof (rackfocus 65d98e8,
whose spheres path is 9345391's) 0.78x (9 pairs, 0.73-0.81), 1.28x its samples per
CPU-second.

Again on 2026-12-22, in a later session (rackfocus 0e64e59, the closest-hit traversal's
two-lane order and the branch-free any-hit and tent-filter changes; RTIOW rebuilt the same
way): 11 pinned pairs, rackfocus took 0.96x RTIOW's CPU time on spheres-dof (1.002 s against
1.045 s, medians; pairs 0.88-0.99). Against issue 14's main (574fc3b, built beside it),
bunny-dof at 64 spp took 0.66x its CPU time (3.461 s against 5.258 s, 9 pairs, 0.64-0.68):
1.51x its samples per CPU-second, where the target is 3x.

Again on 2026-12-22, in a later session (rackfocus bba87bc: a bounce's BSDF sample drawn
before its ray is traced, the frame hashed only for --json; the same RTIOW build): 11 pinned
pairs, rackfocus took 0.95x RTIOW's CPU time on spheres-dof (0.979 s against 1.033 s,
medians; pairs 0.89-1.06), 1.05x its speed where the target is 1.5x. Against the session's
start (14a16a4), 15 pairs: 0.98x the CPU time (0.981 s against 0.999 s; pairs 0.94-1.02).

How far a cheaper sampler could go on spheres-dof (scratch builds of 14a16a4, not
committed; `render --json`, one thread, three runs each, interleaved): with the scene's
`sampler = "independent"` (three hashes a 2D value) 5.6-5.8 M samples per CPU-second against
4.9-5.0 M with Sobol; with that sampler's values replaced by one multiply-and-shift of the
address (no sampler work to speak of, and no use as a sampler) 6.0-6.1 M. Without any
sampler work the render would run at about 1.2x: 8 M needs the rest of the path about 1.3x
faster again.

Where the instructions go, per sample of spheres-dof (80x60, 16 spp, one thread,
callgrind, the render loop only; rackfocus built with its closest-hit query kept out of
line to be counted, RTIOW as above with -O3 -g): rackfocus 1413 instructions, of which 373
in intersection (1.86 rays a sample, 200 a ray, six spheres tested four at a time with
pbrt-v4's error bounds) and 1040 outside it; RTIOW 1850, of which 928 in
`hittable_list::hit` (1.89 rays a sample, 491 a ray, in double precision) and 922 outside
it, 508 of those in glibc's `rand()` (9.8 calls a sample). Outside intersection rackfocus
does 1.13x the work of RTIOW as published and 2.5x that of RTIOW without its `rand()`
(414), where issue 14 asks for at most twice RTIOW's.

| target | | source |
|---|---|---|
| spheres-dof, one thread | at least 8 M samples per CPU-second, and 1.5x RTIOW as published side by side | issue 14 |
| bunny-dof, one thread | 3x the samples per CPU-second of the 2026-12 main | issue 14 |
| RMSE at 64 and 256 spp | no worse than 0.0086 / 0.0044 | issue 14 |
| peak memory of spheres-dof | under 12 MiB | issue 14 |
| converged image mean against pbrt-v4's | within 0.3% (not checked: pbrt-v4 cannot be built here) | the project's first brief |
| cluster --workers 2 against render --threads 2 | 1.10x the wall time | the cluster's issue |
| coordinator capacity | 5,000 results merged per second | the farm's capacity issue |
EOF

want instructions && bash docs/perf/instructions.sh "$R"
want exr && bash docs/perf/exr-compression.sh
if want criterion; then
  rm -rf target/criterion
  cargo bench -q -p rackfocus-core --bench core >/dev/null 2>&1
  {
    echo "# cargo bench -p rackfocus-core (criterion), one run"
    echo
    echo "Mean time per iteration; throughput in millions of elements (rays, tests, samples) per second."
    echo
    echo "| benchmark | time | throughput |"
    echo "|---|---|---|"
    for e in target/criterion/*/*/new/estimates.json; do
      d=$(dirname "$e")
      name=$(jq -r '.group_id + "/" + .function_id' "$d/benchmark.json")
      ns=$(jq -r '.mean.point_estimate' "$e")
      n=$(jq -r '.throughput.Elements // 0' "$d/benchmark.json")
      awk -v name="$name" -v ns="$ns" -v n="$n" 'BEGIN {
        t = ns >= 1e6 ? sprintf("%.3g ms", ns / 1e6) : ns >= 1e3 ? sprintf("%.3g us", ns / 1e3) : sprintf("%.3g ns", ns)
        th = n > 0 ? sprintf("%.3g M/s", n / ns * 1e3) : "-"
        printf "| %s | %s | %s |\n", name, t, th }'
    done
  } > docs/perf/criterion.md
  cat docs/perf/criterion.md
fi
want cluster && bash docs/cluster/make-figures.sh
want pbrt && bash docs/accuracy/pbrt-v4.sh "$R"
want spectral && bash docs/perf/spectral.sh "$R"
want media && bash docs/accuracy/media.sh "$R"
want motion && bash docs/accuracy/motion.sh "$R"
want hair && bash docs/accuracy/hair.sh "$R"
echo "wrote docs/perf, docs/accuracy and docs/cluster"
