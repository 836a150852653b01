//! A binned-SAH bounding-volume hierarchy.
//!
//! Written here rather than taken from a crate so that traversal works directly on our
//! primitive references (spheres and watertight triangles in one tree) with no per-ray
//! allocation or dynamic dispatch. Build: 16 SAH bins per axis over centroid bounds,
//! leaves of at most 4 primitives unless splitting is not worth it; then collapsed into the
//! four-wide tree rays traverse (`wide.rs`). The benchmark `bvh_build_bunny` measures both.

use super::triangle::RayShear;
use super::triangle4::{QuadHit, TriQuad};
use super::wide::{self, Node4, Ray4};
use super::{Hit, PrimRef, Ray, Sphere, Triangle, SPHERE_BIT};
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
pub(super) struct Node {
    pub(super) min: [f32; 3],
    pub(super) offset: u32,
    pub(super) max: [f32; 3],
    /// The primitive count of a leaf; 0 for an interior node.
    pub(super) count: u32,
}

/// Built as a binary tree, traversed as a four-wide one (`wide`): once collapsed, only the
/// binary root is kept (for the bounds, and as the single leaf of a small scene).
#[derive(Clone, Debug, Default)]
pub struct Bvh {
    nodes: Vec<Node>,
    wide: Vec<Node4>,
    refs: Vec<PrimRef>,
    binary_nodes: usize,
    /// Whether leaves of triangles are to be packed (see `build_packed`): the builder then
    /// weighs them at a quad test's cost.
    quad_leaves: bool,
    /// The triangles of leaves of two to four triangles, four to a SIMD group (see
    /// `pack_triangles`); the leaves' lanes in `wide` name them.
    quads: Vec<TriQuad>,
}

const BINS: usize = 16;
const MAX_LEAF: usize = 4;
/// The deepest a leaf may be (the four-wide traversal's stack is sized by it).
pub(super) const MAX_DEPTH: usize = 62;
/// Scenes with at most this many primitives get a single leaf.
const SMALL_SCENE: usize = 8;

struct BuildPrim {
    bounds: Aabb,
    centroid: Vec3A,
    r: PrimRef,
}

impl Bvh {
    pub fn build(bounds: &[Aabb], refs: Vec<PrimRef>) -> Bvh {
        Self::build_weighted(bounds, refs, false)
    }

    /// [`Bvh::build`] over spheres (`SPHERE_BIT` references) and triangles (the others,
    /// indices into `tris`), whose leaves of two to four triangles are then tested four at
    /// a time (`TriQuad`). The builder weighs such a leaf at two triangle tests, so it keeps
    /// more of them whole: on bunny-dof that gave leaves of mostly three and four triangles
    /// where it had mostly one and two (0.96x the CPU time; 0.97x on cornell-dof).
    pub fn build_packed(bounds: &[Aabb], refs: Vec<PrimRef>, tris: &[Triangle]) -> Bvh {
        let mut bvh = Self::build_weighted(bounds, refs, true);
        bvh.pack_triangles(tris);
        bvh
    }

    fn build_weighted(bounds: &[Aabb], refs: Vec<PrimRef>, quad_leaves: bool) -> Bvh {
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
            wide: Vec::new(),
            refs: Vec::with_capacity(prims.len()),
            binary_nodes: 0,
            quad_leaves,
            quads: Vec::new(),
        };
        if !prims.is_empty() {
            bvh.build_node(&mut prims, 0);
        }
        bvh.binary_nodes = bvh.nodes.len();
        if bvh.nodes.len() > 1 {
            bvh.wide = wide::collapse(&bvh.nodes);
            bvh.nodes.truncate(1);
            bvh.nodes.shrink_to_fit();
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

    /// Nodes of the binary tree the builder made (before the four-wide collapse).
    pub fn node_count(&self) -> usize {
        self.binary_nodes
    }

    fn push_leaf(&mut self, prims: &[BuildPrim], b: Aabb) {
        let offset = self.refs.len() as u32;
        self.refs.extend(prims.iter().map(|p| p.r));
        self.nodes.push(Node {
            min: b.min.to_array(),
            offset,
            max: b.max.to_array(),
            count: prims.len() as u32,
        });
    }

    /// A leaf's cost in triangle tests, as the surface-area heuristic weighs it.
    fn leaf_cost(&self, prims: &[BuildPrim]) -> f32 {
        let n = prims.len() as f32;
        if self.quad_leaves && prims.len() >= 2 && prims.iter().all(|p| p.r & SPHERE_BIT == 0) {
            // Packed, two to four triangles are one four-lane test, measured to cost about
            // two triangles' tests (see `build_packed`).
            n.min(2.0)
        } else {
            n
        }
    }

    fn build_node(&mut self, prims: &mut [BuildPrim], depth: usize) {
        let b = prims.iter().fold(Aabb::EMPTY, |a, p| a.union(&p.bounds));
        let n = prims.len();
        // A handful of primitives is tested faster in one list than through a tree.
        if n <= 1 || depth >= MAX_DEPTH || (depth == 0 && n <= SMALL_SCENE) {
            self.push_leaf(prims, b);
            return;
        }
        let cb = prims.iter().fold(Aabb::EMPTY, |a, p| a.grow(p.centroid));
        let extent = cb.max - cb.min;
        let mid = if extent.max_element() <= 0.0 {
            // All centroids coincide: no split separates them.
            if n <= 64 {
                self.push_leaf(prims, b);
                return;
            }
            n / 2
        } else if depth > 40 {
            // A pathological distribution: median splits along the widest axis bound the
            // depth.
            let axis = extent.max_position();
            prims.select_nth_unstable_by(n / 2, |a, b| {
                a.centroid[axis].total_cmp(&b.centroid[axis])
            });
            n / 2
        } else {
            let split = best_split(prims, &cb);
            // Leaf cost against split cost (traversal step 0.5, one intersection 1).
            let split_cost = 0.5 + split.cost / b.area().max(f32::MIN_POSITIVE);
            if n <= MAX_LEAF && self.leaf_cost(prims) <= split_cost {
                self.push_leaf(prims, b);
                return;
            }
            partition(prims, |p| split.left(p.centroid))
        };
        let me = self.nodes.len();
        self.nodes.push(Node {
            min: b.min.to_array(),
            offset: 0,
            max: b.max.to_array(),
            count: 0,
        });
        let (l, r) = prims.split_at_mut(mid);
        self.build_node(l, depth + 1);
        self.nodes[me].offset = self.nodes.len() as u32;
        self.build_node(r, depth + 1);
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

    /// Packs the triangles of every leaf of two to four triangles (and no sphere) into a
    /// `TriQuad`, which tests them four at a time: the same hits as testing them in turn.
    /// `tris` are the triangles this tree's references name.
    fn pack_triangles(&mut self, tris: &[Triangle]) {
        let (refs, quads) = (&self.refs, &mut self.quads);
        quads.clear();
        wide::set_quads(&mut self.wide, |first, len| {
            let leaf = &refs[first as usize..first as usize + len];
            if leaf.iter().any(|&r| r & SPHERE_BIT != 0) || quads.len() >= wide::MAX_QUADS {
                return None;
            }
            let mut t = [&tris[leaf[0] as usize]; 4];
            for (slot, &r) in t.iter_mut().zip(leaf) {
                *slot = &tris[r as usize];
            }
            quads.push(TriQuad::new(&t[..len]));
            Some(quads.len() as u32 - 1)
        });
        self.quads.shrink_to_fit();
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
        let mut keep = |prim: PrimRef, (t, b1, b2): (f32, f32, f32)| {
            best = Some(Hit {
                t,
                prim,
                b1,
                b2,
                inst: super::NO_INSTANCE,
            });
            Some(t)
        };
        self.closest_leaves(ray, t_max, |leaf, quad, t_max| {
            if let Some(q) = quad {
                match q.intersect(ray, &sh, t_max, leaf.len()) {
                    QuadHit::Miss => return None,
                    QuadHit::Hit(t, b1, b2, lane) => return keep(leaf[lane as usize], (t, b1, b2)),
                    QuadHit::Scalar => {}
                }
            }
            in_turn(leaf, t_max, |r, t_max| {
                keep(r, Self::prim_hit(r, ray, &sh, t_max, spheres, tris)?)
            })
        });
        best
    }

    pub fn occluded(&self, ray: &Ray, t_max: f32, spheres: &[Sphere], tris: &[Triangle]) -> bool {
        let sh = RayShear::new_if(ray.d, !tris.is_empty());
        self.any_leaves(ray, t_max, |leaf, quad| {
            if let Some(q) = quad {
                match q.intersect(ray, &sh, t_max, leaf.len()) {
                    QuadHit::Miss => return false,
                    QuadHit::Hit(..) => return true,
                    QuadHit::Scalar => {}
                }
            }
            leaf.iter()
                .any(|&r| Self::prim_hit(r, ray, &sh, t_max, spheres, tris).is_some())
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
        self.closest_leaves(ray, t_max, |refs, _, t_max| in_turn(refs, t_max, &mut leaf));
    }

    /// Any-hit traversal up to `t_max`: whether `leaf(r)` is true for some primitive `r`
    /// whose box the ray meets.
    #[inline(always)]
    pub fn any(&self, ray: &Ray, t_max: f32, mut leaf: impl FnMut(PrimRef) -> bool) -> bool {
        self.any_leaves(ray, t_max, |refs, _| refs.iter().any(|&r| leaf(r)))
    }

    /// Closest-hit traversal a leaf at a time: `leaf(refs, quad, t_max)` tests a leaf's
    /// references (and its `TriQuad`, where it is packed) up to `t_max` and returns the
    /// distance of a closer hit it found (and recorded).
    #[inline(always)]
    fn closest_leaves(
        &self,
        ray: &Ray,
        t_max: f32,
        mut leaf: impl FnMut(&[PrimRef], Option<&TriQuad>, f32) -> Option<f32>,
    ) {
        if self.wide.is_empty() {
            // A scene that is a single leaf (a handful of primitives): no box.
            leaf(self.single_leaf(), None, t_max);
            return;
        }
        let ray4 = Ray4::new(ray.o, ray.d);
        wide::closest(&self.wide, &ray4, t_max, |first, count, t_max| {
            let (refs, quad) = self.leaf(first, count);
            leaf(refs, quad, t_max)
        });
    }

    /// Any-hit traversal a leaf at a time: whether `leaf(refs, quad)` is true for some leaf
    /// whose box the ray meets.
    #[inline(always)]
    fn any_leaves(
        &self,
        ray: &Ray,
        t_max: f32,
        mut leaf: impl FnMut(&[PrimRef], Option<&TriQuad>) -> bool,
    ) -> bool {
        if self.wide.is_empty() {
            return leaf(self.single_leaf(), None);
        }
        let ray4 = Ray4::new(ray.o, ray.d);
        wide::any(&self.wide, &ray4, t_max, |first, count| {
            let (refs, quad) = self.leaf(first, count);
            leaf(refs, quad)
        })
    }

    /// A leaf lane's references and quad, from its `child` and `count` words.
    #[inline(always)]
    fn leaf(&self, first: u32, count: u32) -> (&[PrimRef], Option<&TriQuad>) {
        let s = first as usize;
        let quad = wide::leaf_quad(count).map(|q| &self.quads[q]);
        (&self.refs[s..s + wide::leaf_len(count)], quad)
    }

    #[cfg(test)]
    pub(super) fn wide_parts(&self) -> (&[Node4], &[PrimRef]) {
        (&self.wide, &self.refs)
    }

    /// The primitives of a tree that is one leaf (none for an empty tree).
    #[inline(always)]
    fn single_leaf(&self) -> &[PrimRef] {
        match self.nodes.first() {
            Some(n) => {
                let s = n.offset as usize;
                &self.refs[s..s + n.count as usize]
            }
            None => &[],
        }
    }
}

/// Tests `refs` in turn, each up to the nearest hit found before it: the distance of the
/// last (nearest) hit `test` found, if any.
#[inline(always)]
fn in_turn(
    refs: &[PrimRef],
    mut t_max: f32,
    mut test: impl FnMut(PrimRef, f32) -> Option<f32>,
) -> Option<f32> {
    let mut found = None;
    for &r in refs {
        if let Some(t) = test(r, t_max) {
            (t_max, found) = (t, Some(t));
        }
    }
    found
}

/// A split of a node's primitives by centroid: those in bins `..=bin` along `axis` go left.
#[derive(Clone, Copy)]
struct Split {
    cost: f32,
    axis: usize,
    bin: usize,
    lo: f32,
    scale: f32,
}

impl Split {
    #[inline]
    fn bin_of(&self, c: f32) -> usize {
        // max before min: a NaN (an infinite scale times 0) goes to bin 0, as `as` sends it.
        let k = ((c - self.lo) * self.scale).max(0.0).min((BINS - 1) as f32);
        // SAFETY: k is a finite value in [0, BINS - 1] (f32::max returns its other operand
        // for a NaN), which u32 holds.
        unsafe { k.to_int_unchecked::<u32>() as usize }
    }

    #[inline]
    fn left(&self, centroid: Vec3A) -> bool {
        self.bin_of(centroid[self.axis]) <= self.bin
    }
}

/// The binned surface-area heuristic's best split of `prims` (whose centroids `cb` bounds,
/// with some extent) over every axis along which the centroids spread: the cost is the two
/// sides' primitive counts times their box areas. Ties keep the lower axis and bin.
fn best_split(prims: &[BuildPrim], cb: &Aabb) -> Split {
    let extent = cb.max - cb.min;
    let axes: [Split; 3] = std::array::from_fn(|axis| Split {
        cost: f32::INFINITY,
        axis,
        bin: 0,
        lo: cb.min[axis],
        // An axis without extent has every centroid in bin 0, and so no split.
        scale: if extent[axis] > 0.0 {
            BINS as f32 / extent[axis]
        } else {
            0.0
        },
    });
    // One pass over the primitives bins them along the three axes.
    let mut bin_b = [[Aabb::EMPTY; BINS]; 3];
    let mut bin_n = [[0usize; BINS]; 3];
    for p in prims {
        for (axis, at) in axes.iter().enumerate() {
            let i = at.bin_of(p.centroid[axis]);
            bin_b[axis][i] = bin_b[axis][i].union(&p.bounds);
            bin_n[axis][i] += 1;
        }
    }
    let mut best = axes[extent.max_position()];
    for (mut at, (bin_b, bin_n)) in axes.into_iter().zip(bin_b.iter().zip(&bin_n)) {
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
        let mut acc = Aabb::EMPTY;
        let mut cnt = 0;
        for i in 0..BINS - 1 {
            acc = acc.union(&bin_b[i]);
            cnt += bin_n[i];
            if cnt == 0 || right_n[i + 1] == 0 {
                continue;
            }
            let cost = cnt as f32 * acc.area() + right_n[i + 1] as f32 * right_area[i + 1];
            if cost < at.cost {
                (at.cost, at.bin) = (cost, i);
            }
        }
        if at.cost < best.cost {
            best = at;
        }
    }
    best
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

    /// Two rows of rods, long along x and 10 apart along y: the split between the rows
    /// (along y, the narrower spread of centroids) leaves two slim boxes, where any split
    /// along x, the widest, leaves two that each span both rows. The split is searched on
    /// every axis, so it is the one along y, between the rows.
    #[test]
    fn the_split_is_searched_along_every_axis() {
        let mut prims = Vec::new();
        for row in 0..2 {
            for k in 0..100 {
                let min = Vec3A::new(k as f32, 10.0 * row as f32, 0.0);
                let bounds = Aabb {
                    min,
                    max: min + Vec3A::new(8.0, 0.5, 0.5),
                };
                prims.push(BuildPrim {
                    bounds,
                    centroid: bounds.centroid(),
                    r: prims.len() as u32,
                });
            }
        }
        let cb = prims.iter().fold(Aabb::EMPTY, |a, p| a.grow(p.centroid));
        assert!(cb.max.x - cb.min.x > cb.max.y - cb.min.y);
        let split = best_split(&prims, &cb);
        assert_eq!(split.axis, 1);
        let left: Vec<bool> = prims.iter().map(|p| split.left(p.centroid)).collect();
        assert!(left[..100].iter().all(|&l| l) && !left[100..].iter().any(|&l| l));
        // A box's area counts once per primitive in it: two slim boxes of 100 each.
        let slim = prims[..100]
            .iter()
            .fold(Aabb::EMPTY, |a, p| a.union(&p.bounds));
        assert_eq!(split.cost, 2.0 * 100.0 * slim.area());
    }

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
        // Twelve triangles about one centre, each tilted its own way: their boxes' centres
        // coincide, so they make one leaf of more than four (not packed), and which is
        // nearest depends on where the ray crosses them.
        let c = Vec3A::new(9.5, 9.5, 6.0);
        for k in 0..12 {
            let z = (0.1 + k as f32 * 0.15) * if k % 2 == 0 { 1.0 } else { -1.0 };
            tris.push(Triangle {
                p: [
                    c + Vec3A::new(-1.0, -1.0, z),
                    c + Vec3A::new(1.0, -1.0, -z),
                    c + Vec3A::new(0.0, 1.0, 0.0),
                ],
            });
        }
        bounds.extend(tris[400..].iter().map(|t| t.bounds()));
        refs.extend(400..tris.len() as u32);
        let plain = Bvh::build(&bounds, refs.clone());
        let packed = Bvh::build_packed(&bounds, refs.clone(), &tris);
        assert!(plain.quads.is_empty() && packed.quads.len() > 20);
        let mut rng = 1u64;
        for bvh in [plain, packed] {
            let mut fan_hits = 0;
            for _ in 0..2000 {
                rng = crate::sampling::mix64(rng);
                let x = (rng % 2000) as f32 / 100.0;
                let y = ((rng >> 20) % 2000) as f32 / 100.0;
                let target = Vec3A::new(x, y, 12.0);
                let o = Vec3A::new(10.0, 10.0, -5.0);
                let ray = Ray {
                    o,
                    d: (target - o).normalize(),
                    time: 0.0,
                };
                let sh = RayShear::new(ray.d);
                let mut brute = f32::INFINITY;
                for &r in &refs {
                    if let Some((t, _, _)) = Bvh::prim_hit(r, &ray, &sh, brute, &spheres, &tris) {
                        brute = t;
                    }
                }
                let hit = bvh.intersect(&ray, f32::INFINITY, &spheres, &tris);
                fan_hits += hit.is_some_and(|h| h.prim >= 400) as u32;
                assert_eq!(hit.map_or(f32::INFINITY, |h| h.t), brute);
                assert_eq!(
                    bvh.occluded(&ray, f32::INFINITY, &spheres, &tris),
                    brute.is_finite()
                );
                // Cut short just before and just after the nearest hit.
                if brute.is_finite() {
                    for (cut, hit) in [(brute, false), (brute.next_up(), true)] {
                        assert_eq!(bvh.occluded(&ray, cut, &spheres, &tris), hit);
                    }
                }
            }
            assert!(fan_hits > 10, "{fan_hits} rays hit the leaf of twelve");
        }
    }
}
