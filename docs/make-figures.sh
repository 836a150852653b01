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
#   docs/perf/peers.md           Mitsuba 3 and pbrt-v4 side by side (docs/perf/peers.sh; needs
#                                PBRT and MITSUBA, see there)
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

# The peers side by side in one run (pbrt-v4 and Mitsuba 3 from PBRT and MITSUBA in the
# environment; without them peers.sh says so and keeps the last peers.md).
want peers && bash docs/perf/peers.sh "$R"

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
