//! Loop subdivision (Loop 1987) as pbrt-v4's `loopsubdiv` shape does it: each level splits
//! every triangle in four, moving old vertices by the one-ring weights (beta = 3/16 at
//! valence 3, 3/(8n) otherwise; 1/8 along a boundary) and placing edge points at 3/8 of each
//! end and 1/8 of each opposite vertex (the midpoint on a boundary); after the last level
//! every vertex goes to its limit position (gamma = 1/(n + 3/(8 beta)); 1/5 along a
//! boundary), and the shading normals are the cross product of the limit surface's two
//! tangents there.
//!
//! The topology is kept by directed edges: each triangle's edge (a, b) names the face that
//! holds it, so the face across it is the one holding (b, a). A mesh where an edge is used
//! twice in one direction (inconsistent winding, or more than two faces at an edge) is
//! refused: pbrt-v4 assumes a consistently oriented manifold too.

use glam::DVec3;
use std::collections::HashMap;

/// A subdivided mesh: limit positions, their shading normals, triangles.
pub struct Subdivided {
    pub positions: Vec<DVec3>,
    pub normals: Vec<DVec3>,
    pub indices: Vec<[u32; 3]>,
}

/// Directed edge to (face, corner of its first vertex).
struct Topology {
    edges: HashMap<(u32, u32), (usize, usize)>,
    /// A face holding each vertex, and its corner there.
    start: Vec<Option<(usize, usize)>>,
}

/// A vertex's neighbours in order around it, and whether it lies on a boundary.
struct Ring {
    verts: Vec<u32>,
    boundary: bool,
}

fn beta(valence: usize) -> f64 {
    if valence == 3 {
        3.0 / 16.0
    } else {
        3.0 / (8.0 * valence as f64)
    }
}

impl Topology {
    fn new(tris: &[[u32; 3]], n_verts: usize) -> Result<Topology, String> {
        let mut edges = HashMap::with_capacity(tris.len() * 3);
        let mut start = vec![None; n_verts];
        for (f, t) in tris.iter().enumerate() {
            for i in 0..3 {
                let (a, b) = (t[i], t[(i + 1) % 3]);
                if a == b {
                    return Err(format!("triangle {f} repeats vertex {a}"));
                }
                if edges.insert((a, b), (f, i)).is_some() {
                    return Err(format!(
                        "the edge from vertex {a} to {b} is used twice in one direction \
                         (triangle {f}): the mesh is not a consistently wound manifold"
                    ));
                }
                start[a as usize].get_or_insert((f, i));
            }
        }
        Ok(Topology { edges, start })
    }

    /// The face across the edge from `a` to `b` (the one holding `b` to `a`).
    fn across(&self, a: u32, b: u32) -> Option<(usize, usize)> {
        self.edges.get(&(b, a)).copied()
    }

    /// The one ring of `v` in pbrt-v4's order: for an interior vertex, each face's vertex
    /// after `v`, moving to the face across that edge; on a boundary, from one end of the
    /// fan to the other.
    fn ring(&self, tris: &[[u32; 3]], v: u32) -> Ring {
        let Some((f0, _)) = self.start[v as usize] else {
            return Ring {
                verts: Vec::new(),
                boundary: true,
            };
        };
        let corner = |f: usize| tris[f].iter().position(|&x| x == v).unwrap_or(0);
        let next = |f: usize| tris[f][(corner(f) + 1) % 3];
        let prev = |f: usize| tris[f][(corner(f) + 2) % 3];
        let mut verts = Vec::new();
        let mut f = f0;
        loop {
            verts.push(next(f));
            match self.across(v, next(f)) {
                Some((g, _)) if g == f0 => {
                    return Ring {
                        verts,
                        boundary: false,
                    }
                }
                Some((g, _)) if verts.len() <= tris.len() => f = g,
                _ => break,
            }
        }
        // A boundary: go to the end of the fan where the edge after v has no neighbour,
        // then list the other way round.
        let mut f = f0;
        let mut steps = 0;
        while let Some((g, _)) = self.across(v, next(f)) {
            f = g;
            steps += 1;
            if steps > tris.len() {
                break;
            }
        }
        let mut verts = vec![next(f)];
        loop {
            verts.push(prev(f));
            match self.across(prev(f), v) {
                Some((g, _)) if verts.len() <= tris.len() + 1 => f = g,
                _ => break,
            }
        }
        Ring {
            verts,
            boundary: true,
        }
    }
}

fn sum(pos: &[DVec3], ids: &[u32]) -> DVec3 {
    ids.iter().map(|&k| pos[k as usize]).sum()
}

/// One level: new positions of the old vertices, then one point per edge, four triangles a
/// triangle.
fn level(pos: &[DVec3], tris: &[[u32; 3]]) -> Result<(Vec<DVec3>, Vec<[u32; 3]>), String> {
    let topo = Topology::new(tris, pos.len())?;
    let mut out: Vec<DVec3> = (0..pos.len() as u32)
        .map(|v| {
            let ring = topo.ring(tris, v);
            let n = ring.verts.len();
            let p = pos[v as usize];
            if n == 0 {
                p
            } else if ring.boundary {
                let ends = pos[ring.verts[0] as usize] + pos[ring.verts[n - 1] as usize];
                p * (1.0 - 2.0 / 8.0) + ends * (1.0 / 8.0)
            } else {
                let b = beta(n);
                p * (1.0 - n as f64 * b) + sum(pos, &ring.verts) * b
            }
        })
        .collect();
    let mut edge_point: HashMap<(u32, u32), u32> = HashMap::with_capacity(tris.len() * 2);
    let mut new_tris = Vec::with_capacity(tris.len() * 4);
    for t in tris {
        let mut mid = [0u32; 3];
        for i in 0..3 {
            let (a, b) = (t[i], t[(i + 1) % 3]);
            let key = (a.min(b), a.max(b));
            mid[i] = *edge_point.entry(key).or_insert_with(|| {
                let (pa, pb) = (pos[a as usize], pos[b as usize]);
                let across = topo.across(a, b).map(|(g, j)| tris[g][(j + 2) % 3]);
                let p = match across {
                    None => (pa + pb) * 0.5,
                    Some(d) => {
                        let c = t[(i + 2) % 3];
                        (pa + pb) * (3.0 / 8.0) + (pos[c as usize] + pos[d as usize]) * (1.0 / 8.0)
                    }
                };
                out.push(p);
                (out.len() - 1) as u32
            });
        }
        let [a, b, c] = *t;
        let [ab, bc, ca] = mid;
        new_tris.extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
    }
    Ok((out, new_tris))
}

/// The shading normal at a limit position from its ring (pbrt-v4's tangents).
fn limit_normal(p: DVec3, pos: &[DVec3], ring: &Ring) -> DVec3 {
    use rackfocus_core::math::f64::{cos, sin};
    let r: Vec<DVec3> = ring.verts.iter().map(|&k| pos[k as usize]).collect();
    let n = r.len();
    if n < 2 {
        return DVec3::ZERO;
    }
    let (s, t) = if !ring.boundary {
        let mut s = DVec3::ZERO;
        let mut t = DVec3::ZERO;
        for (j, q) in r.iter().enumerate() {
            let a = 2.0 * std::f64::consts::PI * j as f64 / n as f64;
            s += *q * cos(a);
            t += *q * sin(a);
        }
        (s, t)
    } else {
        let s = r[n - 1] - r[0];
        let t = match n {
            2 => r[0] + r[1] - p * 2.0,
            3 => r[1] - p,
            4 => -r[0] + r[1] * 2.0 + r[2] * 2.0 - r[3] - p * 2.0,
            _ => {
                let theta = std::f64::consts::PI / (n - 1) as f64;
                let mut t = (r[0] + r[n - 1]) * sin(theta);
                for (k, q) in r.iter().enumerate().take(n - 1).skip(1) {
                    t += *q * ((2.0 * cos(theta) - 2.0) * sin(k as f64 * theta));
                }
                -t
            }
        };
        (s, t)
    };
    s.cross(t).normalize_or_zero()
}

/// Subdivides `levels` times and moves the vertices to the limit surface.
pub fn loop_subdivide(
    positions: Vec<DVec3>,
    indices: Vec<[u32; 3]>,
    levels: u32,
) -> Result<Subdivided, String> {
    let (mut pos, mut tris) = (positions, indices);
    for _ in 0..levels {
        (pos, tris) = level(&pos, &tris)?;
    }
    let topo = Topology::new(&tris, pos.len())?;
    let rings: Vec<Ring> = (0..pos.len() as u32).map(|v| topo.ring(&tris, v)).collect();
    let limit: Vec<DVec3> = pos
        .iter()
        .zip(&rings)
        .map(|(&p, ring)| {
            let n = ring.verts.len();
            if n == 0 {
                p
            } else if ring.boundary {
                let ends = pos[ring.verts[0] as usize] + pos[ring.verts[n - 1] as usize];
                p * (1.0 - 2.0 / 5.0) + ends * (1.0 / 5.0)
            } else {
                let g = 1.0 / (n as f64 + 3.0 / (8.0 * beta(n)));
                p * (1.0 - n as f64 * g) + sum(&pos, &ring.verts) * g
            }
        })
        .collect();
    let normals = limit
        .iter()
        .zip(&rings)
        .map(|(&p, ring)| limit_normal(p, &limit, ring))
        .collect();
    Ok(Subdivided {
        positions: limit,
        normals,
        indices: tris,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A regular octahedron, outward-wound.
    fn octahedron() -> (Vec<DVec3>, Vec<[u32; 3]>) {
        let p = vec![
            DVec3::X,
            -DVec3::X,
            DVec3::Y,
            -DVec3::Y,
            DVec3::Z,
            -DVec3::Z,
        ];
        let t = vec![
            [0, 2, 4],
            [2, 1, 4],
            [1, 3, 4],
            [3, 0, 4],
            [2, 0, 5],
            [1, 2, 5],
            [3, 1, 5],
            [0, 3, 5],
        ];
        (p, t)
    }

    #[test]
    fn each_level_quadruples_the_faces_and_keeps_euler() {
        let (p, t) = octahedron();
        for levels in 0..4 {
            let s = loop_subdivide(p.clone(), t.clone(), levels).unwrap();
            let f = 8 * 4usize.pow(levels);
            assert_eq!(s.indices.len(), f);
            // A closed genus-0 mesh: V - E + F = 2, E = 3F/2.
            assert_eq!(s.positions.len() + f - 3 * f / 2, 2);
        }
    }

    #[test]
    fn the_limit_of_a_symmetric_mesh_is_symmetric_and_normals_are_radial() {
        let (p, t) = octahedron();
        let s = loop_subdivide(p, t, 2).unwrap();
        // Every original vertex has valence 4: its limit lies on its axis, at the same
        // distance for all six.
        let r0 = s.positions[0].length();
        for (k, axis) in [
            DVec3::X,
            -DVec3::X,
            DVec3::Y,
            -DVec3::Y,
            DVec3::Z,
            -DVec3::Z,
        ]
        .iter()
        .enumerate()
        {
            assert!((s.positions[k] - *axis * r0).length() < 1e-12, "{k}");
        }
        assert!(
            r0 > 0.3 && r0 < 1.0,
            "the surface shrinks inside the hull: {r0}"
        );
        // pbrt-v4's tangents, Cross(S, T) over its ring order, point inward on a mesh wound
        // counter-clockwise seen from outside (the importer then turns each triangle to
        // face its shading normals, as pbrt-v4 does).
        for (q, n) in s.positions.iter().zip(&s.normals) {
            assert!((n.length() - 1.0).abs() < 1e-9);
            assert!(n.dot(q.normalize()) < -0.8, "normal {n} at {q}");
        }
    }

    #[test]
    fn a_flat_patch_stays_flat_and_its_boundary_is_a_curve() {
        // Two triangles in z = 0: everything stays in the plane; normals are +-z.
        let p = vec![DVec3::ZERO, DVec3::X, DVec3::new(1.0, 1.0, 0.0), DVec3::Y];
        let t = vec![[0, 1, 2], [0, 2, 3]];
        let s = loop_subdivide(p, t, 3).unwrap();
        assert_eq!(s.indices.len(), 2 * 64);
        for (q, n) in s.positions.iter().zip(&s.normals) {
            assert!(q.z.abs() < 1e-12);
            assert!((n.z.abs() - 1.0).abs() < 1e-9, "{n} at {q}");
        }
    }

    #[test]
    fn a_mesh_that_is_not_a_consistent_manifold_is_refused() {
        // The second triangle runs the shared edge the same way as the first.
        let p = vec![DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::new(1.0, 1.0, 0.0)];
        let e = loop_subdivide(p, vec![[0, 1, 2], [0, 1, 3]], 1)
            .err()
            .unwrap();
        assert!(e.contains("used twice in one direction"), "{e}");
    }
}
