#!/usr/bin/env bash
# Regenerates the pictures in docs/images from the scenes in this repository.
# Usage: bash docs/make-images.sh   (from the repository root; builds in release mode)
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
rf=target/release/rackfocus
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
$rf render scenes/spheres-dof.toml -o "$tmp/a.exr" --png docs/images/spheres-dof.png --spp 256
$rf render scenes/cornell-dof.toml -o "$tmp/b.exr" --png docs/images/cornell-dof.png --spp 256
$rf render scenes/focus-grid.toml -o "$tmp/c.exr" --png docs/images/focus-plane.png
sed 's/focus_surface = "plane"/focus_surface = "sphere"/' scenes/focus-grid.toml > "$tmp/sphere.toml"
$rf render "$tmp/sphere.toml" -o "$tmp/d.exr" --png docs/images/focus-sphere.png
# Bokeh of one small bright sphere far out of focus: concentric, uniform-radius, six blades.
cat > "$tmp/bokeh.toml" <<'TOML'
[camera]
look_from = [0, 0, 0]
look_at = [0, 0, 1]
vfov = 10
lens_radius = 0.05
focus_distance = 1
[image]
width = 160
height = 160
spp = 2048
[materials.lamp]
type = "emissive"
radiance = [40, 40, 40]
[[shapes]]
type = "sphere"
center = [0, 0, 10]
radius = 0.03
material = "lamp"
TOML
$rf render "$tmp/bokeh.toml" -o "$tmp/e.exr" --png docs/images/bokeh-concentric.png
sed 's/focus_distance = 1/focus_distance = 1\nlens_sampling = "uniform-radius"/' "$tmp/bokeh.toml" > "$tmp/bokeh2.toml"
$rf render "$tmp/bokeh2.toml" -o "$tmp/f.exr" --png docs/images/bokeh-uniform-radius.png
sed 's/focus_distance = 1/focus_distance = 1\nblades = 6\nblade_rotation = 15/' "$tmp/bokeh.toml" > "$tmp/bokeh3.toml"
$rf render "$tmp/bokeh3.toml" -o "$tmp/g.exr" --png docs/images/bokeh-hexagon.png

echo "wrote docs/images/*.png (the accuracy figures are docs/make-figures.sh's)"
