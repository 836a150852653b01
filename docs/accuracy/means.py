"""Imported by docs/accuracy's comparison scripts (after compare.sh's compare_one): a table
row's cells for one comparison, read from OUT/STEM-diff.json and OUT/STEM-render.json."""
import json


def cells(out, stem, cpu_digits):
    """The cells `R | G | B | all | blocks | CPU s` (means as rackfocus / reference, per
    channel and over all; 12x12 blocks within 5%; CPU seconds to `cpu_digits` places) and
    the render's JSON report."""
    d = json.load(open(f"{out}/{stem}-diff.json"))
    r = json.load(open(f"{out}/{stem}-render.json"))
    ratios = [a / b for a, b in zip(d["means_a"], d["means_b"])]
    row = " | ".join(f"{x:.3f}" for x in ratios)
    row += (f" | {d['mean_a'] / d['mean_b']:.3f} | {100 * d['blocks_within_5pct']:.0f}% | "
            f"{r['cpu_seconds']:.{cpu_digits}f}")
    return row, r
