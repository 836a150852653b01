//! Core benchmarks: intersection routines, BVH build and traversal on the Stanford bunny,
//! camera rays with and without a lens, and whole-render throughput on spheres-dof.
//! Run with `cargo bench -p rackfocus-core`; figures are ratios within one run.

use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};
use glam::{Vec2, Vec3A};
use rackfocus_core::geometry::{Geometry, PrimInfo, Ray, Sphere, Triangle};
use rackfocus_core::render::{render_region, Region};
use rackfocus_core::sampling::{PixelSampler, SamplerKind};
use rackfocus_scene::{load_scene, Overrides};
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn rays(
    n: usize,
    seed: u64,
    origin: impl Fn(Vec2) -> Vec3A,
    target: impl Fn(Vec2) -> Vec3A,
) -> Vec<Ray> {
    (0..n as u64)
        .map(|i| {
            let mut s = PixelSampler::new(SamplerKind::Independent, seed, 0, 0, 0, i);
            let o = origin(s.get_2d());
            let t = target(s.get_2d());
            Ray {
                o,
                d: (t - o).normalize(),
                time: 0.0,
            }
        })
        .collect()
}

fn primitives(c: &mut Criterion) {
    let sphere = Sphere {
        center: Vec3A::new(0.0, 0.0, 5.0),
        radius: 1.0,
    };
    let tri = Triangle {
        p: [
            Vec3A::new(-1.0, -1.0, 5.0),
            Vec3A::new(1.0, -1.0, 5.0),
            Vec3A::new(0.0, 1.0, 5.0),
        ],
    };
    let rs = rays(
        1024,
        1,
        |_| Vec3A::ZERO,
        |u| Vec3A::new(u.x * 3.0 - 1.5, u.y * 3.0 - 1.5, 5.0),
    );
    let mut g = c.benchmark_group("intersect");
    g.throughput(Throughput::Elements(rs.len() as u64));
    g.bench_function("ray_sphere", |b| {
        b.iter(|| {
            rs.iter()
                .filter(|r| sphere.intersect(r, f32::INFINITY).is_some())
                .count()
        })
    });
    let mut geom = Geometry::default();
    geom.triangles.push(tri);
    geom.tri_info.push(PrimInfo {
        material: 0,
        light: u32::MAX,
    });
    geom.build();
    g.bench_function("ray_triangle_watertight", |b| {
        b.iter(|| {
            rs.iter()
                .filter(|r| geom.intersect(r, f32::INFINITY).is_some())
                .count()
        })
    });
    g.finish();
}

fn bunny() -> Option<Geometry> {
    let p = repo().join("../shared/data/meshes/stanford-bunny.obj");
    let bytes = match std::fs::read(&p) {
        Ok(b) => b,
        Err(_) => {
            eprintln!("skipped bunny benchmarks: {} is absent", p.display());
            return None;
        }
    };
    let mesh = rackfocus_scene::mesh::load_mesh(&p, &bytes).ok()?;
    let mut g = Geometry::default();
    for t in &mesh.indices {
        g.triangles.push(Triangle {
            p: t.map(|i| (mesh.positions[i as usize] * 10.0).as_vec3a()),
        });
        g.tri_info.push(PrimInfo {
            material: 0,
            light: u32::MAX,
        });
    }
    Some(g)
}

fn bvh(c: &mut Criterion) {
    let Some(mut g) = bunny() else { return };
    let mut group = c.benchmark_group("bvh");
    group.sample_size(10);
    group.bench_function("bvh_build_bunny_69k", |b| {
        b.iter(|| {
            let mut g2 = g.clone();
            g2.build();
            black_box(g2.bvh.node_count())
        })
    });
    g.build();
    let b = g.bounds();
    let centre = (b.min + b.max) * 0.5;
    let ext = b.max - b.min;
    // Coherent: a pinhole camera's rays through a grid. Incoherent: random chords.
    let coherent = rays(
        16384,
        2,
        |_| centre + Vec3A::new(0.0, 0.0, -3.0 * ext.z.max(ext.x)),
        |u| centre + Vec3A::new((u.x - 0.5) * ext.x, (u.y - 0.5) * ext.y, 0.0),
    );
    let incoherent = rays(
        16384,
        3,
        |u| centre + (Vec3A::new(u.x, u.y, 0.5) - 0.5) * ext * 2.0,
        |u| centre + (Vec3A::new(u.y, 0.5, u.x) - 0.5) * ext * 2.0,
    );
    for (name, rs) in [
        ("trace_bunny_coherent", &coherent),
        ("trace_bunny_incoherent", &incoherent),
    ] {
        group.throughput(Throughput::Elements(rs.len() as u64));
        group.bench_function(name, |bch| {
            bch.iter(|| {
                rs.iter()
                    .filter(|r| g.intersect(r, f32::INFINITY).is_some())
                    .count()
            })
        });
    }
    // The same bunny through obvhs (PLOC build, compressed 8-wide BVH), with our watertight
    // triangle test in its intersection callback: the comparison the BVH choice rests on.
    let aabbs: Vec<obvhs::aabb::Aabb> = g
        .triangles
        .iter()
        .map(|t| {
            let b = t.bounds();
            obvhs::aabb::Aabb::new(
                glam034::Vec3A::from_array(b.min.to_array()),
                glam034::Vec3A::from_array(b.max.to_array()),
            )
        })
        .collect();
    group.bench_function("obvhs_cwbvh_build_bunny_69k", |bch| {
        bch.iter(|| {
            let bvh = obvhs::cwbvh::builder::build_cwbvh(
                &aabbs,
                obvhs::BvhBuildParams::medium_build(),
                &mut std::time::Duration::default(),
            );
            black_box(bvh.nodes.len())
        })
    });
    let cw = obvhs::cwbvh::builder::build_cwbvh(
        &aabbs,
        obvhs::BvhBuildParams::medium_build(),
        &mut std::time::Duration::default(),
    );
    for (name, rs) in [
        ("obvhs_trace_bunny_coherent", &coherent),
        ("obvhs_trace_bunny_incoherent", &incoherent),
    ] {
        group.throughput(Throughput::Elements(rs.len() as u64));
        group.bench_function(name, |bch| {
            bch.iter(|| {
                rs.iter()
                    .filter(|r| {
                        let ray = obvhs::ray::Ray::new_inf(
                            glam034::Vec3A::from_array(r.o.to_array()),
                            glam034::Vec3A::from_array(r.d.to_array()),
                        );
                        let sh = rackfocus_core::geometry::RayShear::new(r.d);
                        let mut hit = obvhs::ray::RayHit::none();
                        cw.ray_traverse(ray, &mut hit, |ray, id| {
                            let tri = &g.triangles[cw.primitive_indices[id] as usize];
                            tri.intersect(r, &sh, ray.tmax)
                                .map_or(f32::INFINITY, |h| h.0)
                        })
                    })
                    .count()
            })
        });
    }
    group.finish();
}

fn camera_and_render(c: &mut Criterion) {
    let scene = load_scene(
        &repo().join("scenes/spheres-dof.toml"),
        &Overrides::default(),
    )
    .expect("spheres-dof loads");
    let mut pinhole = scene.camera.clone();
    pinhole.aperture.radius = 0.0;
    let lens = scene.camera.clone();
    let n = 4096u64;
    let mut g = c.benchmark_group("camera");
    g.throughput(Throughput::Elements(n));
    for (name, cam) in [
        ("camera_rays_pinhole", &pinhole),
        ("camera_rays_thin_lens", &lens),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| {
                let mut acc = Vec3A::ZERO;
                for i in 0..n {
                    let mut s = PixelSampler::new(
                        SamplerKind::Sobol,
                        0,
                        1,
                        (i % 320) as u32,
                        (i / 320) as u32,
                        i,
                    );
                    let film = s.get_2d() * Vec2::new(320.0, 240.0);
                    let lens_u = s.get_2d();
                    let r = if cam.is_pinhole() {
                        cam.primary_ray(film)
                    } else {
                        cam.generate_ray(film, lens_u)
                    };
                    acc += r.d;
                }
                black_box(acc)
            })
        });
    }
    g.finish();
    let region = Region {
        x0: 144,
        y0: 104,
        width: 32,
        height: 32,
        s0: 0,
        s1: 16,
    };
    let mut g = c.benchmark_group("render");
    g.sample_size(10);
    g.throughput(Throughput::Elements(32 * 32 * 16));
    g.bench_function("spheres_dof_samples_single_thread", |b| {
        b.iter(|| black_box(render_region(&scene, 1, &region, None).1.samples))
    });
    let mut pin_scene = scene.clone();
    pin_scene.camera.aperture.radius = 0.0;
    g.bench_function("spheres_pinhole_samples_single_thread", |b| {
        b.iter(|| black_box(render_region(&pin_scene, 1, &region, None).1.samples))
    });
    g.finish();
}

criterion_group!(benches, primitives, bvh, camera_and_render);
criterion_main!(benches);
