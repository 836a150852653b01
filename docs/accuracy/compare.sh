# Sourced by docs/accuracy's comparison scripts (pbrt-v4.sh, media.sh, motion.sh, hair.sh),
# which set R (the rackfocus binary) and tmp (a scratch folder) first.
#
#   compare_one OUT STEM SCENE REF PNG_A PNG_REF WARN [RENDER ARGS...]
#
# Renders SCENE with the RENDER ARGS and --json into OUT/STEM-render.json, then diffs it
# against the reference REF into OUT/STEM-diff.json (`rackfocus diff --json`: a = rackfocus,
# b = the reference), OUT/PNG_A (rackfocus), OUT/PNG_REF (the reference, mapped alike) and
# OUT/STEM-diff.png (red: rackfocus brighter, blue: darker, full at 25%). WARN says what the
# render may print on stderr: `any`, `none` (a warning stops the script), or a pattern the
# render must print (the warning the scene is there to give). A render that fails, or a
# diff that cannot compare, stops the script with the error shown; images that differ do
# not (diff's exit 1).
compare_one() {
  local out=$1 stem=$2 scene=$3 ref=$4 png_a=$5 png_ref=$6 warn=$7 rc=0
  shift 7
  "$R" render "$scene" -o "$tmp/$stem.exr" "$@" --json > "$out/$stem-render.json" \
    2> "$tmp/$stem.err" || { cat "$tmp/$stem.err" >&2; exit 1; }
  case $warn in
    any) ;;
    none) if grep -qi warning "$tmp/$stem.err"; then cat "$tmp/$stem.err" >&2; exit 1; fi ;;
    *) grep -q "$warn" "$tmp/$stem.err" || { cat "$tmp/$stem.err" >&2; exit 1; } ;;
  esac
  "$R" diff --json "$tmp/$stem.exr" "$ref" --png-a "$out/$png_a" --png-b "$out/$png_ref" \
    --diff-png "$out/$stem-diff.png" > "$out/$stem-diff.json" || rc=$?
  [ "$rc" -le 1 ] || exit "$rc"
}
