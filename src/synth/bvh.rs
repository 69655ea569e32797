//! A bounding-volume hierarchy over triangles for ray casting the synthetic depth images
//! (median split on the longest axis, slab tests, Moller-Trumbore triangles).

use crate::geometry::{Point, Real, Vec3};
use crate::synth::mesh::TriMesh;

#[derive(Clone, Copy)]
struct Node {
    lo: [Real; 3],
    hi: [Real; 3],
    /// Leaf: first triangle and count; inner: left child index (right = left + 1), count 0.
    start: u32,
    count: u32,
}

/// A ray-castable triangle set. Triangle ids refer to the mesh given to [`Bvh::new`].
pub struct Bvh {
    nodes: Vec<Node>,
    order: Vec<u32>,
    tri: Vec<[Point; 3]>,
}

/// A ray hit: distance along the (not necessarily unit) direction and triangle id.
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    pub t: Real,
    pub triangle: usize,
}

impl Bvh {
    /// Builds the hierarchy.
    pub fn new(mesh: &TriMesh) -> Bvh {
        let tri: Vec<[Point; 3]> = mesh
            .triangles
            .iter()
            .map(|t| t.map(|i| mesh.vertices[i as usize]))
            .collect();
        let centroid: Vec<[Real; 3]> = tri
            .iter()
            .map(|t| {
                let c = (t[0].coords + t[1].coords + t[2].coords) / 3.0;
                [c.x, c.y, c.z]
            })
            .collect();
        let mut order: Vec<u32> = (0..tri.len() as u32).collect();
        let mut nodes = vec![Node {
            lo: [0.0; 3],
            hi: [0.0; 3],
            start: 0,
            count: 0,
        }];
        let mut stack = vec![(0usize, 0usize, tri.len())];
        while let Some((ni, s, e)) = stack.pop() {
            let (mut lo, mut hi) = ([Real::MAX; 3], [Real::MIN; 3]);
            let (mut clo, mut chi) = ([Real::MAX; 3], [Real::MIN; 3]);
            for &t in &order[s..e] {
                for p in &tri[t as usize] {
                    for k in 0..3 {
                        lo[k] = lo[k].min(p[k]);
                        hi[k] = hi[k].max(p[k]);
                    }
                }
                for k in 0..3 {
                    clo[k] = clo[k].min(centroid[t as usize][k]);
                    chi[k] = chi[k].max(centroid[t as usize][k]);
                }
            }
            nodes[ni].lo = lo;
            nodes[ni].hi = hi;
            if e - s <= 4 {
                nodes[ni].start = s as u32;
                nodes[ni].count = (e - s) as u32;
                continue;
            }
            let axis = (0..3)
                .max_by(|&a, &b| (chi[a] - clo[a]).total_cmp(&(chi[b] - clo[b])))
                .unwrap_or(0);
            let mid = (s + e) / 2;
            order[s..e].select_nth_unstable_by(mid - s, |&a, &b| {
                centroid[a as usize][axis].total_cmp(&centroid[b as usize][axis])
            });
            let left = nodes.len();
            nodes.push(Node {
                lo: [0.0; 3],
                hi: [0.0; 3],
                start: 0,
                count: 0,
            });
            nodes.push(Node {
                lo: [0.0; 3],
                hi: [0.0; 3],
                start: 0,
                count: 0,
            });
            nodes[ni].start = left as u32;
            nodes[ni].count = 0;
            stack.push((left, s, mid));
            stack.push((left + 1, mid, e));
        }
        Bvh { nodes, order, tri }
    }

    /// Nearest hit with `t` in (t_min, t_max).
    pub fn cast(&self, o: &Point, d: &Vec3, t_min: Real, t_max: Real) -> Option<Hit> {
        if self.tri.is_empty() {
            return None;
        }
        let inv = [1.0 / d.x, 1.0 / d.y, 1.0 / d.z];
        let mut best: Option<Hit> = None;
        let mut t_best = t_max;
        let mut stack = [0u32; 64];
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let n = &self.nodes[stack[sp] as usize];
            let (mut t0, mut t1) = (t_min, t_best);
            let mut miss = false;
            for k in 0..3 {
                if d[k] == 0.0 {
                    // Parallel to this slab: inside it or a miss (avoids 0 * inf = NaN).
                    if o[k] < n.lo[k] || o[k] > n.hi[k] {
                        miss = true;
                        break;
                    }
                    continue;
                }
                let a = (n.lo[k] - o[k]) * inv[k];
                let b = (n.hi[k] - o[k]) * inv[k];
                let (a, b) = if a < b { (a, b) } else { (b, a) };
                t0 = t0.max(a);
                t1 = t1.min(b);
                if t0 > t1 {
                    miss = true;
                    break;
                }
            }
            if miss {
                continue;
            }
            if n.count > 0 {
                for &ti in &self.order[n.start as usize..(n.start + n.count) as usize] {
                    if let Some(t) = ray_triangle(o, d, &self.tri[ti as usize])
                        && t > t_min
                        && t < t_best
                    {
                        t_best = t;
                        best = Some(Hit {
                            t,
                            triangle: ti as usize,
                        });
                    }
                }
            } else if sp + 2 <= stack.len() {
                stack[sp] = n.start;
                stack[sp + 1] = n.start + 1;
                sp += 2;
            }
        }
        best
    }
}

fn ray_triangle(o: &Point, d: &Vec3, t: &[Point; 3]) -> Option<Real> {
    let e1 = t[1] - t[0];
    let e2 = t[2] - t[0];
    let p = d.cross(&e2);
    let det = e1.dot(&p);
    if det.abs() < 1e-15 {
        return None;
    }
    let inv = 1.0 / det;
    let s = o - t[0];
    let u = s.dot(&p) * inv;
    // A small tolerance so that rays through shared edges and vertices hit one of the faces.
    const EPS: Real = 1e-9;
    if !(-EPS..=1.0 + EPS).contains(&u) {
        return None;
    }
    let q = s.cross(&e1);
    let v = d.dot(&q) * inv;
    if v < -EPS || u + v > 1.0 + EPS {
        return None;
    }
    Some(e2.dot(&q) * inv)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::mesh;

    #[test]
    fn rays_hit_a_box_and_pass_through_a_ring() {
        let mut m = mesh::cuboid(0.1, 0.1, 0.1);
        m.append(
            &mesh::torus(0.05, 0.01, None, 48, 16)
                .transformed(&crate::geometry::Iso3::translation(0.0, 0.0, 1.0)),
        );
        let b = Bvh::new(&m);
        let down = Vec3::new(0.0, 0.0, -1.0);
        let h = b
            .cast(&Point::new(0.0, 0.0, 0.5), &down, 0.0, 10.0)
            .unwrap();
        assert!((h.t - 0.4).abs() < 1e-9);
        // Through the ring's hole from above: hits the box top at z = 0.1.
        let h = b
            .cast(&Point::new(0.0, 0.0, 2.0), &down, 0.0, 10.0)
            .unwrap();
        assert!((h.t - 1.9).abs() < 1e-9);
        // On the ring's tube.
        let h = b
            .cast(&Point::new(0.05, 0.0, 2.0), &down, 0.0, 10.0)
            .unwrap();
        assert!((h.t - 0.99).abs() < 1e-3, "{}", h.t);
        assert!(
            b.cast(&Point::new(0.5, 0.5, 2.0), &down, 0.0, 10.0)
                .is_none()
        );
    }
}
