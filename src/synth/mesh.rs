//! Triangle meshes of the synthetic objects: torus rings (full or arcs), cylinder shells (open
//! mugs and cups), closed cylinders, boxes and spheres, plus loading real scanned meshes (PLY).
//! All meshes are closed where the object is; units are metres.

use crate::geometry::{Iso3, Point, Real, Vec3};

/// A triangle mesh.
#[derive(Debug, Clone, Default)]
pub struct TriMesh {
    pub vertices: Vec<Point>,
    pub triangles: Vec<[u32; 3]>,
}

impl TriMesh {
    /// Appends another mesh.
    pub fn append(&mut self, other: &TriMesh) {
        let off = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.triangles.extend(
            other
                .triangles
                .iter()
                .map(|t| [t[0] + off, t[1] + off, t[2] + off]),
        );
    }

    /// The mesh moved by `pose`.
    pub fn transformed(&self, pose: &Iso3) -> TriMesh {
        TriMesh {
            vertices: self.vertices.iter().map(|p| pose * p).collect(),
            triangles: self.triangles.clone(),
        }
    }

    /// Lowest z of any vertex.
    pub fn min_z(&self) -> Real {
        self.vertices.iter().map(|p| p.z).fold(Real::MAX, Real::min)
    }

    fn quad_grid(
        &mut self,
        nu: usize,
        nv: usize,
        wrap_u: bool,
        wrap_v: bool,
        f: impl Fn(Real, Real) -> Point,
    ) {
        let base = self.vertices.len() as u32;
        let cu = if wrap_u { nu } else { nu + 1 };
        let cv = if wrap_v { nv } else { nv + 1 };
        for i in 0..cu {
            for j in 0..cv {
                self.vertices
                    .push(f(i as Real / nu as Real, j as Real / nv as Real));
            }
        }
        let id = |i: usize, j: usize| base + ((i % cu) * cv + (j % cv)) as u32;
        for i in 0..nu {
            for j in 0..nv {
                let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
                self.triangles.push([a, b, c]);
                self.triangles.push([a, c, d]);
            }
        }
    }
}

/// `triangles` over `vertices` with coincident vertices (to 0.1 micrometre) merged and the
/// triangles that merging squashes dropped: the generator's parts each have their own
/// vertices, and what needs a mesh's connectivity (simplification, the engine's contacts)
/// needs them shared.
pub fn weld(vertices: &[Point], triangles: &[[u32; 3]]) -> (Vec<Point>, Vec<[u32; 3]>) {
    let mut index: std::collections::HashMap<[i64; 3], u32> = Default::default();
    let mut points = Vec::new();
    let mut out = Vec::with_capacity(triangles.len());
    for t in triangles {
        let tri = t.map(|i| {
            let p = vertices[i as usize];
            let key = [p.x, p.y, p.z].map(|c| (c * 1e7).round() as i64);
            *index.entry(key).or_insert_with(|| {
                points.push(p);
                (points.len() - 1) as u32
            })
        });
        if tri[0] != tri[1] && tri[1] != tri[2] && tri[0] != tri[2] {
            out.push(tri);
        }
    }
    (points, out)
}

/// A torus (or an arc of one) with axis z, major radius `big_r`, tube radius `small_r`.
/// `arc` = (start, end) angles in radians around z; a full ring when `None`. Arcs get end caps.
pub fn torus(
    big_r: Real,
    small_r: Real,
    arc: Option<(Real, Real)>,
    nu: usize,
    nv: usize,
) -> TriMesh {
    let mut m = TriMesh::default();
    let (a0, a1, wrap) = match arc {
        Some((a, b)) => (a, b, false),
        None => (0.0, std::f64::consts::TAU, true),
    };
    let at = |phi: Real, th: Real| {
        let rr = big_r + small_r * th.cos();
        Point::new(rr * phi.cos(), rr * phi.sin(), small_r * th.sin())
    };
    m.quad_grid(nu, nv, wrap, true, |s, t| {
        at(a0 + (a1 - a0) * s, std::f64::consts::TAU * t)
    });
    if !wrap {
        // The fan about the tube's centre runs with theta, so its normal is the arc's backward
        // tangent: out of the material at the start, and reversed at the end.
        for (phi, forward) in [(a0, false), (a1, true)] {
            let c = Point::new(big_r * phi.cos(), big_r * phi.sin(), 0.0);
            let ci = m.vertices.len() as u32;
            m.vertices.push(c);
            for j in 0..nv {
                let t0 = std::f64::consts::TAU * j as Real / nv as Real;
                let t1 = std::f64::consts::TAU * (j + 1) as Real / nv as Real;
                let i = m.vertices.len() as u32;
                m.vertices.push(at(phi, t0));
                m.vertices.push(at(phi, t1));
                m.triangles.push(if forward {
                    [ci, i + 1, i]
                } else {
                    [ci, i, i + 1]
                });
            }
        }
    }
    m
}

/// A disc (annulus when `r_in > 0`) at height z, facing up or down.
fn annulus(m: &mut TriMesh, r_in: Real, r_out: Real, z: Real, n: usize) {
    m.quad_grid(n, 1, true, false, |s, t| {
        let a = std::f64::consts::TAU * s;
        let r = r_in + (r_out - r_in) * t;
        Point::new(r * a.cos(), r * a.sin(), z)
    });
}

fn tube(m: &mut TriMesh, r: Real, z0: Real, z1: Real, n: usize) {
    m.quad_grid(n, 1, true, false, |s, t| {
        let a = std::f64::consts::TAU * s;
        Point::new(r * a.cos(), r * a.sin(), z0 + (z1 - z0) * t)
    });
}

/// Reverses the winding of the triangles from index `from` on (their normals turn over).
fn flip_from(m: &mut TriMesh, from: usize) {
    for t in &mut m.triangles[from..] {
        t.swap(1, 2);
    }
}

/// An open-topped cylindrical shell (a cup or mug body) standing on z = 0, axis z. Every face
/// is wound with its normal out of the material (the inner wall faces the cavity, the rim up),
/// so inside tests by pseudo-normals see the wall as solid and the cavity as empty.
pub fn cup(r_out: Real, height: Real, wall: Real, bottom: Real, n: usize) -> TriMesh {
    let mut m = TriMesh::default();
    // Grids wind with normals along (angle x second parameter): tubes outwards, discs down.
    tube(&mut m, r_out, 0.0, height, n);
    let k = m.triangles.len();
    tube(&mut m, r_out - wall, bottom, height, n);
    annulus(&mut m, r_out - wall, r_out, height, n);
    flip_from(&mut m, k);
    annulus(&mut m, 0.0, r_out, 0.0, n);
    let k = m.triangles.len();
    annulus(&mut m, 0.0, r_out - wall, bottom, n);
    flip_from(&mut m, k);
    m
}

/// A closed cylinder (a can) standing on z = 0.
pub fn cylinder(r: Real, height: Real, n: usize) -> TriMesh {
    let mut m = TriMesh::default();
    tube(&mut m, r, 0.0, height, n);
    annulus(&mut m, 0.0, r, 0.0, n);
    annulus(&mut m, 0.0, r, height, n);
    m
}

/// An axis-aligned box with its bottom face centred on the origin.
pub fn cuboid(sx: Real, sy: Real, sz: Real) -> TriMesh {
    let (x, y) = (sx / 2.0, sy / 2.0);
    let v = [
        Point::new(-x, -y, 0.0),
        Point::new(x, -y, 0.0),
        Point::new(x, y, 0.0),
        Point::new(-x, y, 0.0),
        Point::new(-x, -y, sz),
        Point::new(x, -y, sz),
        Point::new(x, y, sz),
        Point::new(-x, y, sz),
    ];
    let t = [
        [0, 2, 1],
        [0, 3, 2],
        [4, 5, 6],
        [4, 6, 7],
        [0, 1, 5],
        [0, 5, 4],
        [1, 2, 6],
        [1, 6, 5],
        [2, 3, 7],
        [2, 7, 6],
        [3, 0, 4],
        [3, 4, 7],
    ];
    TriMesh {
        vertices: v.to_vec(),
        triangles: t.to_vec(),
    }
}

/// A UV sphere of radius r centred at (0, 0, r).
pub fn sphere(r: Real, n: usize) -> TriMesh {
    let mut m = TriMesh::default();
    m.quad_grid(2 * n, n, true, false, |s, t| {
        let a = std::f64::consts::TAU * s;
        let b = std::f64::consts::PI * (t - 0.5);
        Point::new(
            r * b.cos() * a.cos(),
            r * b.cos() * a.sin(),
            r + r * b.sin(),
        )
    });
    m
}

/// Outward unit normal of triangle `t` (by vertex order).
pub fn triangle_normal(m: &TriMesh, t: usize) -> Vec3 {
    let [a, b, c] = m.triangles[t];
    let (a, b, c) = (
        m.vertices[a as usize],
        m.vertices[b as usize],
        m.vertices[c as usize],
    );
    let n = (b - a).cross(&(c - a));
    let l = n.norm();
    if l > 0.0 { n / l } else { Vec3::z() }
}

/// Loads a triangle mesh from PLY bytes.
///
/// # Errors
/// Any PLY parse error, as text.
pub fn from_ply(bytes: &[u8]) -> Result<TriMesh, String> {
    let d = crate::perception::io::ply::parse_ply(bytes, 10_000_000, true)
        .map_err(|e| e.to_string())?;
    Ok(TriMesh {
        vertices: d
            .vertices
            .iter()
            .map(|v| Point::new(v[0], v[1], v[2]))
            .collect(),
        triangles: d.triangles,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_arcs_end_caps_face_out_of_the_tube() {
        let (nu, nv) = (16, 12);
        let (a0, a1) = (-1.2, 1.6);
        let m = torus(0.05, 0.01, Some((a0, a1)), nu, nv);
        let caps = &m.triangles[2 * nu * nv..];
        assert_eq!(caps.len(), 2 * nv);
        let tangent = |phi: Real| Vec3::new(-phi.sin(), phi.cos(), 0.0);
        for (k, t) in caps.iter().enumerate() {
            let [a, b, c] = t.map(|i| m.vertices[i as usize]);
            let n = (b - a).cross(&(c - a));
            // Out of the material: backwards along the arc at its start, forwards at its end.
            let out = if k < nv { -tangent(a0) } else { tangent(a1) };
            assert!(n.dot(&out) > 0.0, "cap triangle {k}: normal {n:?}");
        }
    }
}
