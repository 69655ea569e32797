//! A handle on a body of revolution (a mug, a pitcher, a kettle): the body's cylinder beside
//! the handle's bar, the opening bounded by the body, and the handle's whole opening drawn on
//! its plane when the camera sees only part of it through.

use crate::geometry::{Point, Real, Vec3, any_perpendicular, centroid, p3, principal_axes};
use crate::perception::cloud::is_finite;
use crate::perception::mesh2d::ClusterMesh;
use crate::perception::plane::convex_contains;

use super::*;

/// What every loop of one mesh component sees of the same object, worked out once for the
/// first loop that asks for it (on either thread): a component's many small loops (folds of a
/// real scan's noisy surface, which are still searched for a handle's whole opening) would
/// otherwise each sample the same body and scan the same pixels.
pub struct ComponentBodies<'m> {
    pub(super) mesh: &'m ClusterMesh,
    bodies: Vec<std::sync::OnceLock<ComponentBody>>,
    material: Vec<std::sync::OnceLock<Vec<Point>>>,
}

/// A mesh component's body as the body-axis normal samples it (see [`ComponentBodies::body`]).
pub(super) struct ComponentBody {
    /// Pixels of the component on a grid of about 6000 over the mesh's box, measured (not
    /// guessed), in raster order.
    pub(super) pixels: Vec<(usize, usize)>,
    /// Their points.
    pub(super) points: Vec<Point>,
    /// The body's axis from the surface normals at those pixels
    /// ([`axis_from_surface_normals`], 3 pixels either side).
    pub(super) normals_axis: Option<Vec3>,
}

impl<'m> ComponentBodies<'m> {
    /// An empty cache over `mesh`'s components.
    pub fn new(mesh: &'m ClusterMesh) -> Self {
        let n = mesh.component_sizes.len();
        Self {
            mesh,
            bodies: (0..n).map(|_| std::sync::OnceLock::new()).collect(),
            material: (0..n).map(|_| std::sync::OnceLock::new()).collect(),
        }
    }

    /// The sampled body of `component` (computed on the first call).
    pub(super) fn body(&self, cloud: &Grid<'_>, component: u32) -> &ComponentBody {
        self.bodies[component as usize].get_or_init(|| {
            let mesh = self.mesh;
            let w = cloud.width;
            let step = ((mesh.lw * mesh.lh) as Real / 6000.0)
                .sqrt()
                .ceil()
                .max(1.0) as usize;
            let mut pixels = Vec::new();
            for y in (mesh.v0..mesh.v0 + mesh.lh).step_by(step) {
                for x in (mesh.u0..mesh.u0 + mesh.lw).step_by(step) {
                    if mesh.component_of(x, y) == Some(component) && !cloud.is_guessed(y * w + x) {
                        pixels.push((x, y));
                    }
                }
            }
            let points = pixels
                .iter()
                .map(|&(x, y)| p3(cloud.point(y * w + x)))
                .collect();
            let normals_axis = if pixels.is_empty() {
                None
            } else {
                axis_from_surface_normals(cloud, mesh, component, &pixels, 3)
            };
            ComponentBody {
                pixels,
                points,
                normals_axis,
            }
        })
    }

    /// The measured material of `component` (every pixel of it that is not a bridge), in
    /// raster order (computed on the first call).
    pub(super) fn material(&self, cloud: &Grid<'_>, component: u32) -> &[Point] {
        self.material[component as usize].get_or_init(|| {
            let mesh = self.mesh;
            let w = cloud.width;
            let mut pts = Vec::new();
            for y in mesh.v0..mesh.v0 + mesh.lh {
                for x in mesh.u0..mesh.u0 + mesh.lw {
                    let g = y * w + x;
                    if mesh.component_of(x, y) == Some(component) && !cloud.is_bridge(g) {
                        pts.push(p3(cloud.point(g)));
                    }
                }
            }
            pts
        })
    }
}

/// The body of revolution a handle's band stands out from, as [`body_beside_bar`] fits it.
#[derive(Debug, Clone, Copy)]
pub(super) struct BodyCylinder {
    /// Unit axis direction.
    pub(super) axis: Vec3,
    /// A point of the axis, level with the band's centroid.
    pub(super) centre: Point,
    pub(super) radius_m: Real,
    /// Unit direction from the axis toward the band, perpendicular to the axis.
    pub(super) toward_band: Vec3,
    /// The handle plane's normal: through the band and the axis.
    pub(super) hole_normal: Vec3,
}

/// The hole normal of a handle on a body of revolution (a mug, a pitcher, a kettle). A handle's
/// visible band can be nearly a straight bar (a scanned mug's upright handle), which pins its
/// plane about one axis only; but the body's axis lies in the handle's plane, so the plane is
/// the one through the band and the body's axis. `axis` is the axis direction (from the body's
/// surface normals, [`axis_from_surface_normals`], or the band's principal axis); the body is
/// the rest of the loop's mesh component (at least `min_offset_m` from the line through the
/// band's centroid along `axis`); projected along the axis it is an arc of a circle, whose
/// centre is the axis line. The circle is an algebraic (least-squares) fit refitted twice
/// without the points far off it; with `consensus`, the points are first cut to those near
/// [`body_circle`], the circle through three of them that the most others lie on, which must
/// hold at least that share of them: the rest of a handle lying far out, or the inside of a
/// cup seen over its rim, pulls a least-squares fit of all the points off the body. `None`
/// when too little body is seen, or when the fit does not put the band outside a body of
/// plausible radius (1.5-25 cm, the band within 10 cm of it): a ring has no body.
pub(super) fn body_beside_bar(
    band: &[Point],
    body: &[Point],
    axis: &Vec3,
    min_offset_m: Real,
    consensus: Option<Real>,
) -> Option<BodyCylinder> {
    if band.len() < 30 {
        return None;
    }
    let cb = centroid(band).coords;
    let bar = axis.normalize();
    let a = any_perpendicular(&bar);
    let b = bar.cross(&a);
    let flat = |p: &Vec3| nalgebra::Vector2::new(p.dot(&a), p.dot(&b));
    let bar_2d = flat(&cb);
    let mut pts: Vec<nalgebra::Vector2<Real>> = body
        .iter()
        .map(|p| flat(&p.coords))
        .filter(|q| (q - bar_2d).norm() >= min_offset_m)
        .collect();
    if pts.len() < 100 {
        return None;
    }
    if let Some(least_share) = consensus {
        let (c0, r0, share) = body_circle(&pts, bar_2d)?;
        if share < least_share {
            return None;
        }
        pts.retain(|q| ((q - c0).norm() - r0).abs() <= BODY_CIRCLE_TOLERANCE_M);
        if pts.len() < 100 {
            return None;
        }
    }
    let mut circle = None;
    for _ in 0..3 {
        // Kasa fit: x^2 + y^2 + D x + E y + F = 0 in least squares, about the mean.
        let m = pts.iter().fold(nalgebra::Vector2::zeros(), |s, q| s + q) / pts.len() as Real;
        let mut ata = nalgebra::Matrix3::<Real>::zeros();
        let mut atb = nalgebra::Vector3::<Real>::zeros();
        for q in &pts {
            let d = q - m;
            let row = nalgebra::Vector3::new(d.x, d.y, 1.0);
            ata += row * row.transpose();
            atb -= row * d.norm_squared();
        }
        let sol = ata.lu().solve(&atb)?;
        let c = m + nalgebra::Vector2::new(-0.5 * sol[0], -0.5 * sol[1]);
        let r2 = 0.25 * (sol[0] * sol[0] + sol[1] * sol[1]) - sol[2];
        if r2 <= 0.0 {
            return None;
        }
        let r = r2.sqrt();
        circle = Some((c, r));
        let res: Vec<Real> = pts.iter().map(|q| ((q - c).norm() - r).abs()).collect();
        let mut order = res.clone();
        let mid = order.len() / 2;
        let sigma = 1.4826 * *order.select_nth_unstable_by(mid, Real::total_cmp).1;
        let limit = (2.5 * sigma).max(0.003);
        // `retain` visits the points once each, in order: each keeps its residual.
        let mut k = 0;
        pts.retain(|_| {
            k += 1;
            res[k - 1] <= limit
        });
        if pts.len() < 100 {
            return None;
        }
    }
    let (c, r) = circle?;
    if !holds_bar_outside(c, r, bar_2d) {
        return None;
    }
    let out = bar_2d - c;
    let toward_band = (a * out.x + b * out.y).normalize();
    Some(BodyCylinder {
        axis: bar,
        centre: Point::from(a * c.x + b * c.y + bar * cb.dot(&bar)),
        radius_m: r,
        toward_band,
        hole_normal: bar.cross(&toward_band).normalize(),
    })
}

/// Whether a circle (centre `c`, radius `r`) is a body of plausible radius (1.5-25 cm) with the
/// bar at `bar_2d` outside it by at most 10 cm.
fn holds_bar_outside(c: nalgebra::Vector2<Real>, r: Real, bar_2d: nalgebra::Vector2<Real>) -> bool {
    let reach = (bar_2d - c).norm();
    (0.015..=0.25).contains(&r) && reach > r && reach <= r + 0.1
}

/// How far from a candidate body circle a point still counts for it (metres): about the
/// surface's spread where a Kinect sees it obliquely at a metre.
pub(super) const BODY_CIRCLE_TOLERANCE_M: Real = 0.003;

/// The least share of a body's points that its consensus circle ([`body_circle`]) must hold
/// for [`body_beside_bar`] to take it: 0.81-0.85 on the mugs of insertion seeds 43030, 43074
/// and 44022, 0.30-0.37 on the other loops of those scenes.
pub(super) const BODY_CIRCLE_LEAST_SHARE: Real = 0.5;

/// The circle of a body seen beside a handle's bar (at `bar_2d`), in the plane perpendicular
/// to the body's axis: of the circles through three of `pts` (96 triples, drawn from a fixed
/// seed, so the result depends on the points only) whose radius is 1.5-25 cm and which leave
/// the bar outside them by at most 10 cm, the one that the most points lie within
/// [`BODY_CIRCLE_TOLERANCE_M`] of (counted on at most 512 of them, evenly spaced), as
/// (centre, radius, the share of the counted points that lie on it). `None` when no triple
/// gives such a circle.
pub(super) fn body_circle(
    pts: &[nalgebra::Vector2<Real>],
    bar_2d: nalgebra::Vector2<Real>,
) -> Option<(nalgebra::Vector2<Real>, Real, Real)> {
    use rand::{Rng, SeedableRng};
    const TRIPLES: usize = 96;
    const SCORED: usize = 512;
    if pts.len() < 3 {
        return None;
    }
    let stride = pts.len().div_ceil(SCORED);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(0x0b0d_c1c1e);
    let mut best: Option<(usize, nalgebra::Vector2<Real>, Real)> = None;
    for _ in 0..TRIPLES {
        let [i, j, k] = [0; 3].map(|_| rng.random_range(0..pts.len()));
        let Some((c, r)) = circle_through(pts[i], pts[j], pts[k]) else {
            continue;
        };
        if !holds_bar_outside(c, r, bar_2d) {
            continue;
        }
        let support = pts
            .iter()
            .step_by(stride)
            .filter(|q| ((*q - c).norm() - r).abs() <= BODY_CIRCLE_TOLERANCE_M)
            .count();
        if best.is_none_or(|b| support > b.0) {
            best = Some((support, c, r));
        }
    }
    let scored = pts.len().div_ceil(stride);
    best.map(|(support, c, r)| (c, r, support as Real / scored as Real))
}

/// The circle through three points (centre, radius); `None` when they are nearly collinear.
pub(super) fn circle_through(
    a: nalgebra::Vector2<Real>,
    b: nalgebra::Vector2<Real>,
    c: nalgebra::Vector2<Real>,
) -> Option<(nalgebra::Vector2<Real>, Real)> {
    let (ab, ac) = (b - a, c - a);
    let den = 2.0 * (ab.x * ac.y - ab.y * ac.x);
    if den.abs() < 1e-12 {
        return None;
    }
    let (ab2, ac2) = (ab.norm_squared(), ac.norm_squared());
    let off = nalgebra::Vector2::new(ac.y * ab2 - ab.y * ac2, ab.x * ac2 - ac.x * ab2) / den;
    Some((a + off, off.norm()))
}

/// The opening of a handle's hole on its plane where the contour runs along the body: a body
/// of revolution seen obliquely hides its own side, so the camera's rays that graze its
/// silhouette meet the handle's plane in front of the body, farther from the axis than its
/// surface (at `r / sin` of the angle between the ray and the plane), and the opening looks
/// narrower than it is. Each contour point that lies on the body's surface (within 5 mm of
/// the fitted radius) is moved, on the plane, to the body's radius at its height along the
/// axis; every other point (the handle's own band) keeps its place on the plane.
pub(super) fn body_bounded_opening(
    pts: &[Point],
    on_plane: &[Point],
    body: &BodyCylinder,
) -> Vec<Point> {
    const ON_SURFACE_M: Real = 0.005;
    let radial_distance = |p: &Point| {
        let d = p - body.centre;
        (d - body.axis * d.dot(&body.axis)).norm()
    };
    pts.iter()
        .zip(on_plane)
        .map(|(p, q)| {
            if (radial_distance(p) - body.radius_m).abs() > ON_SURFACE_M {
                return *q;
            }
            let out = (q - body.centre).dot(&body.toward_band);
            if out > body.radius_m {
                q - body.toward_band * (out - body.radius_m)
            } else {
                *q
            }
        })
        .collect()
}

/// Cell size of the raster [`handle_opening`] draws a handle on (metres).
pub(super) const HANDLE_CELL_M: Real = 0.002;

/// The narrowest whole opening (measured across, in its plane) that is taken
/// for a handle's. A cup seen steeply shows a scatter of its rim beside the
/// body that the handle test draws as a 12-17 mm "whole opening" with a few
/// pixels seen through it; the handles of the scanned mugs and the generator's
/// are found whole at 20 mm and more (Baxter's narrowest finger is 16 mm across).
pub(super) const WHOLE_OPENING_LEAST_WIDTH_M: Real = 0.018;

/// How far from the handle's plane its material is looked for (metres).
pub(super) const HANDLE_SLAB_M: Real = 0.025;

/// Gaps between a handle's samples on its raster up to twice this many cells are closed.
pub(super) const HANDLE_CLOSE_CELLS: usize = 2;

/// The whole opening of a handle on a body of revolution, on the handle's plane: a handle seen
/// steeply shows the camera only part of its opening past its own bar (the rest has the body
/// behind it, or the bar in front), so the loop the camera sees through can be a fraction of
/// the hole. The handle itself is seen all the same ([`handle_points`]), drawn on a 2 mm
/// raster of (height along the axis, distance from it) together with the body (every cell at
/// or inside its radius). The opening is the empty part of that raster the drawing encloses
/// (closed over gaps of up to 8 mm between samples), taken where it holds `seed` (the
/// seen-through loop's centre, or within 6 cells of it); returned as the convex hull of its
/// cells moved out by the closing's reach, on the plane, with what is seen through it
/// ([`seen_through_outline`]). `None` when the handle does not enclose the seed (its bar
/// leaves the picture, or part of it is hidden), or the hull takes in material or is more than
/// 15 cm tall or 8 cm deep. The drawing is `enclosure` ([`HandleEnclosure::find`]).
pub(super) fn handle_opening(
    ctx: &HoleContext<'_>,
    bodies: &ComponentBodies<'_>,
    component: u32,
    (body, plane_point): (&BodyCylinder, &Point),
    seed: &Point,
    off_body_m: Real,
    enclosure: &HandleEnclosure,
) -> Option<WholeOpening> {
    let HandleEnclosure {
        raster,
        closed,
        outside,
    } = enclosure;
    let region = raster.enclosed_at(closed, outside, body.coords(seed))?;
    let mut flat: Vec<[Real; 2]> = (0..region.len())
        .filter(|&k| region[k])
        .map(|k| {
            let (h, o) = raster.centre(k);
            [h, o]
        })
        .collect();
    if flat.len() < 3 {
        return None;
    }
    // The enclosed cells keep at least the closing's reach (plus one cell) from every
    // material cell: their hull is moved out by the closing's reach, which stays inside the
    // opening by about one cell.
    let hull = offset_convex(
        &crate::perception::plane::convex_hull(&mut flat),
        HANDLE_CLOSE_CELLS as Real * HANDLE_CELL_M,
    );
    if hull.len() < 3 {
        return None;
    }
    // A hull that takes in material is not this handle's opening (a leak past a gap, or a
    // bar the raster drew bent back into the opening); nor is one taller than 15 cm or
    // reaching out more than 8 cm.
    let (lo, hi) = hull
        .iter()
        .fold(([Real::MAX; 2], [Real::MIN; 2]), |(lo, hi), q| {
            (
                [lo[0].min(q[0]), lo[1].min(q[1])],
                [hi[0].max(q[0]), hi[1].max(q[1])],
            )
        });
    if hi[0] - lo[0] > 0.15 || hi[1] - body.radius_m > 0.08 {
        return None;
    }
    let material_inside = (0..raster.solid.len())
        .filter(|&k| raster.solid[k] && convex_contains(&hull, raster.centre(k).into()))
        .count();
    if material_inside > 2 {
        return None;
    }
    let (behind, front) = seen_through_outline(
        ctx,
        bodies.mesh,
        component,
        body,
        plane_point,
        &hull,
        off_body_m,
    );
    let lift = body.hole_normal * body.hole_normal.dot(&(plane_point - body.centre));
    Some(WholeOpening {
        outline: hull
            .iter()
            .map(|q| body.centre + body.axis * q[0] + body.toward_band * q[1] + lift)
            .collect(),
        behind,
        front,
    })
}

/// A handle drawn for its whole opening ([`handle_opening`]): the raster, its cells closed over
/// gaps, and the empty cells reached from the raster's border (the rest of the empty cells is
/// what the drawing encloses).
pub(super) struct HandleEnclosure {
    pub(super) raster: HandleRaster,
    pub(super) closed: Vec<bool>,
    pub(super) outside: Vec<bool>,
}

impl HandleEnclosure {
    /// The handle beside `body` on the plane through `plane_point` ([`handle_points`]) drawn
    /// and closed; `None` when fewer than 30 of its points are seen, the raster would be too
    /// large, or the drawing encloses no empty cell, so that no seed can have an opening.
    pub(super) fn find(
        ctx: &HoleContext<'_>,
        bodies: &ComponentBodies<'_>,
        component: u32,
        (body, plane_point): (&BodyCylinder, &Point),
        off_body_m: Real,
    ) -> Option<Self> {
        let handle = handle_points(ctx, bodies, component, body, plane_point, off_body_m);
        if handle.len() < 30 {
            return None;
        }
        let raster = HandleRaster::draw(&handle, body.radius_m)?;
        let closed = raster.grown(HANDLE_CLOSE_CELLS);
        let (gw, gh) = (raster.gw, raster.gh);
        let mut outside = vec![false; gw * gh];
        let border: Vec<usize> = (0..gw * gh)
            .filter(|&k| {
                let (i, j) = (k % gw, k / gw);
                (i == 0 || j == 0 || i == gw - 1 || j == gh - 1) && !closed[k]
            })
            .collect();
        raster.flood(&closed, &mut outside, border);
        let encloses = closed.iter().zip(&outside).any(|(c, o)| !c && !o);
        encloses.then_some(HandleEnclosure {
            raster,
            closed,
            outside,
        })
    }
}

/// A handle's material in (height along the body's axis, distance from it along the handle's
/// side): the mesh component's measured points (bridges left out, [`ComponentBodies::material`])
/// farther from the axis than the body's surface by `off_body_m`, on the handle's side and
/// within [`HANDLE_SLAB_M`] of the plane through `plane_point`.
pub(super) fn handle_points(
    ctx: &HoleContext<'_>,
    bodies: &ComponentBodies<'_>,
    component: u32,
    body: &BodyCylinder,
    plane_point: &Point,
    off_body_m: Real,
) -> Vec<(Real, Real)> {
    bodies
        .material(ctx.cloud, component)
        .iter()
        .filter(|p| {
            // The slab, the side, then the distance from the body (a square root): the
            // cheaper tests first, each leaving out much of a body.
            body.in_slab(p, plane_point)
                && (*p - body.centre).dot(&body.toward_band) > 0.0
                && body.off_surface(p) > off_body_m
        })
        .map(|p| body.coords(p))
        .collect()
}

/// What the camera sees through a handle's opening (`hull`, in the body's coordinates, on the
/// plane through `plane_point`): of the measured pixels of the object's box whose rays cross
/// the plane inside it, other than the handle's own material, how many end more than the
/// behind margin past the crossing on the body's outside (its outer wall or the background
/// seen through), and how many do not: before the crossing (something in front of the
/// opening; not the body's own wall, which a body seen obliquely puts in front of part of its
/// handle's opening), or past it inside the body's radius (the inside of a cup seen over its rim:
/// real scan `mosd_test62.pcd`, where a fold on a mug's rim next to its handle once gave a
/// 44 mm "opening" into the mug).
pub(super) fn seen_through_outline(
    ctx: &HoleContext<'_>,
    mesh: &ClusterMesh,
    component: u32,
    body: &BodyCylinder,
    plane_point: &Point,
    hull: &[[Real; 2]],
    off_body_m: Real,
) -> (usize, usize) {
    let w = ctx.cloud.width;
    let n = body.hole_normal;
    let offset_m = n.dot(&(plane_point - Point::origin()));
    let (mut behind, mut front, mut inside) = (0usize, 0usize, 0usize);
    for y in mesh.v0..mesh.v0 + mesh.lh {
        for x in mesh.u0..mesh.u0 + mesh.lw {
            let g = y * w + x;
            if ctx.cloud.is_bridge(g) || !is_finite(&ctx.cloud.point(g)) {
                continue;
            }
            let p = p3(ctx.cloud.point(g));
            let ray = p.coords.normalize();
            let den = n.dot(&ray);
            if den.abs() < 1e-6 {
                continue;
            }
            let t = offset_m / den;
            if t <= 0.0 || !convex_contains(hull, body.coords(&Point::from(ray * t)).into()) {
                continue;
            }
            if mesh.component_of(x, y) == Some(component)
                && body.holds_as_handle(&p, plane_point, off_body_m)
            {
                continue;
            }
            let beyond_m = p.coords.norm() - t;
            if beyond_m < -ctx.opts.behind_margin_m
                && mesh.component_of(x, y) == Some(component)
                && body.off_surface(&p).abs() <= off_body_m
            {
                // The body's own wall in front of the plane: a body seen obliquely hides part
                // of its handle's opening, which says nothing of what lies behind it.
                continue;
            }
            if beyond_m > ctx.opts.behind_margin_m && body.off_surface(&p) < -off_body_m {
                // Inside the body: the opening looks into a cup, not through a handle.
                inside += 1;
            } else if beyond_m > ctx.opts.behind_margin_m {
                behind += 1;
            } else if beyond_m < -ctx.opts.behind_margin_m {
                front += 1;
            }
        }
    }
    (behind, front + inside)
}

impl BodyCylinder {
    /// A point's (height along the axis, distance from it along the handle's side).
    pub(super) fn coords(&self, p: &Point) -> (Real, Real) {
        let d = p - self.centre;
        (d.dot(&self.axis), d.dot(&self.toward_band))
    }

    /// How far a point lies outside the body's surface (radially; negative inside).
    pub(super) fn off_surface(&self, p: &Point) -> Real {
        let d = p - self.centre;
        (d - self.axis * d.dot(&self.axis)).norm() - self.radius_m
    }

    /// Whether a point can be the handle's material: farther out than the body's surface by
    /// `off_body_m` and within [`HANDLE_SLAB_M`] of the handle's plane through `plane_point`.
    pub(super) fn holds_as_handle(&self, p: &Point, plane_point: &Point, off_body_m: Real) -> bool {
        // The slab first: it is cheaper (no square root) and leaves out most of a body.
        self.in_slab(p, plane_point) && self.off_surface(p) > off_body_m
    }

    /// Whether a point lies within [`HANDLE_SLAB_M`] of the handle's plane through
    /// `plane_point`.
    pub(super) fn in_slab(&self, p: &Point, plane_point: &Point) -> bool {
        (p - plane_point).dot(&self.hole_normal).abs() <= HANDLE_SLAB_M
    }
}

/// A handle drawn on a raster of [`HANDLE_CELL_M`] cells over (height along the body's axis,
/// distance from it): `solid` holds the handle's cells and the body's (every cell whose
/// centre is at or inside its radius).
pub(super) struct HandleRaster {
    pub(super) h0: Real,
    pub(super) o0: Real,
    pub(super) gw: usize,
    pub(super) gh: usize,
    pub(super) solid: Vec<bool>,
}

impl HandleRaster {
    /// The raster of `handle` (see [`handle_points`]) beside a body of `radius_m`, padded by
    /// the closing's reach and two cells; `None` past 200,000 cells.
    pub(super) fn draw(handle: &[(Real, Real)], radius_m: Real) -> Option<Self> {
        let cell = HANDLE_CELL_M;
        let pad = (HANDLE_CLOSE_CELLS + 2) as Real * cell;
        let (h_lo, h_hi) = handle
            .iter()
            .fold((Real::MAX, Real::MIN), |(a, b), q| (a.min(q.0), b.max(q.0)));
        let o_hi = handle.iter().fold(Real::MIN, |b, q| b.max(q.1));
        let (h0, o0) = (h_lo - pad, radius_m - pad);
        let gw = ((h_hi + pad - h0) / cell).ceil() as usize + 1;
        let gh = ((o_hi + pad - o0) / cell).ceil() as usize + 1;
        if gw * gh > 200_000 {
            return None;
        }
        let mut raster = HandleRaster {
            h0,
            o0,
            gw,
            gh,
            solid: vec![false; gw * gh],
        };
        for &(h, o) in handle {
            if let Some(k) = raster.cell_of(h, o) {
                raster.solid[k] = true;
            }
        }
        for j in 0..gh {
            if o0 + (j as Real + 0.5) * cell <= radius_m {
                raster.solid[j * gw..(j + 1) * gw].fill(true);
            }
        }
        Some(raster)
    }

    pub(super) fn cell_of(&self, h: Real, o: Real) -> Option<usize> {
        let (i, j) = ((h - self.h0) / HANDLE_CELL_M, (o - self.o0) / HANDLE_CELL_M);
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.gw && (j as usize) < self.gh)
            .then(|| j as usize * self.gw + i as usize)
    }

    /// The centre of cell `k`, (height, distance).
    pub(super) fn centre(&self, k: usize) -> (Real, Real) {
        (
            self.h0 + ((k % self.gw) as Real + 0.5) * HANDLE_CELL_M,
            self.o0 + ((k / self.gw) as Real + 0.5) * HANDLE_CELL_M,
        )
    }

    pub(super) fn neighbours(&self, k: usize) -> [Option<usize>; 4] {
        let (i, j, gw) = (k % self.gw, k / self.gw, self.gw);
        [
            (i > 0).then(|| k - 1),
            (i + 1 < gw).then(|| k + 1),
            (j > 0).then(|| k - gw),
            (j + 1 < self.gh).then(|| k + gw),
        ]
    }

    /// The solid cells grown by `by` cells (a square of side 2 by + 1 about each).
    pub(super) fn grown(&self, by: usize) -> Vec<bool> {
        let (gw, gh) = (self.gw, self.gh);
        let mut out = self.solid.clone();
        for k in (0..gw * gh).filter(|&k| self.solid[k]) {
            let (i, j) = (k % gw, k / gw);
            for jj in j.saturating_sub(by)..=(j + by).min(gh - 1) {
                out[jj * gw + i.saturating_sub(by)..=jj * gw + (i + by).min(gw - 1)].fill(true);
            }
        }
        out
    }

    /// Cells reached from `from` through cells that are not `closed` and not yet `seen`
    /// (marked in `seen` as they are reached).
    pub(super) fn flood(&self, closed: &[bool], seen: &mut [bool], from: Vec<usize>) {
        let mut stack = from;
        for &k in &stack {
            seen[k] = true;
        }
        while let Some(k) = stack.pop() {
            for q in self.neighbours(k).into_iter().flatten() {
                if !closed[q] && !seen[q] {
                    seen[q] = true;
                    stack.push(q);
                }
            }
        }
    }

    /// The empty cells `closed` encloses (not `outside`, the empty cells reached from the
    /// raster's border) that are connected to the cell of `seed`, or to the nearest enclosed
    /// cell within 6 of it (the seed of a loop with nothing inside lies on the bar).
    pub(super) fn enclosed_at(
        &self,
        closed: &[bool],
        outside: &[bool],
        seed: (Real, Real),
    ) -> Option<Vec<bool>> {
        let (gw, gh) = (self.gw, self.gh);
        let k0 = self.cell_of(seed.0, seed.1)?;
        let (i0, j0) = ((k0 % gw) as i64, (k0 / gw) as i64);
        let mut best: Option<(i64, usize)> = None;
        for dj in -6i64..=6 {
            for di in -6i64..=6 {
                let (i, j) = (i0 + di, j0 + dj);
                if i < 0 || j < 0 || i >= gw as i64 || j >= gh as i64 {
                    continue;
                }
                let k = j as usize * gw + i as usize;
                let d2 = di * di + dj * dj;
                if !closed[k] && !outside[k] && best.is_none_or(|b| d2 < b.0) {
                    best = Some((d2, k));
                }
            }
        }
        let start = best?.1;
        // The region grows through enclosed cells only: the outside counts as closed.
        let walls: Vec<bool> = closed.iter().zip(outside).map(|(c, o)| *c || *o).collect();
        let mut region = vec![false; gw * gh];
        self.flood(&walls, &mut region, vec![start]);
        Some(region)
    }
}

/// A handle's whole opening ([`handle_opening`]): its outline on the handle's plane, and how
/// many measured pixels seen through it lie behind the plane and in front of it (past the
/// handle's own material).
pub(super) struct WholeOpening {
    pub(super) outline: Vec<Point>,
    pub(super) behind: usize,
    pub(super) front: usize,
}

/// A handle's whole opening ([`handle_opening`]) as the hole's opening, in its own frame (its
/// outline is the contour; across the plane the cuboid keeps the seen contour's depth): where
/// it is seen through as a loop must be (see `seen_through_verdict`) and is wider than the
/// opening the loop gives (`seen`).
pub(super) fn whole_opening(
    whole: WholeOpening,
    n_hat: Vec3,
    seen: &Opening,
    contour_3d: &[Point],
    o: &HoleOptions,
    plateau_m: Real,
) -> Option<Opening> {
    let measured = whole.behind + whole.front;
    let whole_seen = whole.behind as Real / measured.max(1) as Real;
    if whole.behind < o.min_interior_pixels || whole_seen < o.min_seen_through_fraction {
        return None;
    }
    let outline = whole.outline;
    let (_, _, axes) = principal_axes(&outline)?;
    let long = (axes[2] - n_hat * axes[2].dot(&n_hat)).normalize();
    let short = n_hat.cross(&long);
    let (area_m2, pole, width_m) = measure_outline(&outline, long, short, 0.0, plateau_m);
    if width_m <= seen.width_m || width_m < WHOLE_OPENING_LEAST_WIDTH_M {
        return None;
    }
    let mean = centroid(&outline);
    let frame = [long, short, n_hat];
    let (mut lo, mut hi) = ([Real::MAX; 3], [Real::MIN; 3]);
    for p in outline.iter().chain(contour_3d) {
        for j in 0..3 {
            let v = (p - mean).dot(&frame[j]);
            lo[j] = lo[j].min(v);
            hi[j] = hi[j].max(v);
        }
    }
    let mid: Vec<Real> = (0..3).map(|j| 0.5 * (lo[j] + hi[j])).collect();
    Some(Opening {
        long,
        short,
        contour_3d: outline,
        cuboid_center: mean + long * mid[0] + short * mid[1] + n_hat * mid[2],
        cuboid_extents_m: [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]],
        area_m2,
        pole,
        width_m,
        whole_seen: Some(whole_seen),
    })
}
