//! Mesh simplification within a stated error: edge collapses ordered by the quadric error of
//! Garland and Heckbert (SIGGRAPH 1997), each kept only while the moved vertex stays within
//! `max_error_m` of the plane of every original face it replaces, the mesh's topology is kept
//! (the link condition; boundary vertices stay) and no face turns over.
//!
//! The physics check uses it to give the engine an object's true surface with a few times
//! fewer triangles (the engine tests each gripper shape against every triangle near it, every
//! step): a 96 x 28 torus kept to 0.3 mm keeps about a quarter of its triangles.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use nalgebra::{Matrix3, Vector3};

use crate::geometry::{Point, Real};

/// The sum of squared distances to a set of planes: `p' A p + 2 b' p + c`.
#[derive(Debug, Clone, Copy)]
struct Quadric {
    a: Matrix3<Real>,
    b: Vector3<Real>,
    c: Real,
}

impl Quadric {
    fn zero() -> Self {
        Quadric {
            a: Matrix3::zeros(),
            b: Vector3::zeros(),
            c: 0.0,
        }
    }

    /// The plane through `p` with unit normal `n`.
    fn plane(n: Vector3<Real>, p: Vector3<Real>) -> Self {
        let d = -n.dot(&p);
        Quadric {
            a: n * n.transpose(),
            b: n * d,
            c: d * d,
        }
    }

    fn add(&self, o: &Quadric) -> Quadric {
        Quadric {
            a: self.a + o.a,
            b: self.b + o.b,
            c: self.c + o.c,
        }
    }

    fn error(&self, p: &Vector3<Real>) -> Real {
        ((p.transpose() * self.a * p)[0] + 2.0 * self.b.dot(p) + self.c).max(0.0)
    }

    /// The point of least error, when it is well defined.
    fn optimum(&self) -> Option<Vector3<Real>> {
        let inv = self.a.try_inverse()?;
        let p = -(inv * self.b);
        p.iter().all(|x| x.is_finite()).then_some(p)
    }
}

/// The mesh state during the collapses.
struct Work {
    pos: Vec<Vector3<Real>>,
    quadric: Vec<Quadric>,
    alive: Vec<bool>,
    locked: Vec<bool>,
    version: Vec<u32>,
    faces: Vec<[u32; 3]>,
    face_alive: Vec<bool>,
    /// Each vertex's live faces.
    faces_of: Vec<Vec<usize>>,
    /// The original faces' planes (unit normal, offset).
    planes: Vec<(Vector3<Real>, Real)>,
    /// Each vertex's original faces (sorted): those it has replaced and its own.
    replaces: Vec<Vec<u32>>,
}

impl Work {
    fn normal(&self, f: &[u32; 3]) -> Vector3<Real> {
        let [a, b, c] = f.map(|i| self.pos[i as usize]);
        (b - a).cross(&(c - a))
    }

    fn neighbours(&self, v: usize) -> Vec<usize> {
        let mut out: Vec<usize> = self.faces_of[v]
            .iter()
            .flat_map(|&f| self.faces[f])
            .map(|i| i as usize)
            .filter(|&i| i != v)
            .collect();
        out.sort_unstable();
        out.dedup();
        out
    }

    /// The collapse of edge `a`-`b`'s quadric error (its order in the queue).
    fn cost(&self, a: usize, b: usize) -> Real {
        let q = self.quadric[a].add(&self.quadric[b]);
        let (pa, pb) = (self.pos[a], self.pos[b]);
        let mid = (pa + pb) * 0.5;
        let len = (pb - pa).norm();
        [
            Some(pa),
            Some(pb),
            Some(mid),
            q.optimum().filter(|p| (p - mid).norm() <= len),
        ]
        .into_iter()
        .flatten()
        .map(|p| q.error(&p))
        .fold(Real::MAX, Real::min)
    }

    /// Where the collapse of edge `a`-`b` puts the kept vertex (of the quadric's optimum, the
    /// edge's midpoint and its ends, the one nearest the planes of every original face the
    /// two replace), and that point's largest distance to those planes.
    fn target(&self, a: usize, b: usize) -> (Vector3<Real>, Real) {
        let q = self.quadric[a].add(&self.quadric[b]);
        let (pa, pb) = (self.pos[a], self.pos[b]);
        let mid = (pa + pb) * 0.5;
        let len = (pb - pa).norm();
        let far = |p: &Vector3<Real>| {
            self.replaces[a]
                .iter()
                .chain(&self.replaces[b])
                .map(|&f| {
                    let (n, d) = self.planes[f as usize];
                    (n.dot(p) + d).abs()
                })
                .fold(0.0, Real::max)
        };
        [
            q.optimum().filter(|p| (p - mid).norm() <= len),
            Some(mid),
            Some(pa),
            Some(pb),
        ]
        .into_iter()
        .flatten()
        .map(|p| (p, far(&p)))
        .fold((mid, Real::MAX), |m, x| if x.1 < m.1 { x } else { m })
    }

    /// Whether collapsing `b` into `a` at `p` keeps the mesh a manifold of the same topology
    /// with no face turned over or squashed.
    fn collapse_ok(&self, a: usize, b: usize, p: &Vector3<Real>) -> bool {
        if self.locked[a] || self.locked[b] {
            return false;
        }
        // The link condition: the vertices next to both are exactly the far corners of the
        // faces on the edge.
        let shared_faces: Vec<usize> = self.faces_of[a]
            .iter()
            .copied()
            .filter(|f| self.faces[*f].contains(&(b as u32)))
            .collect();
        if shared_faces.len() != 2 {
            return false;
        }
        let mut opposite: Vec<usize> = shared_faces
            .iter()
            .flat_map(|&f| self.faces[f])
            .map(|i| i as usize)
            .filter(|&i| i != a && i != b)
            .collect();
        opposite.sort_unstable();
        let (na, nb) = (self.neighbours(a), self.neighbours(b));
        let common: Vec<usize> = na.iter().copied().filter(|v| nb.contains(v)).collect();
        if common != opposite {
            return false;
        }
        for v in [a, b] {
            for &f in &self.faces_of[v] {
                if shared_faces.contains(&f) {
                    continue;
                }
                let before = self.normal(&self.faces[f]);
                let corners = self.faces[f].map(|i| {
                    if i as usize == v {
                        *p
                    } else {
                        self.pos[i as usize]
                    }
                });
                let after = (corners[1] - corners[0]).cross(&(corners[2] - corners[0]));
                let (nb, na) = (before.norm(), after.norm());
                if na <= 1e-3 * nb || before.dot(&after) < 0.3 * nb * na {
                    return false;
                }
            }
        }
        true
    }

    fn collapse(&mut self, a: usize, b: usize, p: Vector3<Real>) {
        self.quadric[a] = self.quadric[a].add(&self.quadric[b]);
        let mut merged = std::mem::take(&mut self.replaces[a]);
        merged.extend(std::mem::take(&mut self.replaces[b]));
        merged.sort_unstable();
        merged.dedup();
        self.replaces[a] = merged;
        self.pos[a] = p;
        self.alive[b] = false;
        self.version[a] += 1;
        self.version[b] += 1;
        for f in std::mem::take(&mut self.faces_of[b]) {
            if self.faces[f].contains(&(a as u32)) {
                self.face_alive[f] = false;
                for v in self.faces[f] {
                    self.faces_of[v as usize].retain(|&g| g != f);
                }
            } else {
                for v in self.faces[f].iter_mut() {
                    if *v as usize == b {
                        *v = a as u32;
                    }
                }
                self.faces_of[a].push(f);
            }
        }
    }
}

/// `triangles` over `vertices` (welded: a vertex shared by the faces that meet there) with
/// edges collapsed while every moved vertex stays within `max_error_m` of the planes of the
/// original faces it replaces. Returns the new vertices and triangles.
pub fn simplify(
    vertices: &[Point],
    triangles: &[[u32; 3]],
    max_error_m: Real,
) -> (Vec<Point>, Vec<[u32; 3]>) {
    let n = vertices.len();
    let mut w = Work {
        pos: vertices.iter().map(|p| p.coords).collect(),
        quadric: vec![Quadric::zero(); n],
        alive: vec![true; n],
        locked: vec![false; n],
        version: vec![0; n],
        faces: triangles.to_vec(),
        face_alive: vec![true; triangles.len()],
        faces_of: vec![Vec::new(); n],
        planes: Vec::with_capacity(triangles.len()),
        replaces: vec![Vec::new(); n],
    };
    let mut edge_faces: std::collections::HashMap<(u32, u32), usize> = Default::default();
    for (f, t) in triangles.iter().enumerate() {
        if t.iter().any(|&i| i as usize >= n) || t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            return (vertices.to_vec(), triangles.to_vec());
        }
        let normal = w.normal(t);
        let len = normal.norm();
        let unit = if len > 0.0 {
            normal / len
        } else {
            Vector3::zeros()
        };
        let q = Quadric::plane(unit, w.pos[t[0] as usize]);
        w.planes.push((unit, q.b.dot(&unit)));
        for &i in t {
            w.quadric[i as usize] = w.quadric[i as usize].add(&q);
            w.faces_of[i as usize].push(f);
            w.replaces[i as usize].push(f as u32);
        }
        for k in 0..3 {
            let (x, y) = (t[k], t[(k + 1) % 3]);
            *edge_faces.entry((x.min(y), x.max(y))).or_default() += 1;
        }
    }
    // Vertices on a boundary or a non-manifold edge stay where they are.
    for (&(x, y), &count) in &edge_faces {
        if count != 2 {
            w.locked[x as usize] = true;
            w.locked[y as usize] = true;
        }
    }
    let mut heap = BinaryHeap::new();
    let push = |heap: &mut BinaryHeap<_>, w: &Work, a: usize, b: usize| {
        let e = w.cost(a, b);
        heap.push(Reverse((e.to_bits(), a, b, w.version[a], w.version[b])));
    };
    let mut edges: Vec<(u32, u32)> = edge_faces.keys().copied().collect();
    edges.sort_unstable();
    for (x, y) in edges {
        push(&mut heap, &w, x as usize, y as usize);
    }
    while let Some(Reverse((_, a, b, va, vb))) = heap.pop() {
        if !w.alive[a] || !w.alive[b] || w.version[a] != va || w.version[b] != vb {
            continue;
        }
        let (p, far_m) = w.target(a, b);
        if far_m > max_error_m || !w.collapse_ok(a, b, &p) {
            continue;
        }
        w.collapse(a, b, p);
        for v in w.neighbours(a) {
            push(&mut heap, &w, a, v);
        }
    }
    let mut index = vec![u32::MAX; n];
    let mut out_vertices = Vec::new();
    for (v, slot) in index.iter_mut().enumerate() {
        if w.alive[v] && !w.faces_of[v].is_empty() {
            *slot = out_vertices.len() as u32;
            out_vertices.push(Point::from(w.pos[v]));
        }
    }
    let out_triangles = w
        .faces
        .iter()
        .zip(&w.face_alive)
        .filter(|(_, alive)| **alive)
        .map(|(t, _)| t.map(|i| index[i as usize]))
        .collect();
    (out_vertices, out_triangles)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::mesh::torus;

    /// The welded vertices and triangles of a mesh.
    fn welded(m: &crate::synth::mesh::TriMesh) -> (Vec<Point>, Vec<[u32; 3]>) {
        crate::synth::mesh::weld(&m.vertices, &m.triangles)
    }

    #[test]
    fn a_torus_keeps_its_shape_and_stays_closed_with_far_fewer_triangles() {
        let (big_r, small_r) = (0.04, 0.006);
        let (v, t) = welded(&torus(big_r, small_r, None, 96, 28));
        let (sv, st) = simplify(&v, &t, 2e-4);
        assert!(
            st.len() * 3 < t.len(),
            "{} of {} triangles kept",
            st.len(),
            t.len()
        );
        // Every vertex still on the torus's surface, to the tolerance and the input's own
        // chords (a 28-gon's sagitta on the tube is 0.04 mm).
        for p in &sv {
            let radial = (p.x * p.x + p.y * p.y).sqrt() - big_r;
            let tube = (radial * radial + p.z * p.z).sqrt();
            assert!((tube - small_r).abs() < 2.5e-4, "off the surface by {tube}");
        }
        // Still closed: every edge has two faces, in opposite directions.
        let mut directed: std::collections::HashMap<(u32, u32), i32> = Default::default();
        for f in &st {
            for k in 0..3 {
                *directed.entry((f[k], f[(k + 1) % 3])).or_default() += 1;
            }
        }
        for (&(x, y), &count) in &directed {
            assert_eq!(count, 1, "edge {x}-{y} used twice one way");
            assert_eq!(directed.get(&(y, x)), Some(&1), "edge {x}-{y} open");
        }
        // A torus: V - E + F = 0.
        let edges = directed.len() / 2;
        assert_eq!(sv.len() + st.len(), edges);
        // A tighter tolerance keeps more.
        let (_, finer) = simplify(&v, &t, 2e-5);
        assert!(finer.len() > st.len());
    }

    #[test]
    fn a_boundary_stays_where_it_is() {
        // An open grid on a plane: its inner vertices collapse freely, its rim stays.
        let mut m = crate::synth::mesh::TriMesh::default();
        let n = 8;
        for i in 0..=n {
            for j in 0..=n {
                m.vertices
                    .push(Point::new(i as Real * 0.01, j as Real * 0.01, 0.0));
            }
        }
        let id = |i: usize, j: usize| (i * (n + 1) + j) as u32;
        for i in 0..n {
            for j in 0..n {
                m.triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                m.triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        let (sv, st) = simplify(&m.vertices, &m.triangles, 1e-4);
        assert!(st.len() < m.triangles.len());
        let on_rim = |p: &Point| {
            let edge = |x: Real| x.abs() < 1e-12 || (x - 0.08).abs() < 1e-12;
            edge(p.x) || edge(p.y)
        };
        assert_eq!(sv.iter().filter(|p| on_rim(p)).count(), 4 * n);
        assert!(sv.iter().all(|p| p.z.abs() < 1e-12));
    }
}
