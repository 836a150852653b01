//! The four-wide BVH that rays traverse: the binary SAH tree collapsed so each node holds
//! up to four children's boxes side by side, one SSE2 register per plane (SSE2 is part of
//! baseline x86-64: no run-time CPU dispatch; glam falls back to scalar code elsewhere).
//! One visit tests four boxes at once; the children hit are visited nearest first and the
//! others wait on the stack with their entry distances, as in the binary traversal.
//!
//! The tree only orders and skips work: every box test is conservative (pbrt-v4's widened
//! far bound), so the closest hit is the binary tree's, and the leaves keep their
//! primitives in the same order.

use super::bvh::Node;
use crate::math::gamma;
use glam::{Vec3A, Vec4};

/// Up to four children: their boxes as planes of four lanes, and what each child is.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(16))]
pub(super) struct Node4 {
    /// The children's box bounds, one plane of four lanes each: `planes[axis]` the low
    /// bounds along that axis, `planes[3 + axis]` the high ones. An empty lane has low
    /// bounds +inf and high ones -inf, which no ray meets.
    planes: [Vec4; 6],
    /// An interior child: the index of its node; a leaf: its first reference.
    child: [u32; 4],
    /// A leaf's primitive count; 0 for an interior child or an empty lane. A leaf whose
    /// triangles are packed (see `set_quads`) has `QUAD_BIT` set, its count (2 to 4) in the
    /// low three bits and its `TriQuad`'s index above them.
    count: [u32; 4],
}

impl Node4 {
    const EMPTY: Node4 = Node4 {
        planes: [
            Vec4::INFINITY,
            Vec4::INFINITY,
            Vec4::INFINITY,
            Vec4::NEG_INFINITY,
            Vec4::NEG_INFINITY,
            Vec4::NEG_INFINITY,
        ],
        child: [0; 4],
        count: [0; 4],
    };

    /// Lane `lane`'s box.
    #[cfg(test)]
    fn lane_box(&self, lane: usize) -> (Vec3A, Vec3A) {
        let p = &self.planes;
        (
            Vec3A::new(p[0][lane], p[1][lane], p[2][lane]),
            Vec3A::new(p[3][lane], p[4][lane], p[5][lane]),
        )
    }
}

/// Stack entries: a visit pushes at most four and pops one, and no path has more interior
/// nodes than the binary tree's depth cap.
const STACK: usize = 4 * super::bvh::MAX_DEPTH;

/// Collapses the binary tree rooted at node 0 (interior; an interior node's first child
/// follows it and `offset` is its second) into four-wide nodes.
pub(super) fn collapse(bin: &[Node]) -> Vec<Node4> {
    let mut out = Vec::with_capacity(bin.len() / 3 + 1);
    collapse_node(bin, 0, &mut out);
    out.shrink_to_fit();
    out
}

fn area(n: &Node) -> f32 {
    let d = (Vec3A::from_array(n.max) - Vec3A::from_array(n.min)).max(Vec3A::ZERO);
    d.x * d.y + d.y * d.z + d.z * d.x
}

/// Writes the node for binary interior node `i` and its subtree; returns its index.
fn collapse_node(bin: &[Node], i: usize, out: &mut Vec<Node4>) -> u32 {
    // Open the largest interior child until there are four (or only leaves). The two
    // children take the opened one's place, in order, so the leaves keep the binary tree's
    // left-to-right order.
    let mut kids = [i + 1, bin[i].offset as usize, 0, 0];
    let mut len = 2;
    while len < 4 {
        let open = (0..len)
            .filter(|&slot| bin[kids[slot]].count == 0)
            .max_by(|&a, &b| area(&bin[kids[a]]).total_cmp(&area(&bin[kids[b]])));
        let Some(slot) = open else { break };
        let k = kids[slot];
        kids.copy_within(slot + 1..len, slot + 2);
        kids[slot] = k + 1;
        kids[slot + 1] = bin[k].offset as usize;
        len += 1;
    }
    let me = out.len();
    out.push(Node4::EMPTY);
    for (lane, &k) in kids[..len].iter().enumerate() {
        let n = &bin[k];
        let child = if n.count > 0 {
            n.offset
        } else {
            collapse_node(bin, k, out)
        };
        let node = &mut out[me];
        for axis in 0..3 {
            node.planes[axis][lane] = n.min[axis];
            node.planes[3 + axis][lane] = n.max[axis];
        }
        node.child[lane] = child;
        node.count[lane] = n.count;
    }
    me as u32
}

/// A ray as the four-lane box test wants it: origin and reciprocal direction splatted, and
/// which plane of each axis it meets first (`near[axis]`, an index into `Node4::planes`)
/// and last (`far[axis]`), chosen once per ray rather than at every node.
pub(super) struct Ray4 {
    o: [Vec4; 3],
    inv_d: [Vec4; 3],
    near: [usize; 3],
    far: [usize; 3],
}

impl Ray4 {
    #[inline(always)]
    pub fn new(o: Vec3A, d: Vec3A) -> Ray4 {
        let inv_d = Vec3A::ONE / d;
        let neg = [inv_d.x < 0.0, inv_d.y < 0.0, inv_d.z < 0.0];
        let plane = |axis: usize, high: bool| axis + 3 * high as usize;
        Ray4 {
            o: [Vec4::splat(o.x), Vec4::splat(o.y), Vec4::splat(o.z)],
            inv_d: [
                Vec4::splat(inv_d.x),
                Vec4::splat(inv_d.y),
                Vec4::splat(inv_d.z),
            ],
            near: [0, 1, 2].map(|a| plane(a, neg[a])),
            far: [0, 1, 2].map(|a| plane(a, !neg[a])),
        }
    }
}

/// Entry distances of the ray into the four boxes (clamped at 0) and the lanes it meets
/// before `t_max`. `cand.max(acc)` is SSE's maxps, which returns `acc` when `cand` is NaN
/// (a ray lying in a box's plane): such a plane then bounds nothing, so the test stays
/// conservative.
#[inline(always)]
fn slab4(n: &Node4, r: &Ray4, t_max: f32) -> (Vec4, u32) {
    let mut near = Vec4::ZERO;
    let mut far = Vec4::splat(t_max);
    for axis in 0..3 {
        debug_assert!(r.near[axis] < 6 && r.far[axis] < 6);
        // SAFETY: Ray4::new makes every plane index axis or 3 + axis, below 6.
        let (a, b) = unsafe {
            (
                *n.planes.get_unchecked(r.near[axis]),
                *n.planes.get_unchecked(r.far[axis]),
            )
        };
        near = ((a - r.o[axis]) * r.inv_d[axis]).max(near);
        far = ((b - r.o[axis]) * r.inv_d[axis]).min(far);
    }
    let far = far * (1.0 + 2.0 * gamma(3));
    (near, near.cmple(far).bitmask())
}

/// The node's lanes hit, nearest first: (entry distance, lane), and how many.
///
/// Sorted without a branch on the distances (which way a comparison goes is a coin toss for
/// the predictor): each lane's key is its distance's bits above its lane number, the four
/// keys go through a sorting network, and a lane not hit sorts last. An entry distance is
/// at least 0 and never NaN (see `slab4`), so its bits order as it does, and equal
/// distances keep the lanes' order.
#[inline(always)]
fn ordered(t: Vec4, mask: u32) -> ([(f32, u32); 4], usize) {
    let t = t.to_array();
    let mut k: [u64; 4] = std::array::from_fn(|lane| {
        if mask >> lane & 1 != 0 {
            // A NaN, a negative or a -0.0 would sort by its bits, not as a distance.
            debug_assert!(t[lane].to_bits() <= f32::INFINITY.to_bits(), "{}", t[lane]);
            u64::from(t[lane].to_bits()) << 2 | lane as u64
        } else {
            u64::MAX
        }
    });
    let mut swap = |a: usize, b: usize| {
        let (lo, hi) = (k[a].min(k[b]), k[a].max(k[b]));
        k[a] = lo;
        k[b] = hi;
    };
    swap(0, 1);
    swap(2, 3);
    swap(0, 2);
    swap(1, 3);
    swap(1, 2);
    let hits = k.map(|key| (f32::from_bits((key >> 2) as u32), (key & 3) as u32));
    (hits, mask.count_ones() as usize)
}

/// The two lanes of a mask with two bits set, nearest first, as `ordered` puts them, with
/// one comparison: the higher lane comes first only if its distance's bits are below the
/// lower one's, so a tie keeps the lanes' order. Two lanes met is the commonest case after
/// one, and the network's keys cost more than this.
#[inline(always)]
fn ordered_pair(t: &[f32; 4], mask: u32) -> [(f32, u32); 2] {
    debug_assert_eq!(mask.count_ones(), 2);
    let (a, b) = (mask.trailing_zeros(), 31 - mask.leading_zeros());
    let (ta, tb) = (t[a as usize], t[b as usize]);
    if tb.to_bits() < ta.to_bits() {
        [(tb, b), (ta, a)]
    } else {
        [(ta, a), (tb, b)]
    }
}

/// A lane waiting to be visited: its child and count (as in `Node4`) and entry distance.
#[derive(Clone, Copy)]
struct Pending {
    child: u32,
    count: u32,
    t: f32,
}

/// Marks a packed leaf's `count` word. A leaf's count is below 2^31 (the primitives are).
const QUAD_BIT: u32 = 1 << 31;
/// Quads a tree's count words can name.
pub(super) const MAX_QUADS: usize = 1 << 28;

/// A leaf lane's primitive count, from its `count` word.
#[inline(always)]
pub(super) fn leaf_len(count: u32) -> usize {
    // Without a branch: all ones for a packed leaf, whose count is its low three bits.
    let packed = 0u32.wrapping_sub(count >> 31);
    (count & (!packed | 7)) as usize
}

/// A leaf lane's `TriQuad` index, from its `count` word, if it has one.
#[inline(always)]
pub(super) fn leaf_quad(count: u32) -> Option<usize> {
    (count & QUAD_BIT != 0).then_some(((count & !QUAD_BIT) >> 3) as usize)
}

/// Gives each leaf lane of two to four primitives the quad `quad(first, len)` returns for
/// it, if any (below `MAX_QUADS`).
pub(super) fn set_quads(nodes: &mut [Node4], mut quad: impl FnMut(u32, usize) -> Option<u32>) {
    for n in nodes {
        for lane in 0..4 {
            let count = n.count[lane];
            if count & QUAD_BIT != 0 || !(2..=4).contains(&count) {
                continue;
            }
            if let Some(q) = quad(n.child[lane], count as usize) {
                assert!((q as usize) < MAX_QUADS, "quad index {q} out of range");
                n.count[lane] = QUAD_BIT | q << 3 | count;
            }
        }
    }
}

/// Closest-hit traversal from the root: `leaf(first, count, t_max)` tests a leaf (its
/// `child` and `count` words, as in `Node4`) up to `t_max` and returns the distance of a
/// closer hit it found (and recorded).
///
/// The lanes a node's test meets are visited nearest first, depth first: the nearest at
/// once, the others from the stack. A lane whose entry lies beyond the closest hit found
/// by the time it is due is skipped.
#[inline(always)]
pub(super) fn closest(
    nodes: &[Node4],
    ray: &Ray4,
    mut t_max: f32,
    mut leaf: impl FnMut(u32, u32, f32) -> Option<f32>,
) {
    // Uninitialised: a traversal reads only what it pushed.
    let mut stack = [std::mem::MaybeUninit::<Pending>::uninit(); STACK];
    let mut sp = 0usize;
    let mut node = 0usize;
    'visit: loop {
        let n = &nodes[node];
        let (t4, mask) = slab4(n, ray, t_max);
        // Read from memory by lane: indexing the register picks a shuffle by a jump table.
        let t = t4.to_array();
        let lane_of = |lane: u32, t: f32| Pending {
            child: n.child[lane as usize],
            count: n.count[lane as usize],
            t,
        };
        // The lane due next: the nearest one met, or (none met) the top of the stack. The
        // others met wait on the stack farthest first, so the nearer are popped sooner.
        let mut due = if mask & (mask.wrapping_sub(1)) == 0 {
            if mask == 0 {
                None
            } else {
                let lane = mask.trailing_zeros();
                Some(lane_of(lane, t[lane as usize]))
            }
        } else if mask.count_ones() == 2 {
            let [near, far] = ordered_pair(&t, mask);
            stack[sp].write(lane_of(far.1, far.0));
            sp += 1;
            Some(lane_of(near.1, near.0))
        } else {
            let (hits, count) = ordered(t4, mask);
            for &(th, lane) in hits[1..count].iter().rev() {
                stack[sp].write(lane_of(lane, th));
                sp += 1;
            }
            Some(lane_of(hits[0].1, hits[0].0))
        };
        // Leaves are tested as they come due, until an interior lane is.
        loop {
            let p = match due.take() {
                Some(p) => p,
                None if sp == 0 => return,
                None => {
                    sp -= 1;
                    // SAFETY: entry sp was written when it was pushed (sp counts pushes).
                    unsafe { stack[sp].assume_init() }
                }
            };
            if p.t > t_max {
                continue;
            }
            if p.count == 0 {
                node = p.child as usize;
                continue 'visit;
            }
            if let Some(t) = leaf(p.child, p.count, t_max) {
                t_max = t;
            }
        }
    }
}

/// Any-hit traversal up to `t_max`: whether `leaf(first, count)` is true for some leaf
/// (its `child` and `count` words) whose box the ray meets.
#[inline(always)]
pub(super) fn any(
    nodes: &[Node4],
    ray: &Ray4,
    t_max: f32,
    mut leaf: impl FnMut(u32, u32) -> bool,
) -> bool {
    let mut stack = [std::mem::MaybeUninit::<u32>::uninit(); STACK];
    let mut sp = 0usize;
    let mut node = 0usize;
    loop {
        let n = &nodes[node];
        let (_, mask) = slab4(n, ray, t_max);
        // Whether there is a hit does not depend on the order the lanes are visited in:
        // the leaves met are tested first, then the interior lanes met wait on the stack.
        let interior = n
            .count
            .iter()
            .enumerate()
            .fold(0u32, |m, (lane, &c)| m | u32::from(c == 0) << lane);
        let mut leaves = mask & !interior;
        while leaves != 0 {
            let lane = leaves.trailing_zeros() as usize;
            leaves &= leaves - 1;
            if leaf(n.child[lane], n.count[lane]) {
                return true;
            }
        }
        let mut inner = mask & interior;
        while inner != 0 {
            let lane = inner.trailing_zeros() as usize;
            inner &= inner - 1;
            stack[sp].write(n.child[lane]);
            sp += 1;
        }
        if sp == 0 {
            return false;
        }
        sp -= 1;
        // SAFETY: entry sp was written when it was pushed.
        node = unsafe { stack[sp].assume_init() } as usize;
    }
}

#[cfg(test)]
mod tests {
    use super::super::bvh::{Aabb, Bvh};
    use super::*;

    fn node(boxes: &[(Vec3A, Vec3A)]) -> Node4 {
        let mut n = Node4::EMPTY;
        for (lane, (lo, hi)) in boxes.iter().enumerate() {
            for axis in 0..3 {
                n.planes[axis][lane] = lo[axis];
                n.planes[3 + axis][lane] = hi[axis];
            }
        }
        n
    }

    #[test]
    fn four_boxes_are_tested_at_once_conservatively() {
        let unit = (Vec3A::ZERO, Vec3A::ONE);
        let behind = (Vec3A::new(-3.0, 0.0, 0.0), Vec3A::new(-2.0, 1.0, 1.0));
        let far = (Vec3A::new(5.0, 0.0, 0.0), Vec3A::new(6.0, 1.0, 1.0));
        let n = node(&[unit, behind, far]);
        // Along +x from x = -1 at the boxes' mid height: the unit box from t = 1, the far
        // one from t = 6, nothing behind, and the empty fourth lane never.
        let r = Ray4::new(Vec3A::new(-1.0, 0.5, 0.5), Vec3A::X);
        let (t, mask) = slab4(&n, &r, f32::INFINITY);
        assert_eq!(mask, 0b101);
        assert_eq!((t.x, t.z), (1.0, 6.0));
        // t_max cuts the far box off.
        assert_eq!(slab4(&n, &r, 3.0).1, 0b001);
        // From inside the unit box the entry distance is 0.
        let inside = Ray4::new(Vec3A::splat(0.5), -Vec3A::Y);
        assert_eq!(
            slab4(&n, &inside, f32::INFINITY),
            (slab4(&n, &inside, 9.0).0, 0b001)
        );
        assert_eq!(slab4(&n, &inside, f32::INFINITY).0.x, 0.0);
        // A ray lying in the unit box's z = 0 face, parallel to it: 0 * inf is NaN there,
        // and the plane then bounds nothing, so the box is still met.
        let in_plane = Ray4::new(Vec3A::new(-1.0, 0.5, 0.0), Vec3A::X);
        assert_eq!(slab4(&n, &in_plane, f32::INFINITY).1 & 1, 1);
        // Directions with negative and zero components pick the other planes.
        let back = Ray4::new(Vec3A::new(7.0, 0.5, 0.5), -Vec3A::X);
        let (t, mask) = slab4(&n, &back, f32::INFINITY);
        assert_eq!(mask, 0b111);
        assert_eq!((t.x, t.y, t.z), (6.0, 9.0, 1.0));
    }

    #[test]
    fn lanes_hit_come_nearest_first_and_ties_keep_their_order() {
        let (hits, n) = ordered(Vec4::new(3.0, 1.0, 9.0, 1.0), 0b1011);
        assert_eq!(n, 3);
        assert_eq!(&hits[..3], &[(1.0, 1), (1.0, 3), (3.0, 0)]);
        assert_eq!(ordered(Vec4::ZERO, 0).1, 0);
    }

    /// The sorting network gives what sorting the lanes hit by distance, stably, gives: for
    /// every mask, over distances with ties, zeros, subnormals, infinity and random values.
    /// 3000 sets of four entry distances from `seed`: every other set drawn from ties,
    /// zeros, a subnormal, f32::MAX and infinity, the others random in [0.5, 1).
    fn distance_sets(seed: u64) -> impl Iterator<Item = [f32; 4]> {
        let special = [
            0.0,
            f32::from_bits(1),
            1.0,
            1.0,
            2.5,
            f32::MAX,
            f32::INFINITY,
        ];
        let mut rng = seed;
        (0..3000).map(move |round| {
            std::array::from_fn(|_| {
                rng = crate::sampling::mix64(rng);
                if round % 2 == 0 {
                    special[(rng % special.len() as u64) as usize]
                } else {
                    f32::from_bits((rng >> 40) as u32 | 0x3f00_0000)
                }
            })
        })
    }

    #[test]
    fn the_network_sorts_as_a_stable_sort_of_the_lanes_hit() {
        for t in distance_sets(11) {
            for mask in 0..16u32 {
                let mut want: Vec<(f32, u32)> = (0..4)
                    .filter(|&l| mask >> l & 1 != 0)
                    .map(|l| (t[l as usize], l))
                    .collect();
                want.sort_by(|a, b| a.0.total_cmp(&b.0));
                let (hits, n) = ordered(Vec4::from_array(t), mask);
                assert_eq!(n, want.len());
                let got: Vec<(u32, u32)> = hits[..n].iter().map(|h| (h.0.to_bits(), h.1)).collect();
                let want: Vec<(u32, u32)> = want.iter().map(|h| (h.0.to_bits(), h.1)).collect();
                assert_eq!(got, want, "distances {t:?}, mask {mask:#06b}");
            }
        }
    }

    /// For every mask of two lanes, the pair comes out as the network orders it.
    #[test]
    fn a_pair_of_lanes_comes_out_as_the_network_orders_it() {
        for t in distance_sets(5) {
            for mask in (0..16u32).filter(|m| m.count_ones() == 2) {
                let (hits, n) = ordered(Vec4::from_array(t), mask);
                assert_eq!(n, 2);
                let bits =
                    |h: &[(f32, u32)]| h.iter().map(|h| (h.0.to_bits(), h.1)).collect::<Vec<_>>();
                assert_eq!(
                    bits(&ordered_pair(&t, mask)),
                    bits(&hits[..2]),
                    "distances {t:?}, mask {mask:#06b}"
                );
            }
        }
    }

    /// Every primitive of a collapsed tree is in exactly one leaf lane, every node but the
    /// root is one lane's child, and every lane's box holds what is under it.
    #[test]
    fn the_collapse_keeps_every_primitive_once_under_boxes_that_hold_it() {
        let mut bounds = Vec::new();
        let mut rng = 7u64;
        for _ in 0..5000 {
            rng = crate::sampling::mix64(rng);
            let c = Vec3A::new(
                (rng % 1000) as f32,
                ((rng >> 20) % 1000) as f32,
                ((rng >> 40) % 1000) as f32,
            );
            bounds.push(Aabb {
                min: c,
                max: c + Vec3A::splat(1.0 + (rng >> 60) as f32),
            });
        }
        let bvh = Bvh::build(&bounds, (0..bounds.len() as u32).collect());
        let (nodes, refs) = bvh.wide_parts();
        assert!(nodes.len() > 1 && nodes.len() < bvh.node_count() / 2);
        let mut seen = vec![0u32; bounds.len()];
        let mut parents = vec![0u32; nodes.len()];
        for n in nodes {
            for lane in 0..4 {
                let (lo, hi) = n.lane_box(lane);
                if lo.x > hi.x {
                    assert_eq!(n.count[lane], 0, "an empty lane is no leaf");
                    continue;
                }
                if n.count[lane] == 0 {
                    parents[n.child[lane] as usize] += 1;
                    continue;
                }
                let s = n.child[lane] as usize;
                for &r in &refs[s..s + leaf_len(n.count[lane])] {
                    seen[r as usize] += 1;
                    let b = bounds[r as usize];
                    assert!(b.min.cmpge(lo).all() && b.max.cmple(hi).all());
                }
            }
        }
        assert!(seen.iter().all(|&k| k == 1));
        assert_eq!(parents[0], 0);
        assert!(parents[1..].iter().all(|&k| k == 1));
    }
}
