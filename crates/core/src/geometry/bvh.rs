//! A binned-SAH bounding-volume hierarchy.
//!
//! Written here rather than taken from a crate so that traversal works directly on our
//! primitive references (spheres and watertight triangles in one tree) with no per-ray
//! allocation or dynamic dispatch. Build: 16 SAH bins per axis over centroid bounds,
//! leaves of at most 4 primitives unless splitting is not worth it; the benchmark
//! `bvh_build_bunny` measures it.

use super::triangle::RayShear;
use super::{Hit, PrimRef, Ray, Sphere, Triangle, SPHERE_BIT};
use crate::math::gamma;
use glam::Vec3A;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: Vec3A,
    pub max: Vec3A,
}

impl Aabb {
    pub const EMPTY: Aabb = Aabb {
        min: Vec3A::splat(f32::INFINITY),
        max: Vec3A::splat(f32::NEG_INFINITY),
    };
    #[inline]
    pub fn union(&self, o: &Aabb) -> Aabb {
        Aabb {
            min: self.min.min(o.min),
            max: self.max.max(o.max),
        }
    }
    #[inline]
    pub fn grow(&self, p: Vec3A) -> Aabb {
        Aabb {
            min: self.min.min(p),
            max: self.max.max(p),
        }
    }
    #[inline]
    pub fn centroid(&self) -> Vec3A {
        (self.min + self.max) * 0.5
    }
    #[inline]
    pub fn area(&self) -> f32 {
        let d = (self.max - self.min).max(Vec3A::ZERO);
        2.0 * (d.x * d.y + d.y * d.z + d.z * d.x)
    }
    pub fn is_empty(&self) -> bool {
        self.min.cmpgt(self.max).any()
    }
}

/// A node: an interior node's first child follows it; `offset` is the second child.
/// A leaf (`count > 0`) holds `refs[offset..offset + count]`.
#[derive(Clone, Copy, Debug)]
#[repr(C)]
struct Node {
    min: [f32; 3],
    offset: u32,
    max: [f32; 3],
    /// `count << 2 | axis`: the primitive count of a leaf (0 for an interior node) and the
    /// split axis of an interior node.
    count_axis: u32,
}

#[derive(Clone, Debug, Default)]
pub struct Bvh {
    nodes: Vec<Node>,
    refs: Vec<PrimRef>,
}

const BINS: usize = 16;
const MAX_LEAF: usize = 4;
const STACK: usize = 64;
/// Scenes with at most this many primitives get a single leaf.
const SMALL_SCENE: usize = 8;

struct BuildPrim {
    bounds: Aabb,
    centroid: Vec3A,
    r: PrimRef,
}

impl Bvh {
    pub fn build(bounds: &[Aabb], refs: Vec<PrimRef>) -> Bvh {
        let mut prims: Vec<BuildPrim> = bounds
            .iter()
            .zip(refs)
            // Primitives with non-finite bounds (a NaN vertex) can never be hit: drop them
            // rather than poison every node above them.
            .filter(|(b, _)| b.min.is_finite() && b.max.is_finite())
            .map(|(b, r)| BuildPrim {
                bounds: *b,
                centroid: b.centroid(),
                r,
            })
            .collect();
        let mut bvh = Bvh {
            nodes: Vec::with_capacity(2 * prims.len() / MAX_LEAF + 1),
            refs: Vec::with_capacity(prims.len()),
        };
        if !prims.is_empty() {
            bvh.build_node(&mut prims, 0);
        }
        bvh
    }

    pub fn bounds(&self) -> Aabb {
        match self.nodes.first() {
            Some(n) => Aabb {
                min: Vec3A::from_array(n.min),
                max: Vec3A::from_array(n.max),
            },
            None => Aabb::EMPTY,
        }
    }

    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    fn push_leaf(&mut self, prims: &[BuildPrim], b: Aabb) {
        let offset = self.refs.len() as u32;
        self.refs.extend(prims.iter().map(|p| p.r));
        self.nodes.push(Node {
            min: b.min.to_array(),
            offset,
            max: b.max.to_array(),
            count_axis: (prims.len() as u32) << 2,
        });
    }

    fn build_node(&mut self, prims: &mut [BuildPrim], depth: usize) {
        let b = prims.iter().fold(Aabb::EMPTY, |a, p| a.union(&p.bounds));
        let n = prims.len();
        // A handful of primitives is tested faster in one list than through a tree.
        if n <= 1 || depth >= STACK - 2 || (depth == 0 && n <= SMALL_SCENE) {
            self.push_leaf(prims, b);
            return;
        }
        let cb = prims.iter().fold(Aabb::EMPTY, |a, p| a.grow(p.centroid));
        let extent = cb.max - cb.min;
        let axis = if extent.x > extent.y && extent.x > extent.z {
            0
        } else if extent.y > extent.z {
            1
        } else {
            2
        };
        let lo = cb.min[axis];
        let ext = extent[axis];
        let mid = if ext <= 0.0 {
            // All centroids coincide: no split separates them.
            if n <= 64 {
                self.push_leaf(prims, b);
                return;
            }
            n / 2
        } else if depth > 40 {
            // A pathological distribution: median splits bound the depth.
            prims.select_nth_unstable_by(n / 2, |a, b| {
                a.centroid[axis].total_cmp(&b.centroid[axis])
            });
            n / 2
        } else {
            let scale = BINS as f32 / ext;
            let bin_of = |c: f32| (((c - lo) * scale) as usize).min(BINS - 1);
            let mut bin_b = [Aabb::EMPTY; BINS];
            let mut bin_n = [0usize; BINS];
            for p in prims.iter() {
                let i = bin_of(p.centroid[axis]);
                bin_b[i] = bin_b[i].union(&p.bounds);
                bin_n[i] += 1;
            }
            // Suffix areas and counts from the right, then sweep from the left.
            let mut right_area = [0.0f32; BINS];
            let mut right_n = [0usize; BINS];
            let mut acc = Aabb::EMPTY;
            let mut cnt = 0;
            for i in (1..BINS).rev() {
                acc = acc.union(&bin_b[i]);
                cnt += bin_n[i];
                right_area[i] = acc.area();
                right_n[i] = cnt;
            }
            let mut best = (f32::INFINITY, 0usize);
            let mut acc = Aabb::EMPTY;
            let mut cnt = 0;
            for i in 0..BINS - 1 {
                acc = acc.union(&bin_b[i]);
                cnt += bin_n[i];
                if cnt == 0 || right_n[i + 1] == 0 {
                    continue;
                }
                let cost = cnt as f32 * acc.area() + right_n[i + 1] as f32 * right_area[i + 1];
                if cost < best.0 {
                    best = (cost, i);
                }
            }
            // Leaf cost against split cost (traversal step 0.5, one intersection 1).
            let split_cost = 0.5 + best.0 / b.area().max(f32::MIN_POSITIVE);
            if n <= MAX_LEAF && (n as f32) <= split_cost {
                self.push_leaf(prims, b);
                return;
            }
            let split = best.1;
            partition(prims, |p| bin_of(p.centroid[axis]) <= split)
        };
        let me = self.nodes.len();
        self.nodes.push(Node {
            min: b.min.to_array(),
            offset: 0,
            max: b.max.to_array(),
            count_axis: axis as u32,
        });
        let (l, r) = prims.split_at_mut(mid);
        self.build_node(l, depth + 1);
        self.nodes[me].offset = self.nodes.len() as u32;
        self.build_node(r, depth + 1);
    }

    /// Entry distance of the ray into the node's box, or infinity on a miss. The far bound
    /// is widened by the rounding error of the test (pbrt-v4); plain comparisons rather than
    /// f32::max/min, whose NaN handling lengthens the hottest chain of a traversal.
    #[inline(always)]
    fn slab_t(n: &Node, o: Vec3A, inv_d: Vec3A, t_max: f32) -> f32 {
        let t0 = (Vec3A::from_array(n.min) - o) * inv_d;
        let t1 = (Vec3A::from_array(n.max) - o) * inv_d;
        let a = t0.min(t1).max_element();
        let t_near = if a > 0.0 { a } else { 0.0 };
        let b = t0.max(t1).min_element();
        let t_far = if b < t_max { b } else { t_max } * (1.0 + 2.0 * gamma(3));
        if t_near <= t_far {
            t_near
        } else {
            f32::INFINITY
        }
    }

    #[inline(always)]
    pub(super) fn prim_hit(
        r: PrimRef,
        ray: &Ray,
        sh: &RayShear,
        t_max: f32,
        spheres: &[Sphere],
        tris: &[Triangle],
    ) -> Option<(f32, f32, f32)> {
        if r & SPHERE_BIT != 0 {
            spheres[(r & !SPHERE_BIT) as usize]
                .intersect(ray, t_max)
                .map(|t| (t, 0.0, 0.0))
        } else {
            tris[r as usize].intersect(ray, sh, t_max)
        }
    }

    pub fn intersect(
        &self,
        ray: &Ray,
        t_max: f32,
        spheres: &[Sphere],
        tris: &[Triangle],
    ) -> Option<Hit> {
        let sh = RayShear::new_if(ray.d, !tris.is_empty());
        let mut best: Option<Hit> = None;
        self.closest(ray, t_max, |r, t_max| {
            let (t, b1, b2) = Self::prim_hit(r, ray, &sh, t_max, spheres, tris)?;
            best = Some(Hit {
                t,
                prim: r,
                b1,
                b2,
                inst: super::NO_INSTANCE,
            });
            Some(t)
        });
        best
    }

    pub fn occluded(&self, ray: &Ray, t_max: f32, spheres: &[Sphere], tris: &[Triangle]) -> bool {
        let sh = RayShear::new_if(ray.d, !tris.is_empty());
        self.any(ray, t_max, |r| {
            Self::prim_hit(r, ray, &sh, t_max, spheres, tris).is_some()
        })
    }

    /// Closest-hit traversal: `leaf(r, t_max)` tests primitive `r` against the ray up to
    /// `t_max` and returns the distance of a closer hit it found (and recorded).
    #[inline(always)]
    pub fn closest(
        &self,
        ray: &Ray,
        t_max: f32,
        mut leaf: impl FnMut(PrimRef, f32) -> Option<f32>,
    ) {
        if self.nodes.is_empty() {
            return;
        }
        let mut t_max = t_max;
        // A scene that is a single leaf (a handful of primitives): test them all, no box.
        if self.nodes.len() == 1 {
            let n = &self.nodes[0];
            let s = n.offset as usize;
            for &r in &self.refs[s..s + (n.count_axis >> 2) as usize] {
                if let Some(t) = leaf(r, t_max) {
                    t_max = t;
                }
            }
            return;
        }
        let inv_d = Vec3A::ONE / ray.d;
        if Self::slab_t(&self.nodes[0], ray.o, inv_d, t_max) == f32::INFINITY {
            return;
        }
        // Both children are tested at an interior node; only those hit are visited,
        // nearest first, and the far one waits on the stack with its entry distance so it
        // is skipped if a closer hit has been found meanwhile.
        let mut stack = Stack::new();
        // Entry distances of the stacked nodes; uninitialised like the stack itself.
        let mut stack_t = [std::mem::MaybeUninit::<f32>::uninit(); STACK];
        let mut sp = 0usize;
        let mut i = 0usize;
        loop {
            let n = &self.nodes[i];
            let count = (n.count_axis >> 2) as usize;
            if count > 0 {
                let s = n.offset as usize;
                for &r in &self.refs[s..s + count] {
                    if let Some(t) = leaf(r, t_max) {
                        t_max = t;
                    }
                }
            } else {
                let (l, r) = (i + 1, n.offset as usize);
                let tl = Self::slab_t(&self.nodes[l], ray.o, inv_d, t_max);
                let tr = Self::slab_t(&self.nodes[r], ray.o, inv_d, t_max);
                match (tl < f32::INFINITY, tr < f32::INFINITY) {
                    (true, true) => {
                        let (near, far, t_far) = if tl <= tr { (l, r, tr) } else { (r, l, tl) };
                        stack.push(sp, far as u32);
                        stack_t[sp].write(t_far);
                        sp += 1;
                        i = near;
                        continue;
                    }
                    (true, false) => {
                        i = l;
                        continue;
                    }
                    (false, true) => {
                        i = r;
                        continue;
                    }
                    (false, false) => {}
                }
            }
            // Pop the next node whose box starts before the closest hit so far.
            loop {
                if sp == 0 {
                    return;
                }
                sp -= 1;
                // SAFETY: entry sp was written when it was pushed (as for `stack`).
                if unsafe { stack_t[sp].assume_init() } <= t_max {
                    i = stack.get(sp) as usize;
                    break;
                }
            }
        }
    }

    /// Any-hit traversal up to `t_max`: whether `leaf(r)` is true for some primitive `r`
    /// whose box the ray meets.
    #[inline(always)]
    pub fn any(&self, ray: &Ray, t_max: f32, mut leaf: impl FnMut(PrimRef) -> bool) -> bool {
        if self.nodes.is_empty() {
            return false;
        }
        if self.nodes.len() == 1 {
            let n = &self.nodes[0];
            let s = n.offset as usize;
            return self.refs[s..s + (n.count_axis >> 2) as usize]
                .iter()
                .any(|&r| leaf(r));
        }
        let inv_d = Vec3A::ONE / ray.d;
        let neg = [inv_d.x < 0.0, inv_d.y < 0.0, inv_d.z < 0.0];
        let mut stack = Stack::new();
        let mut sp = 0usize;
        let mut i = 0usize;
        loop {
            let n = &self.nodes[i];
            if Self::slab_t(n, ray.o, inv_d, t_max) < f32::INFINITY {
                let count = (n.count_axis >> 2) as usize;
                if count > 0 {
                    let s = n.offset as usize;
                    for &r in &self.refs[s..s + count] {
                        if leaf(r) {
                            return true;
                        }
                    }
                } else {
                    let (first, second) = if neg[(n.count_axis & 3) as usize] {
                        (n.offset as usize, i + 1)
                    } else {
                        (i + 1, n.offset as usize)
                    };
                    stack.push(sp, second as u32);
                    sp += 1;
                    i = first;
                    continue;
                }
            }
            if sp == 0 {
                return false;
            }
            sp -= 1;
            i = stack.get(sp) as usize;
        }
    }
}

/// The traversal stack, left uninitialised: zeroing 256 bytes per ray cost more than
/// many slab tests in small scenes.
struct Stack([std::mem::MaybeUninit<u32>; STACK]);

impl Stack {
    #[inline(always)]
    fn new() -> Self {
        Stack([std::mem::MaybeUninit::uninit(); STACK])
    }
    #[inline(always)]
    fn push(&mut self, i: usize, v: u32) {
        self.0[i].write(v);
    }
    #[inline(always)]
    fn get(&self, i: usize) -> u32 {
        // SAFETY: traversal reads entry i only after pushing it (sp counts pushes), and
        // the tree depth is capped at STACK - 2 by the builder.
        unsafe { self.0[i].assume_init() }
    }
}

/// Stable-enough in-place partition; returns the number of elements for which `pred` holds.
fn partition<T>(v: &mut [T], pred: impl Fn(&T) -> bool) -> usize {
    let mut i = 0;
    for j in 0..v.len() {
        if pred(&v[j]) {
            v.swap(i, j);
            i += 1;
        }
    }
    i
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bvh_finds_the_same_hit_as_brute_force() {
        // A grid of small triangles and spheres; random rays compared with a linear scan.
        let mut tris = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                let o = Vec3A::new(i as f32, j as f32, 10.0 + (i * j % 5) as f32);
                tris.push(Triangle {
                    p: [o, o + Vec3A::X, o + Vec3A::Y],
                });
            }
        }
        let spheres: Vec<Sphere> = (0..30)
            .map(|i| Sphere {
                center: Vec3A::new((i * 7 % 20) as f32, (i * 3 % 20) as f32, 8.0),
                radius: 0.4,
            })
            .collect();
        let mut bounds: Vec<Aabb> = spheres.iter().map(|s| s.bounds()).collect();
        let mut refs: Vec<u32> = (0..spheres.len() as u32).map(|i| i | SPHERE_BIT).collect();
        bounds.extend(tris.iter().map(|t| t.bounds()));
        refs.extend(0..tris.len() as u32);
        let bvh = Bvh::build(&bounds, refs.clone());
        let mut rng = 1u64;
        for _ in 0..2000 {
            rng = crate::sampling::mix64(rng);
            let x = (rng % 2000) as f32 / 100.0;
            let y = ((rng >> 20) % 2000) as f32 / 100.0;
            let target = Vec3A::new(x, y, 12.0);
            let o = Vec3A::new(10.0, 10.0, -5.0);
            let ray = Ray {
                o,
                d: (target - o).normalize(),
            };
            let sh = RayShear::new(ray.d);
            let mut brute = f32::INFINITY;
            for &r in &refs {
                if let Some((t, _, _)) = Bvh::prim_hit(r, &ray, &sh, brute, &spheres, &tris) {
                    brute = t;
                }
            }
            let got = bvh
                .intersect(&ray, f32::INFINITY, &spheres, &tris)
                .map(|h| h.t);
            assert_eq!(got.unwrap_or(f32::INFINITY), brute);
            assert_eq!(
                bvh.occluded(&ray, f32::INFINITY, &spheres, &tris),
                brute.is_finite()
            );
        }
    }
}
