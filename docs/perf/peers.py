"""rackfocus beside Mitsuba 3 and pbrt-v4, side by side in one run (called by peers.sh).

Each peer renders the same scenes: spheres-dof and bunny-dof, translated here from their
TOML files into a Mitsuba 3 scene dictionary and a pbrt-v4 scene file (only the features
those two scenes use; anything else stops the script, naming the field), and pbrt-v4's own
coffee and Cornell box files from ../shared/data against rackfocus reading the same files.
Times are CPU seconds of one thread, the runs of the renderers interleaved; the median of
PEERS_RUNS (default 3) is reported with the range. RMSE is `rackfocus diff`'s, against a
reference rackfocus renders with another seed at 16 times the spp.

    python3 docs/perf/peers.py RACKFOCUS PBRT_OR_EMPTY MITSUBA_OR_EMPTY OUT.md WORKDIR
"""

import json
import math
import os
import resource
import statistics
import struct
import subprocess
import sys
import tomllib

RUNS = int(os.environ.get("PEERS_RUNS", "3"))
BENCH = [("spheres-dof", "scenes/spheres-dof.toml"), ("bunny-dof", "scenes/bunny-dof.toml")]
DATA = "../shared/data/scenes"
# name, pbrt-v4 file, width, height (the sizes of pbrt-v4's renders in ../shared/data)
REAL = [
    ("coffee", f"{DATA}/coffee/scene-v4.pbrt", 200, 250),
    ("cornell-box", f"{DATA}/cornell-box/scene-v4.pbrt", 256, 256),
]


class Unsupported(Exception):
    pass


# ----------------------------------------------------------------------------------------
# The scene, as the two benchmark files give it


def sub(a, b):
    return [x - y for x, y in zip(a, b)]


def dot(a, b):
    return sum(x * y for x, y in zip(a, b))


def cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def normalize(a):
    n = math.sqrt(dot(a, a))
    return [x / n for x in a]


def known(table, keys, where):
    extra = set(table) - set(keys)
    if extra:
        raise Unsupported(f"{where}: {sorted(extra)} not translated to the peers")


def camera(scene, path):
    """The thin lens as rackfocus resolves it (crates/scene/src/camera.rs)."""
    cam, img = scene["camera"], scene["image"]
    known(cam, ["look_from", "look_at", "up", "vfov", "lens_radius", "f_number",
                "sensor_width", "focus_distance", "focus_point"], f"{path} [camera]")
    eye, target = cam["look_from"], cam["look_at"]
    up = cam.get("up", [0, 1, 0])
    vfov = cam["vfov"]
    w, h = img["width"], img["height"]
    if "lens_radius" in cam:
        radius = cam["lens_radius"]
    else:
        tan_larger = math.tan(math.radians(vfov) / 2) * max(w / h, 1)
        focal_mm = cam.get("sensor_width", 36) * 0.5 / tan_larger
        radius = focal_mm / 1000 / (2 * cam["f_number"])
    fwd = normalize(sub(target, eye))
    if "focus_distance" in cam:
        focus = cam["focus_distance"]
    else:
        focus = dot(sub(cam.get("focus_point", target), eye), fwd)
    if h > w:
        raise Unsupported(f"{path}: a portrait image (the peers' fov is the shorter axis)")
    return {"eye": eye, "target": target, "up": up, "vfov": vfov, "radius": radius,
            "focus": focus, "width": w, "height": h}


def read_scene(path):
    with open(path, "rb") as f:
        scene = tomllib.load(f)
    known(scene, ["camera", "image", "render", "environment", "materials", "shapes"], path)
    img = scene["image"]
    known(img, ["width", "height", "spp", "filter", "filter_radius"], f"{path} [image]")
    filt = img.get("filter", "box")
    default_radius = {"box": 0.5, "tent": 1.0}
    if filt not in default_radius:
        raise Unsupported(f"{path}: image.filter {filt!r}")
    known(scene.get("render", {}), ["max_depth"], f"{path} [render]")
    materials = {}
    for name, m in scene["materials"].items():
        where = f"{path} [materials.{name}]"
        kind = m["type"]
        fields = {"diffuse": ["albedo"], "dielectric": ["ior"], "emissive": ["radiance"],
                  "conductor": ["eta", "k", "roughness"]}
        if kind not in fields:
            raise Unsupported(f"{where}: type {kind!r}")
        known(m, ["type"] + fields[kind], where)
        materials[name] = m
    shapes = []
    for i, s in enumerate(scene["shapes"]):
        where = f"{path} shapes[{i}]"
        fields = {"sphere": ["center", "radius"], "quad": ["origin", "edge_u", "edge_v"],
                  "mesh": ["file", "scale", "translate"]}
        if s["type"] not in fields:
            raise Unsupported(f"{where}: type {s['type']!r}")
        known(s, ["type", "material"] + fields[s["type"]], where)
        s = dict(s)
        if s["type"] == "mesh":
            s["file"] = os.path.normpath(os.path.join(os.path.dirname(path), s["file"]))
        shapes.append(s)
    env = scene.get("environment", {})
    known(env, ["radiance"], f"{path} [environment]")
    return {
        "camera": camera(scene, path),
        "spp": img.get("spp", 16),
        "filter": filt,
        "filter_radius": img.get("filter_radius", default_radius[filt]),
        "max_depth": scene.get("render", {}).get("max_depth", 5),
        "sky": env.get("radiance"),
        "materials": materials,
        "shapes": shapes,
    }


def read_obj(path):
    """Positions and triangles of an OBJ file with plain `v` and `f` lines."""
    points, faces = [], []
    with open(path) as f:
        for line in f:
            p = line.split()
            if not p:
                continue
            if p[0] == "v":
                points.append([float(x) for x in p[1:4]])
            elif p[0] == "f":
                idx = [int(x.split("/")[0]) - 1 for x in p[1:]]
                faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
            elif p[0] == "vn":
                raise Unsupported(f"{path}: vertex normals (smooth shading) not translated")
    return points, faces


# ----------------------------------------------------------------------------------------
# pbrt-v4


def pbrt_material(m):
    kind = m["type"]
    if kind == "diffuse":
        return 'Material "diffuse" "rgb reflectance" [ %g %g %g ]' % tuple(m["albedo"])
    if kind == "dielectric":
        return 'Material "dielectric" "float eta" [ %g ]' % m.get("ior", 1.5)
    if kind == "conductor":
        alpha = m.get("roughness", 0) ** 2
        return ('Material "conductor" "rgb eta" [ %g %g %g ] "rgb k" [ %g %g %g ] '
                '"float roughness" [ %g ] "bool remaproughness" false'
                % (*m["eta"], *m["k"], alpha))
    return 'Material "diffuse" "rgb reflectance" [ 0 0 0 ]'


def write_ply(path, points, faces):
    with open(path, "wb") as f:
        f.write(b"ply\nformat binary_little_endian 1.0\n")
        f.write(b"element vertex %d\nproperty float x\nproperty float y\nproperty float z\n"
                % len(points))
        f.write(b"element face %d\nproperty list uint8 int vertex_indices\nend_header\n"
                % len(faces))
        for p in points:
            f.write(struct.pack("<3f", *p))
        for t in faces:
            f.write(struct.pack("<B3i", 3, *t))


def write_pbrt(scene, path):
    c = scene["camera"]
    # pbrt-v4's LookAt gives rackfocus's image as it is (checked: mirrored, spheres-dof's
    # RMSE at 16 spp is 0.197 against 0.044).
    out = ["LookAt %g %g %g  %g %g %g  %g %g %g" % (*c["eye"], *c["target"], *c["up"]),
           'Camera "perspective" "float fov" [ %g ] "float lensradius" [ %.9g ] '
           '"float focaldistance" [ %.9g ]' % (c["vfov"], c["radius"], c["focus"]),
           'Sampler "zsobol" "integer pixelsamples" [ %d ]' % scene["spp"],
           'Integrator "path" "integer maxdepth" [ %d ]' % scene["max_depth"],
           'PixelFilter "%s" "float xradius" [ %g ] "float yradius" [ %g ]'
           % ({"box": "box", "tent": "triangle"}[scene["filter"]], scene["filter_radius"],
              scene["filter_radius"]),
           'Film "rgb" "integer xresolution" [ %d ] "integer yresolution" [ %d ] '
           '"string filename" [ "pbrt.exr" ]' % (c["width"], c["height"]),
           "WorldBegin"]
    if scene["sky"]:
        out.append('LightSource "infinite" "rgb L" [ %g %g %g ]' % tuple(scene["sky"]))
    for i, s in enumerate(scene["shapes"]):
        m = scene["materials"][s["material"]]
        out.append("AttributeBegin")
        out.append(pbrt_material(m))
        if m["type"] == "emissive":
            out.append('AreaLightSource "diffuse" "rgb L" [ %g %g %g ]' % tuple(m["radiance"]))
        if s["type"] == "sphere":
            out.append("Translate %g %g %g" % tuple(s["center"]))
            out.append('Shape "sphere" "float radius" [ %g ]' % s["radius"])
        elif s["type"] == "quad":
            o, u, v = s["origin"], s["edge_u"], s["edge_v"]
            p = [o, [a + b for a, b in zip(o, u)], [a + b + d for a, b, d in zip(o, u, v)],
                 [a + d for a, d in zip(o, v)]]
            out.append('Shape "trianglemesh" "point3 P" [ %s ] "integer indices" [ 0 1 2 0 2 3 ]'
                       % " ".join("%g" % x for q in p for x in q))
        else:
            points, faces = read_obj(s["file"])
            k, t = s.get("scale", 1), s.get("translate", [0, 0, 0])
            ply = os.path.join(os.path.dirname(path), f"mesh{i}.ply")
            write_ply(ply, [[k * x + d for x, d in zip(q, t)] for q in points], faces)
            out.append('Shape "plymesh" "string filename" [ "%s" ]' % os.path.basename(ply))
        out.append("AttributeEnd")
    with open(path, "w") as f:
        f.write("\n".join(out) + "\n")


def cpu_of_child(cmd, cwd=None):
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(cmd, cwd=cwd, check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def pbrt_run(pbrt, scene_file, spp, out):
    """CPU seconds of pbrt-v4 rendering SPP samples a pixel, one thread, less its start (the
    same file at 1/16 of the spp, scaled): the render alone, as rackfocus's cpu_seconds."""
    def cpu(n, image):
        return cpu_of_child([pbrt, "--nthreads", "1", "--spp", str(n), "--outfile", image,
                             os.path.basename(scene_file)], cwd=os.path.dirname(scene_file))
    few = max(spp // 16, 1)
    full = cpu(spp, out)
    short = cpu(few, out + ".short.exr")
    return (full - short) * spp / (spp - few)


def pbrt_copy(src, width, height, work):
    """pbrt-v4's file at another size: a copy beside links to everything it reads."""
    d = os.path.join(work, "pbrt-" + os.path.basename(os.path.dirname(src)))
    os.makedirs(d, exist_ok=True)
    base = os.path.dirname(os.path.abspath(src))
    for entry in os.listdir(base):
        link = os.path.join(d, entry)
        if not os.path.lexists(link):
            os.symlink(os.path.join(base, entry), link)
    text = open(src).read()
    for axis, n in (("x", width), ("y", height)):
        key = f'"integer {axis}resolution" [ '
        if key not in text:
            raise Unsupported(f"{src}: no {key}...] to set the size in")
        start = text.index(key) + len(key)
        end = text.index("]", start)
        text = text[:start] + f"{n} " + text[end:]
    dst = os.path.join(d, "peers-" + os.path.basename(src))
    with open(dst, "w") as f:
        f.write(text)
    return dst


# ----------------------------------------------------------------------------------------
# Mitsuba 3 (run in its own Python: MITSUBA may name another interpreter)

MITSUBA_RUNNER = r'''
import json, sys, time
import drjit as dr, mitsuba as mi, numpy as np
mi.set_variant("llvm_ad_rgb")
dr.set_thread_count(1)
job = json.loads(sys.argv[1])
scene = job["scene"]
c = scene["camera"]
def rgb(v): return {"type": "rgb", "value": v}
def bsdf(m):
    t = m["type"]
    if t == "diffuse": return {"type": "twosided", "b": {"type": "diffuse", "reflectance": rgb(m["albedo"])}}
    if t == "dielectric": return {"type": "dielectric", "int_ior": m.get("ior", 1.5), "ext_ior": 1.0}
    if t == "conductor":
        return {"type": "twosided", "b": {"type": "roughconductor", "distribution": "ggx",
                "alpha": m.get("roughness", 0) ** 2, "eta": rgb(m["eta"]), "k": rgb(m["k"])}}
    return {"type": "diffuse", "reflectance": rgb([0, 0, 0])}
T = mi.ScalarTransform4f
d = {"type": "scene",
     "integrator": {"type": "path", "max_depth": scene["max_depth"] + 1},
     "sensor": {"type": "thinlens", "fov": c["vfov"], "fov_axis": "y",
                "aperture_radius": c["radius"], "focus_distance": c["focus"],
                "to_world": T().look_at(origin=c["eye"], target=c["target"], up=c["up"]),
                "film": {"type": "hdrfilm", "width": c["width"], "height": c["height"],
                         "rfilter": {"type": scene["filter"]} if scene["filter"] == "box" else
                                    {"type": "tent", "radius": scene["filter_radius"]}},
                "sampler": {"type": job["sampler"], "sample_count": scene["spp"]}}}
if scene["sky"]:
    d["sky"] = {"type": "constant", "radiance": rgb(scene["sky"])}
for i, s in enumerate(scene["shapes"]):
    m = scene["materials"][s["material"]]
    if s["type"] == "sphere":
        shape = {"type": "sphere", "center": s["center"], "radius": s["radius"]}
    elif s["type"] == "quad":
        o, u, v = s["origin"], s["edge_u"], s["edge_v"]
        n = [u[1]*v[2]-u[2]*v[1], u[2]*v[0]-u[0]*v[2], u[0]*v[1]-u[1]*v[0]]
        l = sum(x * x for x in n) ** 0.5
        n = [x / l for x in n]
        mid = [o[k] + (u[k] + v[k]) / 2 for k in range(3)]
        shape = {"type": "rectangle", "to_world": T([[u[0]/2, v[0]/2, n[0], mid[0]],
                 [u[1]/2, v[1]/2, n[1], mid[1]], [u[2]/2, v[2]/2, n[2], mid[2]], [0, 0, 0, 1]])}
    else:
        k, t = s.get("scale", 1), s.get("translate", [0, 0, 0])
        shape = {"type": "obj", "filename": s["file"], "face_normals": True,
                 "to_world": T().translate(t) @ T().scale(k)}
    shape["bsdf"] = bsdf(m)
    if m["type"] == "emissive":
        shape["emitter"] = {"type": "area", "radiance": rgb(m["radiance"])}
    d[f"shape{i}"] = shape
loaded = mi.load_dict(d)
img = mi.render(loaded, spp=scene["spp"], seed=99)  # compiles the kernel, not timed
dr.eval(img); dr.sync_thread()
t = time.process_time()
img = mi.render(loaded, spp=scene["spp"], seed=1)
dr.eval(img); dr.sync_thread()
t = time.process_time() - t
first = np.array(mi.Bitmap(img))
# Writing a bitmap waits for a second thread of drjit's pool (with one, it never returns).
dr.set_thread_count(2)
# Mitsuba's image is rackfocus's mirrored left to right.
mi.Bitmap(first[:, ::-1, :].copy()).write(job["out"])
mi.Bitmap(first).write(job["out"] + ".unflipped.exr")
print(t)
'''


def mitsuba_run(python, scene, sampler, out, work):
    """CPU seconds of one Mitsuba render in a process of its own (its kernel compiled, or
    read from drjit's cache, by a first render that is not timed)."""
    runner = os.path.join(work, "mitsuba_runner.py")
    if not os.path.exists(runner):
        with open(runner, "w") as f:
            f.write(MITSUBA_RUNNER)
    job = json.dumps({"scene": scene, "sampler": sampler, "out": out})
    res = subprocess.run([python, runner, job], check=True, capture_output=True, text=True)
    return float(res.stdout.strip().splitlines()[-1])


# ----------------------------------------------------------------------------------------
# rackfocus, and the comparison


def rackfocus_run(rf, scene_file, out, extra=()):
    res = subprocess.run([rf, "render", scene_file, "--threads", "1", "--json", "-o", out,
                          *extra], check=True, capture_output=True, text=True)
    return json.loads(res.stdout)["cpu_seconds"]


def rmse(rf, image, reference):
    res = subprocess.run([rf, "diff", "--json", image, reference], capture_output=True,
                         text=True)
    if res.returncode > 1:
        sys.exit(f"peers.py: rackfocus diff {image} {reference}: {res.stderr.strip()}")
    return json.loads(res.stdout)["rmse"]


def check_orientation(rf, name, image, unflipped, reference):
    a, b = rmse(rf, image, reference), rmse(rf, unflipped, reference)
    if not a < b:
        sys.exit(f"peers.py: {name}'s image is closer to the reference unmirrored "
                 f"({b:.4f} against {a:.4f}): the translation's orientation is wrong")


def spread(times, samples):
    rates = sorted(samples / t / 1e6 for t in times)
    return statistics.median(rates), rates[0], rates[-1], statistics.median(times)


def no_roulette_copy(path, scene, work):
    """The scene file with Russian roulette from max_depth on, as Mitsuba 3's path tracer
    starts it (its rr_depth 5 with max_depth 6), its mesh paths made absolute."""
    text = open(path).read()
    for s in scene["shapes"]:
        if s["type"] == "mesh":
            rel = os.path.relpath(s["file"], os.path.dirname(path))
            text = text.replace(f'"{rel}"', f'"{os.path.abspath(s["file"])}"')
    if "[render]\n" not in text:
        raise Unsupported(f"{path}: no [render] table to set rr_depth in")
    text = text.replace("[render]\n", f"[render]\nrr_depth = {scene['max_depth']}\n", 1)
    dst = os.path.join(work, "rr-" + os.path.basename(path))
    with open(dst, "w") as f:
        f.write(text)
    return dst


def bench_scene(tools, name, path, work):
    rf, pbrt, mitsuba = tools
    scene = read_scene(path)
    c = scene["camera"]
    samples = c["width"] * c["height"] * scene["spp"]
    ref = os.path.join(work, f"{name}-reference.exr")
    subprocess.run([rf, "render", path, "--spp", str(16 * scene["spp"]), "--seed", "1",
                    "-o", ref], check=True, capture_output=True)
    late = no_roulette_copy(path, scene, work)
    arms = {
        "rackfocus": lambda out: rackfocus_run(rf, path, out),
        f"rackfocus, `rr_depth = {scene['max_depth']}` (Mitsuba's roulette start)":
            lambda out: rackfocus_run(rf, late, out),
    }
    if pbrt:
        pfile = os.path.join(work, f"{name}.pbrt")
        write_pbrt(scene, pfile)
        arms["pbrt-v4 (zsobol, spectral)"] = lambda out: pbrt_run(pbrt, pfile, scene["spp"],
                                                                   os.path.abspath(out))
    if mitsuba:
        for sampler in ("independent", "multijitter"):
            arms[f"Mitsuba 3 `llvm_ad_rgb`, {sampler}"] = (
                lambda out, sampler=sampler: mitsuba_run(mitsuba, scene, sampler, out, work))
    times = {k: [] for k in arms}
    images = {k: os.path.join(work, f"{name}-{i}.exr") for i, k in enumerate(arms)}
    for run in range(RUNS):
        for k, arm in arms.items():
            # The first run's image is the one compared; the others go elsewhere.
            times[k].append(arm(images[k] if run == 0 else images[k] + ".again.exr"))
    rows = []
    for k in times:
        if k.startswith("Mitsuba"):
            check_orientation(rf, k, images[k], images[k] + ".unflipped.exr", ref)
        med, lo, hi, t = spread(times[k], samples)
        e = rmse(rf, images[k], ref)
        rows.append((k, med, lo, hi, t, e, 1 / (e * e * t)))
    return scene, rows


def real_scene(tools, name, path, width, height, work):
    rf, pbrt, _ = tools
    spp = 64
    arms = {
        "rackfocus": lambda out: rackfocus_run(
            rf, path, out, ["--width", str(width), "--height", str(height), "--spp", "64"]),
        "rackfocus `--spectral`": lambda out: rackfocus_run(
            rf, path, out, ["--width", str(width), "--height", str(height), "--spp", "64",
                            "--spectral"]),
    }
    if pbrt:
        copy = pbrt_copy(path, width, height, work)
        arms["pbrt-v4"] = lambda out: pbrt_run(pbrt, copy, spp, os.path.abspath(out))
    times = {k: [] for k in arms}
    for _ in range(RUNS):
        for i, (k, run) in enumerate(arms.items()):
            times[k].append(run(os.path.join(work, f"{name}-{i}.exr")))
    return times


def main():
    rf, pbrt, mitsuba, out_md, work = sys.argv[1:6]
    tools = (rf, pbrt or None, mitsuba or None)
    version = subprocess.run([rf, "--version"], capture_output=True, text=True).stdout.strip()
    cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo")
                if l.startswith("model name")), "an unknown processor")
    lines = ["# rackfocus beside its peers, side by side", "",
             f"On {os.cpu_count()} cores of {cpu}, shared with whatever else ran.", "",
             f"Written by `docs/perf/peers.sh` with {version}"
             + (f", pbrt-v4 `{pbrt}`" if pbrt else ", without pbrt-v4")
             + (", Mitsuba 3 " + subprocess.run(
                 [mitsuba, "-c", "import mitsuba; print(mitsuba.__version__)"],
                 capture_output=True, text=True).stdout.strip() if mitsuba else
                ", without Mitsuba 3")
             + f". One thread each, {RUNS} interleaved runs, the median (range). CPU seconds "
             "are the render's, without the scene's loading: rackfocus's `cpu_seconds`, "
             "Mitsuba's `mi.render` after a first render that compiles its kernel, pbrt-v4's "
             "whole process less the same file at 1/16 of the spp. RMSE is `rackfocus "
             "diff`'s against rackfocus at 16x the spp with another seed (its own noise is "
             "in every row alike: about a quarter of the row's); efficiency is "
             "1 / (RMSE^2 x CPU s). The scenes are translated from their TOML files by "
             "docs/perf/peers.py: the same camera, lens, materials, lights, filter and depth "
             "(Mitsuba's `max_depth` counts the camera ray: max_depth + 1). Mitsuba's image "
             "is mirrored left to right to rackfocus's, and checked to be closer so.", ""]
    for name, path in BENCH:
        scene, rows = bench_scene(tools, name, path, work)
        c = scene["camera"]
        start = len(lines)
        lines += [f"## {name}, {c['width']}x{c['height']}, {scene['spp']} spp", "",
                  "| renderer | M samples per CPU-second | CPU s | RMSE | efficiency |",
                  "|---|---|---|---|---|"]
        for k, med, lo, hi, t, e, eff in rows:
            lines.append(f"| {k} | {med:.2f} ({lo:.2f}-{hi:.2f}) | {t:.2f} | {e:.4f} | "
                         f"{eff:,.0f} |")
        base = rows[0][1]
        lines += [""] + [f"rackfocus / {k}, samples per CPU-second: {base / med:.2f}x"
                         for k, med, *_ in rows if not k.startswith("rackfocus")]
        lines += ["", "Issue 30's target: rackfocus's samples per CPU-second at least Mitsuba "
                  "3 `llvm_ad_rgb`'s (independent), with its RMSE no worse than 0.0086 on "
                  "spheres-dof.", ""]
        print("\n".join(lines[start:]), file=sys.stderr)
    if os.path.isdir(DATA):
        lines += ["## pbrt-v4's own files, 64 spp", "",
                  "| scene | " + " | ".join(["rackfocus CPU s", "rackfocus `--spectral` CPU s"]
                                            + (["pbrt-v4 CPU s", "rackfocus / pbrt-v4",
                                                "spectral / pbrt-v4"] if pbrt else [])) + " |",
                  "|---|---|---|" + ("---|---|---|" if pbrt else "")]
        print("timing pbrt-v4's own files", file=sys.stderr)
        for name, path, w, h in REAL:
            times = real_scene(tools, name, path, w, h, work)
            med = {k: statistics.median(v) for k, v in times.items()}
            cells = [f"{med[k]:.1f} ({min(v):.1f}-{max(v):.1f})" for k, v in times.items()]
            if pbrt:
                p = med["pbrt-v4"]
                cells += [f"{med['rackfocus'] / p:.2f}", f"{med['rackfocus `--spectral`'] / p:.2f}"]
            lines.append(f"| {name} {w}x{h} | " + " | ".join(cells) + " |")
        lines += ["", "Issue 30's target: coffee in at most 0.25 of pbrt-v4's CPU seconds."]
        lines.append("")
    else:
        lines += [f"pbrt-v4's own files were not timed: {DATA} is absent.", ""]
    with open(out_md, "w") as f:
        f.write("\n".join(lines))


if __name__ == "__main__":
    try:
        main()
    except Unsupported as e:
        sys.exit(f"peers.py: {e}")
    except subprocess.CalledProcessError as e:
        sys.exit(f"peers.py: {' '.join(map(str, e.cmd))} exited {e.returncode}: "
                 f"{(e.stderr or '').strip()[-500:]}")
