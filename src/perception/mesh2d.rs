//! The planar mesh of one cluster and its boundary loops.
//!
//! Points are projected perspectively onto the image plane (the plane perpendicular to the
//! optical axis): for an organized cloud that projection is the pixel lattice itself, whose
//! Delaunay triangulation is the grid triangulation (two triangles per 2x2 cell, split along
//! the shorter 3-D diagonal). Perspective rather than orthographic projection matters: dropping
//! z would shift the rim of an open mug against its inner wall and open a false hole.
//!
//! A triangle is kept only when each of its edges is shorter *in 3-D* than a multiple of the
//! local point spacing (depth x pixel pitch) plus the sensor's depth noise. Filtering in 3-D
//! rather than in the image opens the mesh at depth jumps, so a handle seen against another
//! surface of the same cluster (a mug standing on a box) is still separated from it. Whether a
//! loop's inside is really seen through is decided afterwards (see `holes`).
//!
//! Boundary edges (used by one triangle only) are chained into closed loops with the triangles
//! on the left: outer loops run counter-clockwise (positive area in (u, v)), inner loops
//! clockwise. Loops are closed by construction on a grid; at pinch vertices the chain turns as
//! far right as possible so that it follows one empty region (a hole touching the outside at a
//! single vertex stays a hole).

use crate::geometry::Real;
use crate::perception::grid::Grid;
use crate::perception::raster::{PixelBox, UnionFind, pixel_uv};

/// Neighbour directions (du, dv), counter-clockwise in (u, v) taken as (x, y).
pub const DIRS: [(i32, i32); 8] = [
    (1, 0),
    (1, 1),
    (0, 1),
    (-1, 1),
    (-1, 0),
    (-1, -1),
    (0, -1),
    (1, -1),
];

/// Options of the mesh stage.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MeshOptions {
    /// An edge may be this many local point spacings long (depth x pixel pitch).
    pub edge_spacing_factor: Real,
    /// Scale of the depth-noise allowance added to the edge limit (Kinect v1 model: 3 sigma of
    /// the axial noise plus one disparity quantisation step).
    pub edge_noise_scale: Real,
    /// Necks of an outer loop closed into inner loops (see [`neck_loops`]): at most this many
    /// pixels across in the image (default 6, 11 mm at 1 m: a handle's end cut from its body
    /// by the shadow along the body's silhouette; 0 turns it off)...
    pub neck_max_px: usize,
    /// ... and this far apart in 3-D (default 5 cm: a handle's end hidden behind its body's
    /// silhouette lies 1-3 cm behind it) ...
    pub neck_max_m: Real,
    /// ... with at least this many loop vertices between the neck's ends (default 16).
    pub neck_min_run: usize,
}

impl Default for MeshOptions {
    fn default() -> Self {
        MeshOptions {
            edge_spacing_factor: 6.0,
            edge_noise_scale: 1.0,
            neck_max_px: 6,
            neck_max_m: 0.05,
            neck_min_run: 16,
        }
    }
}

/// Kinect v1 axial noise, sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2 metres.
pub fn kinect_sigma_m(z: Real) -> Real {
    0.0012 + 0.0019 * (z - 0.4) * (z - 0.4)
}

/// Kinect v1 depth quantisation step at depth z (11-bit disparity), metres.
pub fn kinect_step_m(z: Real) -> Real {
    0.00307110156374373 * z * z / 1.0
}

/// Longest admissible 3-D edge at depth `z` for pixel pitch `pitch` (radians per pixel).
#[inline]
pub fn max_edge_m(z: Real, pitch: Real, o: &MeshOptions) -> Real {
    o.edge_spacing_factor * z * pitch
        + o.edge_noise_scale * (3.0 * kinect_sigma_m(z) + kinect_step_m(z))
}

/// A closed boundary loop.
#[derive(Debug, Clone)]
pub struct Loop {
    /// Global pixel indices of the loop vertices, in order.
    pub vertices: Vec<u32>,
    /// Signed area in pixel units; positive for outer loops, negative for inner loops.
    pub signed_area_px: Real,
    /// Mesh component (connected set of triangles) the loop bounds.
    pub component: u32,
    /// For an inner loop cut from an outer one across a neck (see [`neck_loops`]): the two
    /// global pixel indices of the neck, whose chord closes the loop.
    pub neck: Option<[u32; 2]>,
}

/// The triangulated cluster on its local grid, with its loops.
#[derive(Debug, Clone)]
pub struct ClusterMesh {
    /// Pixel bounding box (u0, v0) and size of the local grid.
    pub u0: usize,
    pub v0: usize,
    pub lw: usize,
    pub lh: usize,
    /// Component of each local vertex; `u32::MAX` when the pixel has no triangle.
    pub component: Vec<u32>,
    /// Triangles kept.
    pub triangles: usize,
    /// Vertices in each component.
    pub component_sizes: Vec<usize>,
    pub loops: Vec<Loop>,
}

impl ClusterMesh {
    /// Component of a global pixel, or `None` when it lies outside the mesh.
    pub fn component_of(&self, u: usize, v: usize) -> Option<u32> {
        if u < self.u0 || v < self.v0 || u >= self.u0 + self.lw || v >= self.v0 + self.lh {
            return None;
        }
        let c = self.component[(v - self.v0) * self.lw + (u - self.u0)];
        (c != u32::MAX).then_some(c)
    }
}

/// Squared 3-D distance (compared with squared limits: no square root per edge).
#[inline]
fn d3_squared(a: &[f32; 3], b: &[f32; 3]) -> Real {
    let d = [
        (a[0] - b[0]) as Real,
        (a[1] - b[1]) as Real,
        (a[2] - b[2]) as Real,
    ];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

/// The four triangles a 2x2 cell can hold, by corner (0 = (0, 0), 1 = (1, 0), 2 = (0, 1),
/// 3 = (1, 1) in (u, v)), counter-clockwise, each with the [`DIRS`] index of its edges (corner
/// k to corner k + 1): (a, b, d) and (a, d, c) split along a-d, (a, b, c) and (b, d, c) along
/// b-c.
const CELL_TRIANGLES: [([usize; 3], [u8; 3]); 4] = [
    ([0, 1, 3], [0, 2, 5]),
    ([0, 3, 2], [1, 4, 6]),
    ([0, 1, 2], [0, 3, 6]),
    ([1, 3, 2], [2, 4, 7]),
];

/// Triangulates one cluster (global pixel indices) and extracts its boundary loops: the
/// cluster's points on a local grid over its pixel box, the edges that pass the 3-D limit,
/// the triangles of each cell, the connected components, and the boundary traced into loops
/// (plus the loops closed across necks).
pub fn mesh_cluster(
    cloud: &Grid<'_>,
    indices: &[u32],
    pixel_bbox: PixelBox,
    pitch: Real,
    opts: &MeshOptions,
) -> ClusterMesh {
    let w = cloud.width;
    let (u0, v0) = (pixel_bbox.u0, pixel_bbox.v0);
    let (lw, lh) = (pixel_bbox.width(), pixel_bbox.height());
    let mut inside = vec![false; lw * lh];
    let mut bridge = vec![false; lw * lh];
    // Local copy of the points by coordinate (the bridge overlay applied once).
    let mut xyz = [
        vec![f32::NAN; lw * lh],
        vec![f32::NAN; lw * lh],
        vec![f32::NAN; lw * lh],
    ];
    for &g in indices {
        let (u, v) = pixel_uv(g as usize, w);
        let l = pixel_bbox.local(u, v);
        inside[l] = true;
        bridge[l] = cloud.is_bridge(g as usize);
        let p = cloud.point(g as usize);
        for k in 0..3 {
            xyz[k][l] = p[k];
        }
    }
    let patch = Patch::of(lw, lh, (&inside, &bridge), &xyz);
    let edges = edge_bits(&patch, pitch, opts);
    let mut tri = triangulate(&patch, &edges);
    let (component, component_sizes) = components(&tri.has_tri, &mut tri.sets);
    let mut loops = trace_loops(&tri.out_bits, &component, lw, lh, [u0, v0, w]);
    let necks = neck_loops(cloud, &loops, opts);
    loops.extend(necks);
    ClusterMesh {
        u0,
        v0,
        lw,
        lh,
        component,
        triangles: tri.triangles,
        component_sizes,
        loops,
    }
}

/// A cluster's points on the local grid of its pixel box (row-major, `lw` wide), each
/// coordinate in an array of its own (NaN outside the cluster), so that a pass over a row
/// vectorizes.
struct Patch<'a> {
    lw: usize,
    lh: usize,
    inside: &'a [bool],
    bridge: &'a [bool],
    xyz: [&'a [f32]; 3],
}

impl<'a> Patch<'a> {
    /// The patch `lw` x `lh` of these flags (inside the cluster, a bridge) and coordinates.
    fn of(
        lw: usize,
        lh: usize,
        (inside, bridge): (&'a [bool], &'a [bool]),
        xyz: &'a [Vec<f32>; 3],
    ) -> Self {
        Patch {
            lw,
            lh,
            inside,
            bridge,
            xyz: [&xyz[0], &xyz[1], &xyz[2]],
        }
    }

    /// The point at local pixel `l`.
    #[inline]
    fn point(&self, l: usize) -> [f32; 3] {
        [self.xyz[0][l], self.xyz[1][l], self.xyz[2][l]]
    }
}

/// Which of the four edges leaving each local pixel pass the 3-D limit (bridges always do),
/// each tested once: bit 0 to the right (l, l + 1), bit 1 down (l, l + lw), bit 2 down the
/// diagonal (l, l + lw + 1), bit 3 the anti-diagonal of the cell whose top-left corner is l
/// (l + 1, l + lw).
fn edge_bits(patch: &Patch<'_>, pitch: Real, opts: &MeshOptions) -> Vec<u8> {
    let (lw, lh) = (patch.lw, patch.lh);
    let mut edges = vec![0u8; lw * lh];
    if lw == 0 {
        return edges;
    }
    let n = lw - 1;
    let all = Run {
        inside: patch.inside,
        bridge: patch.bridge,
        xyz: patch.xyz,
    };
    let run = |a: &Run<'_>, b: &Run<'_>, out: &mut [u8], bit| edge_run(a, b, out, bit, pitch, opts);
    for v in 0..lh {
        let row = v * lw;
        let out = &mut edges[row..row + lw];
        let here = all.cut(row..row + lw);
        run(&here.cut(0..n), &here.cut(1..lw), &mut out[..n], 0);
        if v + 1 < lh {
            // Down, down the diagonal, and the anti-diagonal of the cell (l + 1 to l + lw).
            let below = all.cut(row + lw..row + 2 * lw);
            run(&here, &below, out, 1);
            run(&here.cut(0..n), &below.cut(1..lw), &mut out[..n], 2);
            run(&here.cut(1..lw), &below.cut(0..n), &mut out[..n], 3);
        }
    }
    edges
}

/// A run of pixels of a [`Patch`]: flags and coordinates, all of one length.
struct Run<'a> {
    inside: &'a [bool],
    bridge: &'a [bool],
    xyz: [&'a [f32]; 3],
}

impl<'a> Run<'a> {
    /// The part `range` of the run.
    fn cut(&self, range: std::ops::Range<usize>) -> Run<'a> {
        Run {
            inside: &self.inside[range.clone()],
            bridge: &self.bridge[range.clone()],
            xyz: self.xyz.map(|c| &c[range.clone()]),
        }
    }
}

/// Sets bit `bit` of `out[i]` where the edge from `a`'s pixel i to `b`'s passes, in one pass
/// without branches (it vectorizes): outside the cluster the coordinates are NaN, which fails
/// the length test, and the flags decide; a bridge joins loose ends across missing depth and
/// is not subject to the 3-D limit.
fn edge_run(a: &Run<'_>, b: &Run<'_>, out: &mut [u8], bit: u32, pitch: Real, opts: &MeshOptions) {
    let n = out.len();
    let (ai, ab, bi, bb) = (
        &a.inside[..n],
        &a.bridge[..n],
        &b.inside[..n],
        &b.bridge[..n],
    );
    let [ax, ay, az] = a.xyz.map(|c| &c[..n]);
    let [bx, by, bz] = b.xyz.map(|c| &c[..n]);
    for i in 0..n {
        let pa = [ax[i], ay[i], az[i]];
        let pb = [bx[i], by[i], bz[i]];
        let zm = 0.5 * (pa[2] + pb[2]) as Real;
        let limit_m = max_edge_m(zm, pitch, opts);
        let short = d3_squared(&pa, &pb) <= limit_m * limit_m;
        out[i] |= u8::from(ai[i] & bi[i] & (ab[i] | bb[i] | short)) << bit;
    }
}

/// The cells' triangles: per local pixel, the directions of its triangle edges (`out_bits`,
/// in [`DIRS`] order) and whether it has a triangle; the union of each triangle's corners;
/// the triangle count.
struct Triangulation {
    out_bits: Vec<u8>,
    has_tri: Vec<bool>,
    sets: UnionFind,
    triangles: usize,
}

/// Each cell split along the diagonal that gives it more triangles (the shorter in 3-D on a
/// tie).
fn triangulate(patch: &Patch<'_>, edges: &[u8]) -> Triangulation {
    let (lw, lh) = (patch.lw, patch.lh);
    let pt = |l: usize| -> [f32; 3] { patch.point(l) };
    let mut out_bits = vec![0u8; lw * lh];
    let mut sets = UnionFind::new(lw * lh);
    let mut triangles = 0usize;
    let mut has_tri = vec![false; lw * lh];
    let mut forest = sets.whole();
    for cv in 0..lh.saturating_sub(1) {
        // The root of the set that holds the last cell's corners, and which corners it had
        // (its b and d are the next cell's a and c); `None` after a cell without triangles.
        let mut last: Option<(u32, u8)> = None;
        for cu in 0..lw.saturating_sub(1) {
            let a = cv * lw + cu;
            let ea = edges[a];
            if ea == 0 {
                last = None;
                continue;
            }
            let (b, c) = (a + 1, a + lw);
            let d = c + 1;
            let code =
                usize::from(ea) | usize::from(edges[b] & 2) << 3 | usize::from(edges[c] & 1) << 5;
            let cell = CELL_SPLITS[code];
            let tris = match cell.split {
                Split::None => {
                    last = None;
                    continue;
                }
                Split::AlongAd => cell.along_ad,
                Split::AlongBc => cell.along_bc,
                Split::Shorter => {
                    if d3_squared(&pt(a), &pt(d)) <= d3_squared(&pt(b), &pt(c)) {
                        cell.along_ad
                    } else {
                        cell.along_bc
                    }
                }
            };
            let fill = &CELL_FILLS[tris as usize];
            let at = [a, b, c, d];
            for k in 0..4 {
                out_bits[at[k]] |= fill.out_bits[k];
                has_tri[at[k]] |= fill.out_bits[k] != 0;
            }
            triangles += fill.triangles;
            // The corners joined under one root. The last cell's corners b and d are this
            // cell's a and c, already in the set whose root it left.
            let known = last.map_or(0, |(_, had)| (had >> 1) & 1 | ((had >> 3) & 1) << 2);
            let known = known & fill.corners;
            let mut root = last.filter(|_| known != 0).map(|(r, _)| r);
            for (k, &x) in at.iter().enumerate() {
                if fill.corners & !known & (1 << k) == 0 {
                    continue;
                }
                root = Some(match root {
                    None => forest.find(x as u32),
                    Some(r) => forest.union_root(r, x as u32),
                });
            }
            last = root.map(|r| (r, fill.corners));
        }
    }
    Triangulation {
        out_bits,
        has_tri,
        sets,
        triangles,
    }
}

/// How a cell is split, from its six edges.
#[derive(Clone, Copy)]
enum Split {
    /// No triangle either way.
    None,
    /// Along a-d (more triangles that way).
    AlongAd,
    /// Along b-c.
    AlongBc,
    /// As many either way: along the diagonal shorter in 3-D (a-d on a tie).
    Shorter,
}

/// A cell's split and the triangles (bits of [`CELL_TRIANGLES`]) each diagonal gives.
#[derive(Clone, Copy)]
struct CellSplit {
    split: Split,
    along_ad: u8,
    along_bc: u8,
}

/// [`CellSplit`] by the cell's edges: bits 0-3 the edges of corner a (a-b, a-c, a-d, b-c, as
/// in [`edge_bits`]), bit 4 b-d, bit 5 c-d.
const CELL_SPLITS: [CellSplit; 64] = {
    let mut out = [CellSplit {
        split: Split::None,
        along_ad: 0,
        along_bc: 0,
    }; 64];
    let mut code = 0;
    while code < 64 {
        let (ab, ca, ad) = (code & 1 != 0, code & 2 != 0, code & 4 != 0);
        let (bc, bd, dc) = (code & 8 != 0, code & 16 != 0, code & 32 != 0);
        let (a1, a2) = (ab && bd && ad, ad && dc && ca);
        let (b1, b2) = (ab && bc && ca, bd && dc && bc);
        let na = a1 as u8 + a2 as u8;
        let nb = b1 as u8 + b2 as u8;
        out[code] = CellSplit {
            split: if na > nb {
                Split::AlongAd
            } else if nb > na {
                Split::AlongBc
            } else if na == 0 {
                Split::None
            } else {
                Split::Shorter
            },
            along_ad: a1 as u8 | (a2 as u8) << 1,
            along_bc: (b1 as u8) << 2 | (b2 as u8) << 3,
        };
        code += 1;
    }
    out
};

/// What a set of a cell's triangles (bits of [`CELL_TRIANGLES`]) adds: the directions of
/// their edges out of each corner (a, b, c, d), which corners they touch (bits 0-3), and how
/// many they are.
#[derive(Clone, Copy)]
struct CellFill {
    out_bits: [u8; 4],
    corners: u8,
    triangles: usize,
}

/// [`CellFill`] by set of triangles.
const CELL_FILLS: [CellFill; 16] = {
    let mut out = [CellFill {
        out_bits: [0; 4],
        corners: 0,
        triangles: 0,
    }; 16];
    let mut set = 0;
    while set < 16 {
        let mut which = 0;
        while which < 4 {
            if set & (1 << which) != 0 {
                let (c, dirs) = CELL_TRIANGLES[which];
                let mut k = 0;
                while k < 3 {
                    out[set].out_bits[c[k]] |= 1 << dirs[k];
                    out[set].corners |= 1 << c[k];
                    k += 1;
                }
                out[set].triangles += 1;
            }
            which += 1;
        }
        set += 1;
    }
    out
};

/// Component labels per local pixel (`u32::MAX`: no triangle), compacted in the order of their
/// first pixel, and each component's pixel count; `sets` unites each triangle's corners.
fn components(has_tri: &[bool], sets: &mut UnionFind) -> (Vec<u32>, Vec<usize>) {
    let n = has_tri.len();
    let mut component = vec![u32::MAX; n];
    let mut remap = vec![u32::MAX; n];
    let mut component_sizes = Vec::new();
    for l in 0..n {
        if has_tri[l] {
            let r = sets.find(l as u32) as usize;
            if remap[r] == u32::MAX {
                remap[r] = component_sizes.len() as u32;
                component_sizes.push(0);
            }
            let id = remap[r];
            component_sizes[id as usize] += 1;
            component[l] = id;
        }
    }
    (component, component_sizes)
}

/// The boundary half-edges of the triangles' edges (`out_bits`, [`DIRS`] bits per local pixel):
/// a half-edge is on the boundary when its twin (the same edge out of the pixel it leads to)
/// is absent. One pass per direction, over the pixels whose neighbour that way lies in the
/// patch (a half-edge never leads out of it), without branches.
fn boundary_half_edges(out_bits: &[u8], lw: usize, lh: usize) -> Vec<u8> {
    let offsets = DIRS.map(|(du, dv)| dv as isize * lw as isize + du as isize);
    let n = lw * lh;
    let mut bnd = vec![0u8; n];
    for (k, &off) in offsets.iter().enumerate() {
        let back = (k + 4) % 8;
        let reach = off.unsigned_abs().min(n);
        let (from, to) = if off >= 0 {
            (&out_bits[..n - reach], &out_bits[reach..])
        } else {
            (&out_bits[reach..], &out_bits[..n - reach])
        };
        let here = if off >= 0 {
            &mut bnd[..n - reach]
        } else {
            &mut bnd[reach..]
        };
        for ((b, &o), &t) in here.iter_mut().zip(from).zip(to) {
            *b |= ((o >> k) & !(t >> back) & 1) << k;
        }
    }
    bnd
}

/// The boundary half-edges (present, their twin absent) traced into closed loops, turning as
/// far right as possible; vertices as global pixel indices (`origin`: the box's first column
/// and row, and the image width).
fn trace_loops(
    out_bits: &[u8],
    component: &[u32],
    lw: usize,
    lh: usize,
    [u0, v0, w]: [usize; 3],
) -> Vec<Loop> {
    let offsets = DIRS.map(|(du, dv)| dv as isize * lw as isize + du as isize);
    let step = |l: usize, k: usize| -> usize { (l as isize + offsets[k]) as usize };
    let mut bnd = boundary_half_edges(out_bits, lw, lh);
    // Turn as far right as possible (a U-turn last): the chain then follows one empty region,
    // so a hole that touches the outside at a single vertex keeps a loop of its own.
    let turn_score = |kin: usize, kout: usize| -> i32 {
        let t = ((kout + 8 - kin) % 8) as i32;
        match t {
            0..=3 => -t,
            4 => -4,
            _ => 8 - t,
        }
    };
    let mut loops = Vec::new();
    for s in 0..lw * lh {
        while bnd[s] != 0 {
            let k0 = bnd[s].trailing_zeros() as usize;
            bnd[s] &= !(1 << k0);
            let mut verts = vec![s];
            let mut cur = step(s, k0);
            let mut kin = k0;
            let mut closed = false;
            let limit = 4 * lw * lh + 8;
            while verts.len() < limit {
                if cur == s {
                    closed = true;
                    break;
                }
                verts.push(cur);
                let bits = bnd[cur];
                if bits == 0 {
                    break;
                }
                let mut best = usize::MAX;
                let mut best_score = i32::MIN;
                for k in 0..8 {
                    if bits & (1 << k) != 0 {
                        let sc = turn_score(kin, k);
                        if sc > best_score {
                            best_score = sc;
                            best = k;
                        }
                    }
                }
                bnd[cur] &= !(1 << best);
                kin = best;
                cur = step(cur, best);
            }
            if !closed || verts.len() < 3 {
                continue;
            }
            let mut area2 = 0.0;
            for i in 0..verts.len() {
                let (a, b) = (verts[i], verts[(i + 1) % verts.len()]);
                let (ax, ay) = ((a % lw) as Real, (a / lw) as Real);
                let (bx, by) = ((b % lw) as Real, (b / lw) as Real);
                area2 += ax * by - bx * ay;
            }
            let comp = component[s];
            loops.push(Loop {
                vertices: verts
                    .iter()
                    .map(|&l| ((l / lw + v0) * w + l % lw + u0) as u32)
                    .collect(),
                signed_area_px: 0.5 * area2,
                component: comp,
                neck: None,
            });
        }
    }
    loops
}

/// Inner loops cut from outer ones across a neck. Where a handle's end disappears behind its
/// body's silhouette, the two are a pixel apart in the image but centimetres apart in depth, so
/// the mesh opens between them and the hole inside the handle joins the outside: the outer
/// loop runs in through that neck, around the hole and out again. Two vertices of one outer
/// loop at most `neck_max_px` apart in the image and `neck_max_m` in 3-D, with at least
/// `neck_min_run` vertices between them, close the run between them into a loop; it is kept
/// when it runs clockwise (around an empty region, not around material) and encloses at least
/// a pixel. Whether its inside is seen through is decided, as for every loop, in `holes`; each
/// neck is used once, the narrowest first, and runs that overlap a kept one are dropped.
pub fn neck_loops(cloud: &Grid<'_>, loops: &[Loop], opts: &MeshOptions) -> Vec<Loop> {
    let mut out = Vec::new();
    if opts.neck_max_px == 0 {
        return out;
    }
    let w = cloud.width as i64;
    let reach = opts.neck_max_px as i64;
    for lp in loops.iter().filter(|l| l.signed_area_px > 0.0) {
        let n = lp.vertices.len();
        if n < 2 * opts.neck_min_run {
            continue;
        }
        let px: Vec<(i64, i64)> = lp
            .vertices
            .iter()
            .map(|&g| (g as i64 % w, g as i64 / w))
            .collect();
        // The loop's vertices by cell of (reach + 1) pixels on a side, over the loop's box: the
        // head of each cell's list, and each vertex's next one in the same cell. A vertex's
        // partners within `reach` pixels lie in its cell or the eight around it.
        let (u_lo, v_lo) = px
            .iter()
            .fold((i64::MAX, i64::MAX), |(a, b), &(u, v)| (a.min(u), b.min(v)));
        let (u_hi, v_hi) = px
            .iter()
            .fold((i64::MIN, i64::MIN), |(a, b), &(u, v)| (a.max(u), b.max(v)));
        let side = reach + 1;
        let cw = ((u_hi - u_lo) / side + 1) as usize;
        let ch = ((v_hi - v_lo) / side + 1) as usize;
        let cell_of = |(u, v): (i64, i64)| ((u - u_lo) / side, (v - v_lo) / side);
        let mut head = vec![u32::MAX; cw * ch];
        let mut next = vec![u32::MAX; n];
        for (k, &p) in px.iter().enumerate() {
            let (cu, cv) = cell_of(p);
            let cell = cv as usize * cw + cu as usize;
            next[k] = head[cell];
            head[cell] = k as u32;
        }
        // (image distance squared, 3-D distance, i, j): the run goes forward from i to j.
        let mut necks: Vec<(i64, Real, usize, usize)> = Vec::new();
        for (i, &(u, v)) in px.iter().enumerate() {
            let pi = cloud.point(lp.vertices[i] as usize);
            let (cu, cv) = cell_of((u, v));
            for nv in (cv - 1).max(0)..=(cv + 1).min(ch as i64 - 1) {
                for nu in (cu - 1).max(0)..=(cu + 1).min(cw as i64 - 1) {
                    let mut at = head[nv as usize * cw + nu as usize];
                    while at != u32::MAX {
                        let j = at as usize;
                        at = next[j];
                        let (du, dv) = (px[j].0 - u, px[j].1 - v);
                        if du.abs() > reach || dv.abs() > reach {
                            continue;
                        }
                        let run = if j >= i { j - i } else { j + n - i };
                        if run < opts.neck_min_run || n - run < opts.neck_min_run {
                            continue;
                        }
                        let pj = cloud.point(lp.vertices[j] as usize);
                        let d = ((pi[0] - pj[0]).powi(2)
                            + (pi[1] - pj[1]).powi(2)
                            + (pi[2] - pj[2]).powi(2))
                        .sqrt() as Real;
                        if d.is_finite() && d <= opts.neck_max_m {
                            necks.push((du * du + dv * dv, d, i, j));
                        }
                    }
                }
            }
        }
        // Narrowest first, then nearest in 3-D, then by position along the loop.
        necks.sort_by(|a, b| {
            a.0.cmp(&b.0)
                .then(a.1.total_cmp(&b.1))
                .then(a.2.cmp(&b.2))
                .then(a.3.cmp(&b.3))
        });
        // Twice the signed area of the run from i forward to j closed by the chord, from prefix
        // sums of the loop's shoelace terms (a run is not built unless it is kept).
        let mut prefix = vec![0i64; n + 1];
        for k in 0..n {
            let (a, b) = (px[k], px[(k + 1) % n]);
            prefix[k + 1] = prefix[k] + a.0 * b.1 - b.0 * a.1;
        }
        let run_area2 = |i: usize, j: usize| -> i64 {
            let along = if i <= j {
                prefix[j] - prefix[i]
            } else {
                prefix[n] - prefix[i] + prefix[j]
            };
            let (a, b) = (px[j], px[i]);
            along + a.0 * b.1 - b.0 * a.1
        };
        let mut kept: Vec<(usize, usize)> = Vec::new();
        for (_, _, i, j) in necks {
            let within = |k: usize, a: usize, b: usize| (k + n - a) % n <= (b + n - a) % n;
            if kept
                .iter()
                .any(|&(a, b)| within(i, a, b) || within(j, a, b) || within(a, i, j))
            {
                continue;
            }
            let area2 = run_area2(i, j) as Real;
            if area2 > -2.0 {
                continue;
            }
            let run: Vec<u32> = (0..=(j + n - i) % n)
                .map(|k| lp.vertices[(i + k) % n])
                .collect();
            kept.push((i, j));
            out.push(Loop {
                vertices: run,
                signed_area_px: 0.5 * area2,
                component: lp.component,
                neck: Some([lp.vertices[i], lp.vertices[j]]),
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::cloud::PointCloud;

    #[test]
    fn cell_triangles_run_counter_clockwise_along_the_directions_they_name() {
        let at = [(0, 0), (1, 0), (0, 1), (1, 1)];
        for (corners, dirs) in CELL_TRIANGLES {
            let p = corners.map(|k| at[k]);
            for k in 0..3 {
                let (a, b) = (p[k], p[(k + 1) % 3]);
                assert_eq!(DIRS[dirs[k] as usize], (b.0 - a.0, b.1 - a.1));
            }
            let area2 =
                (p[1].0 - p[0].0) * (p[2].1 - p[0].1) - (p[2].0 - p[0].0) * (p[1].1 - p[0].1);
            assert!(area2 > 0, "{corners:?} runs clockwise");
        }
    }

    /// A flat square ring (annulus of pixels) at z = 1 m.
    fn ring(w: usize, hole: std::ops::Range<usize>) -> (PointCloud, Vec<u32>) {
        depth_grid(w, |u, v| {
            let in_hole = hole.contains(&u) && hole.contains(&v);
            let border = u == 0 || v == 0 || u == w - 1 || v == w - 1;
            (!in_hole && !border).then_some(1.0)
        })
    }

    /// A w x w organized cloud seen by a 525-pixel pinhole: each pixel at the depth `depth`
    /// gives it (metres), or missing where it gives `None`; and the indices of the measured ones.
    fn depth_grid(w: usize, depth: impl Fn(usize, usize) -> Option<f64>) -> (PointCloud, Vec<u32>) {
        let pitch = 1.0 / 525.0;
        let mut pts = Vec::new();
        let mut idx = Vec::new();
        for v in 0..w {
            for u in 0..w {
                match depth(u, v) {
                    Some(z) => {
                        idx.push((v * w + u) as u32);
                        pts.push([
                            (u as f64 * pitch * z) as f32,
                            (v as f64 * pitch * z) as f32,
                            z as f32,
                        ]);
                    }
                    None => pts.push([f32::NAN; 3]),
                }
            }
        }
        let cloud = PointCloud {
            points: pts,
            width: w,
            height: w,
            intrinsics: None,
        };
        (cloud, idx)
    }

    /// The edges, triangles, components and boundary half-edges of a patch, one test and one
    /// triangle at a time, as the mesh was first built: what the passes without branches and
    /// the cell tables must give.
    fn reference_mesh(patch: &Patch<'_>, pitch: Real, opts: &MeshOptions) -> ReferenceMesh {
        let (lw, lh) = (patch.lw, patch.lh);
        let ok = |a: usize, b: usize| -> bool {
            if !patch.inside[a] || !patch.inside[b] {
                return false;
            }
            if patch.bridge[a] || patch.bridge[b] {
                return true;
            }
            let (pa, pb) = (patch.point(a), patch.point(b));
            let limit_m = max_edge_m(0.5 * (pa[2] + pb[2]) as Real, pitch, opts);
            d3_squared(&pa, &pb) <= limit_m * limit_m
        };
        let mut edges = vec![0u8; lw * lh];
        for v in 0..lh {
            for u in 0..lw {
                let l = v * lw + u;
                let (right, below) = (u + 1 < lw, v + 1 < lh);
                let bits = [
                    right && ok(l, l + 1),
                    below && ok(l, l + lw),
                    right && below && ok(l, l + lw + 1),
                    right && below && ok(l + 1, l + lw),
                ];
                edges[l] = (0..4).map(|k| u8::from(bits[k]) << k).sum();
            }
        }
        let mut out_bits = vec![0u8; lw * lh];
        let mut has_tri = vec![false; lw * lh];
        let mut sets = UnionFind::new(lw * lh);
        let mut triangles = 0;
        for cv in 0..lh.saturating_sub(1) {
            for cu in 0..lw.saturating_sub(1) {
                let a = cv * lw + cu;
                let (b, c, d) = (a + 1, a + lw, a + lw + 1);
                let e = |l: usize, k: u8| edges[l] & (1 << k) != 0;
                let (ab, ca, ad, bc, bd, dc) =
                    (e(a, 0), e(a, 1), e(a, 2), e(a, 3), e(b, 1), e(c, 0));
                let along_ad = [ab && bd && ad, ad && dc && ca];
                let along_bc = [ab && bc && ca, bd && dc && bc];
                let count = |t: [bool; 2]| t[0] as u8 + t[1] as u8;
                let (na, nb) = (count(along_ad), count(along_bc));
                if na == 0 && nb == 0 {
                    continue;
                }
                let use_ad = if na != nb {
                    na > nb
                } else {
                    d3_squared(&patch.point(a), &patch.point(d))
                        <= d3_squared(&patch.point(b), &patch.point(c))
                };
                let (first, pair) = if use_ad { (0, along_ad) } else { (2, along_bc) };
                for (j, kept) in pair.into_iter().enumerate() {
                    if !kept {
                        continue;
                    }
                    let (corners, dirs) = CELL_TRIANGLES[first + j];
                    let at = corners.map(|k| [a, b, c, d][k]);
                    for k in 0..3 {
                        out_bits[at[k]] |= 1 << dirs[k];
                        has_tri[at[k]] = true;
                    }
                    sets.union(at[0] as u32, at[1] as u32);
                    sets.union(at[0] as u32, at[2] as u32);
                    triangles += 1;
                }
            }
        }
        let (component, _) = components(&has_tri, &mut sets);
        let mut bnd = vec![0u8; lw * lh];
        for l in 0..lw * lh {
            for (k, (du, dv)) in DIRS.iter().enumerate() {
                if out_bits[l] & (1 << k) != 0 {
                    let j = (l as isize + *dv as isize * lw as isize + *du as isize) as usize;
                    if out_bits[j] & (1 << ((k + 4) % 8)) == 0 {
                        bnd[l] |= 1 << k;
                    }
                }
            }
        }
        ReferenceMesh {
            edges,
            out_bits,
            has_tri,
            triangles,
            component,
            bnd,
        }
    }

    /// What [`reference_mesh`] gives, by the pass that gives it.
    struct ReferenceMesh {
        edges: Vec<u8>,
        out_bits: Vec<u8>,
        has_tri: Vec<bool>,
        triangles: usize,
        component: Vec<u32>,
        bnd: Vec<u8>,
    }

    #[test]
    fn the_mesh_passes_give_what_one_test_at_a_time_gives() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(17);
        let pitch = 1.0 / 525.0;
        let opts = MeshOptions::default();
        for (lw, lh) in [(1, 1), (1, 7), (7, 1), (2, 2), (23, 17), (64, 40)] {
            for _ in 0..20 {
                let n = lw * lh;
                // Patches of a rough surface with steps, holes and bridges, some of whose
                // edges sit on the limit (a step of about one limit).
                let step_m = rng.random_range(0.0..0.02);
                let missing = rng.random_range(0.0..0.4);
                let mut xyz = [vec![f32::NAN; n], vec![f32::NAN; n], vec![f32::NAN; n]];
                let mut inside = vec![false; n];
                let mut bridge = vec![false; n];
                for l in 0..n {
                    if rng.random_bool(missing) {
                        continue;
                    }
                    let (u, v) = ((l % lw) as f64, (l / lw) as f64);
                    let z = 1.0 + if rng.random_bool(0.2) { step_m } else { 0.0 };
                    let z = z + rng.random_range(-0.002..0.002);
                    inside[l] = true;
                    bridge[l] = rng.random_bool(0.05);
                    xyz[0][l] = (u * pitch * z) as f32;
                    xyz[1][l] = (v * pitch * z) as f32;
                    xyz[2][l] = z as f32;
                }
                let patch = Patch::of(lw, lh, (&inside, &bridge), &xyz);
                let want = reference_mesh(&patch, pitch, &opts);
                assert_eq!(
                    edge_bits(&patch, pitch, &opts),
                    want.edges,
                    "{lw}x{lh} edges"
                );
                let mut tri = triangulate(&patch, &want.edges);
                assert_eq!(tri.out_bits, want.out_bits, "{lw}x{lh} triangles");
                assert_eq!(tri.has_tri, want.has_tri);
                assert_eq!(tri.triangles, want.triangles);
                assert_eq!(components(&tri.has_tri, &mut tri.sets).0, want.component);
                assert_eq!(boundary_half_edges(&tri.out_bits, lw, lh), want.bnd);
            }
        }
    }

    #[test]
    fn an_annulus_has_one_outer_and_one_inner_loop() {
        let (c, idx) = ring(20, 7..13);
        let m = mesh_cluster(
            &Grid::new(&c),
            &idx,
            PixelBox::from([1, 1, 18, 18]),
            1.0 / 525.0,
            &MeshOptions::default(),
        );
        let outer: Vec<_> = m.loops.iter().filter(|l| l.signed_area_px > 0.0).collect();
        let inner: Vec<_> = m.loops.iter().filter(|l| l.signed_area_px < 0.0).collect();
        assert_eq!((outer.len(), inner.len()), (1, 1));
        assert_eq!(outer[0].signed_area_px, 17.0 * 17.0);
        // The hole pixels are 7..13 (6 wide); its boundary runs through pixels 6 and 13, and
        // the corner cells (three valid corners) hold one triangle each, cutting the corners.
        assert_eq!(inner[0].signed_area_px, -(7.0 * 7.0 - 4.0 * 0.5));
        assert_eq!(inner[0].vertices.len(), 24);
    }

    #[test]
    fn a_loop_opened_by_a_depth_step_at_a_neck_is_closed_across_it() {
        // A square ring whose right part leans back: 3 cm behind the left part at the top,
        // level with it at the bottom. The top arm's step (2-3 cm between two neighbouring
        // pixels) opens the mesh, so the hole joins the outside through a one-pixel neck.
        let (w, pitch) = (24usize, 1.0 / 525.0);
        let (c, idx) = depth_grid(w, |u, v| {
            let in_hole = (8..16).contains(&u) && (8..16).contains(&v);
            let border = u == 0 || v == 0 || u == w - 1 || v == w - 1;
            if in_hole || border {
                None
            } else if u >= 12 {
                Some(1.0 + 0.03 * (w - 1 - v) as f64 / (w - 2) as f64)
            } else {
                Some(1.0)
            }
        });
        let mesh = |opts: &MeshOptions| {
            mesh_cluster(&Grid::new(&c), &idx, [1, 1, 22, 22].into(), pitch, opts)
        };
        let off = mesh(&MeshOptions {
            neck_max_px: 0,
            ..Default::default()
        });
        assert!(off.loops.iter().all(|l| l.signed_area_px > 0.0));
        let on = mesh(&MeshOptions::default());
        let inner: Vec<_> = on.loops.iter().filter(|l| l.signed_area_px < 0.0).collect();
        assert_eq!(
            inner.len(),
            1,
            "{:?}",
            on.loops
                .iter()
                .map(|l| l.signed_area_px)
                .collect::<Vec<_>>()
        );
        let [a, b] = inner[0].neck.expect("cut across a neck");
        let (ua, ub) = (a as usize % w, b as usize % w);
        assert!(
            ua.abs_diff(ub) <= 2 && (11..=12).contains(&ua.min(ub)),
            "{ua} {ub}"
        );
        // It bounds the 8 x 8 hole (and the neck's strip up to the outside), not the ring.
        assert!(
            (-120.0..=-56.0).contains(&inner[0].signed_area_px),
            "{}",
            inner[0].signed_area_px
        );
        // Too far apart in 3-D (a step of 3 cm against a 1 cm limit): no loop.
        let strict = mesh(&MeshOptions {
            neck_max_m: 0.01,
            ..Default::default()
        });
        assert!(strict.loops.iter().all(|l| l.signed_area_px > 0.0));
    }

    #[test]
    fn a_depth_jump_opens_the_mesh() {
        // Left half at 1 m, right half at 1.2 m: two components, no triangle across.
        let pitch = 1.0 / 525.0;
        let (c, idx) = depth_grid(12, |u, _| Some(if u < 6 { 1.0 } else { 1.2 }));
        let m = mesh_cluster(
            &Grid::new(&c),
            &idx,
            PixelBox::from([0, 0, 11, 11]),
            pitch,
            &MeshOptions::default(),
        );
        assert_eq!(m.component_sizes.len(), 2);
        assert_eq!(m.loops.len(), 2);
        assert!(m.loops.iter().all(|l| l.signed_area_px > 0.0));
    }
}
