//! The point cloud every stage consumes: xyz in metres in the camera optical frame
//! (x right, y down, z forward), optionally organized as a row-major image grid with NaN where
//! the sensor measured nothing, plus optional pinhole intrinsics.
//!
//! This is a data type with validation, not an algorithm. Unorganized clouds are turned into a
//! grid by [`PointCloud::to_organized`] so that every later stage has one code path.

use serde::Serialize;

use super::error::CloudError;
use crate::perception::raster::on_two_threads;

/// Pinhole intrinsics in pixels: `u = fx * x / z + cx`, `v = fy * y / z + cy`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// The Kinect v1 default (640x480): fx = fy = 525, cx = 319.5, cy = 239.5.
    pub const KINECT_V1: Intrinsics = Intrinsics {
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
    };

    /// Checks that everything is finite and in a physical range: focal lengths
    /// [`MIN_FOCAL_PX`]..[`MAX_FOCAL_PX`], the principal point within [`MAX_PRINCIPAL_PX`].
    ///
    /// # Errors
    /// [`CloudError::BadIntrinsics`] naming the offending value.
    pub fn validate(&self) -> Result<(), CloudError> {
        for (name, v) in [
            ("fx", self.fx),
            ("fy", self.fy),
            ("cx", self.cx),
            ("cy", self.cy),
        ] {
            if !v.is_finite() {
                return Err(CloudError::BadIntrinsics(format!("{name} is not finite")));
            }
        }
        if !(MIN_FOCAL_PX..=MAX_FOCAL_PX).contains(&self.fx)
            || !(MIN_FOCAL_PX..=MAX_FOCAL_PX).contains(&self.fy)
        {
            return Err(CloudError::BadIntrinsics(format!(
                "focal lengths must be between {MIN_FOCAL_PX} and {MAX_FOCAL_PX} px, got fx={:.4e} fy={:.4e}",
                self.fx, self.fy
            )));
        }
        if self.cx.abs() > MAX_PRINCIPAL_PX || self.cy.abs() > MAX_PRINCIPAL_PX {
            return Err(CloudError::BadIntrinsics(format!(
                "the principal point must be within {MAX_PRINCIPAL_PX} px of the origin, got cx={:.4e} cy={:.4e}",
                self.cx, self.cy
            )));
        }
        Ok(())
    }

    /// Parses `fx,fy,cx,cy`.
    ///
    /// # Errors
    /// Wrong count, unparsable or invalid values.
    pub fn parse(text: &str) -> Result<Intrinsics, CloudError> {
        let v: Vec<f64> = text
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| CloudError::BadIntrinsics(format!("cannot parse {text:?}")))?;
        if v.len() != 4 {
            return Err(CloudError::BadIntrinsics(format!(
                "need 4 numbers fx,fy,cx,cy, got {}",
                v.len()
            )));
        }
        let k = Intrinsics {
            fx: v[0],
            fy: v[1],
            cx: v[2],
            cy: v[3],
        };
        k.validate()?;
        Ok(k)
    }
}

/// Focal lengths a depth camera can have, pixels (a fish-eye of a few pixels' width to a
/// telephoto on a 100-megapixel sensor).
pub const MIN_FOCAL_PX: f64 = 1.0;
pub const MAX_FOCAL_PX: f64 = 1.0e5;
/// Largest principal-point coordinate, pixels.
pub const MAX_PRINCIPAL_PX: f64 = 1.0e5;

/// Default upper bound on the number of points a reader accepts (about 4x a 1280x960 cloud).
pub const DEFAULT_MAX_POINTS: usize = 5_000_000;

/// A point cloud in the camera optical frame, metres.
#[derive(Debug, Clone, PartialEq)]
pub struct PointCloud {
    /// Points, NaN for missing measurements. Row-major when organized.
    pub points: Vec<[f32; 3]>,
    /// Grid width in pixels when organized (`width * height == points.len()`).
    pub width: usize,
    /// Grid height in pixels; 1 for unorganized clouds.
    pub height: usize,
    /// Pinhole intrinsics when known.
    pub intrinsics: Option<Intrinsics>,
}

/// True when all three coordinates are finite.
#[inline]
pub fn is_finite(p: &[f32; 3]) -> bool {
    p[0].is_finite() && p[1].is_finite() && p[2].is_finite()
}

impl PointCloud {
    /// An unorganized cloud.
    pub fn unorganized(points: Vec<[f32; 3]>) -> Self {
        let n = points.len();
        PointCloud {
            points,
            width: n,
            height: 1,
            intrinsics: None,
        }
    }

    /// True when the cloud is an image grid with more than one row.
    pub fn is_organized(&self) -> bool {
        self.height > 1 && self.width * self.height == self.points.len()
    }

    /// Number of points with finite x, y, z.
    pub fn finite_count(&self) -> usize {
        self.points.iter().filter(|p| is_finite(p)).count()
    }

    /// Checks the invariants every stage relies on: sizes agree, at least one finite point,
    /// no infinite values, within `max_points`. Returns the number of finite points.
    ///
    /// # Errors
    /// [`CloudError`] naming the violated rule.
    pub fn validate(&self, max_points: usize) -> Result<usize, CloudError> {
        self.validate_shape(max_points)?;
        self.validate_values()
    }

    /// The cheap part of [`PointCloud::validate`]: sizes, limit and intrinsics, no pass over
    /// the points.
    ///
    /// # Errors
    /// [`CloudError`] naming the violated rule.
    pub fn validate_shape(&self, max_points: usize) -> Result<(), CloudError> {
        if self.points.is_empty() {
            return Err(CloudError::Empty);
        }
        if self.points.len() > max_points {
            return Err(CloudError::TooManyPoints {
                points: self.points.len(),
                limit: max_points,
            });
        }
        if self.width * self.height != self.points.len() {
            return Err(CloudError::SizeMismatch {
                width: self.width,
                height: self.height,
                points: self.points.len(),
            });
        }
        if let Some(k) = &self.intrinsics {
            k.validate()?;
        }
        Ok(())
    }

    /// The per-point part of [`PointCloud::validate`]: no infinite coordinate and at least one
    /// finite point. Returns the number of finite points.
    ///
    /// # Errors
    /// [`CloudError::InfiniteValue`] or [`CloudError::AllNan`].
    pub fn validate_values(&self) -> Result<usize, CloudError> {
        // NaN marks a missing point; an infinite coordinate is an error. One pass on the bit
        // patterns (exponent all ones: NaN or infinity; mantissa zero too: infinity), which the
        // compiler vectorizes.
        const EXP: u32 = 0x7F80_0000;
        let mut finite = 0usize;
        let mut infinite = 0u32;
        for p in &self.points {
            let a = p[0].to_bits() & 0x7FFF_FFFF;
            let b = p[1].to_bits() & 0x7FFF_FFFF;
            let c = p[2].to_bits() & 0x7FFF_FFFF;
            finite += (a.max(b).max(c) < EXP) as usize;
            infinite |= ((a == EXP) | (b == EXP) | (c == EXP)) as u32;
        }
        let any_infinite = infinite != 0;
        if any_infinite
            && let Some(i) = self
                .points
                .iter()
                .position(|p| p.iter().any(|v| v.is_infinite()))
        {
            return Err(CloudError::InfiniteValue { index: i });
        }
        if finite == 0 {
            return Err(CloudError::AllNan);
        }
        Ok(finite)
    }

    /// Intrinsics to use: the given ones, else fitted to an organized grid by least squares
    /// (`u ~ x/z`, `v ~ y/z`), else `None`.
    pub fn effective_intrinsics(&self) -> Option<Intrinsics> {
        if let Some(k) = self.intrinsics {
            return Some(k);
        }
        if !self.is_organized() {
            return None;
        }
        fit_intrinsics(self)
    }

    /// [`PointCloud::validate_values`], then [`PointCloud::to_organized`]: the same errors in
    /// the same order, with one pass over the points where the fast path applies (it checks
    /// the values as it projects them).
    pub fn validated_to_organized(&self, max_points: usize) -> Result<PointCloud, CloudError> {
        if !self.is_organized()
            && let Some(k) = self.intrinsics
            && let Some((c, infinite)) = self.organize_in_view(k, max_points)
        {
            if infinite {
                self.validate_values()?;
            }
            return Ok(c);
        }
        self.validate_values()?;
        self.to_organized(max_points)
    }

    /// Returns an organized version of the cloud. Organized clouds are returned as they are
    /// (with intrinsics filled in when they can be fitted). Unorganized clouds are projected
    /// through `intrinsics` (or a virtual camera whose pixel pitch matches the cloud's median
    /// angular point spacing) into a z-buffer, keeping the nearest point per pixel.
    ///
    /// # Errors
    /// [`CloudError::NothingInFront`] when no finite point has z > 0, or
    /// [`CloudError::GridTooLarge`] when the virtual grid would exceed `max_points` pixels.
    pub fn to_organized(&self, max_points: usize) -> Result<PointCloud, CloudError> {
        if self.is_organized() {
            let mut c = self.clone();
            c.intrinsics = self.effective_intrinsics();
            return Ok(c);
        }
        if let Some(k) = self.intrinsics
            && let Some((c, _)) = self.organize_in_view(k, max_points)
        {
            return Ok(c);
        }
        let front: Vec<[f32; 3]> = self
            .points
            .iter()
            .copied()
            .filter(|p| is_finite(p) && p[2] > 1e-3)
            .collect();
        if front.is_empty() {
            return Err(CloudError::NothingInFront);
        }
        let (mut umin, mut umax, mut vmin, mut vmax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for p in &front {
            let u = p[0] as f64 / p[2] as f64;
            let v = p[1] as f64 / p[2] as f64;
            umin = umin.min(u);
            umax = umax.max(u);
            vmin = vmin.min(v);
            vmax = vmax.max(v);
        }
        let k = match self.intrinsics {
            Some(k) => k,
            None => {
                let pitch = median_angular_spacing(&front).max(1e-5);
                let f = 1.0 / pitch;
                Intrinsics {
                    fx: f,
                    fy: f,
                    cx: -umin * f + 0.5,
                    cy: -vmin * f + 0.5,
                }
            }
        };
        // The grid starts at the first pixel a point rounds to (or at 0): a point on column 0
        // computed a hair left of it does not add a column of nothing.
        let u0 = (umin * k.fx + k.cx + 0.5).floor().min(0.0);
        let v0 = (vmin * k.fy + k.cy + 0.5).floor().min(0.0);
        // ... and ends at the last pixel a point rounds to.
        let u1 = (umax * k.fx + k.cx + 0.5).floor();
        let v1 = (vmax * k.fy + k.cy + 0.5).floor();
        let width = (u1 - u0 + 1.0).max(1.0);
        let height = (v1 - v0 + 1.0).max(2.0);
        if width * height > max_points as f64 {
            return Err(CloudError::GridTooLarge {
                points: self.points.len(),
                width: width.min(1e15) as u64,
                height: height.min(1e15) as u64,
                limit: max_points,
            });
        }
        let (width, height) = (width as usize, height as usize);
        let mut grid = vec![[f32::NAN; 3]; width * height];
        for p in &front {
            // Rounded half up by truncation: a libm `round` call per coordinate cost as much as
            // the rest of the pass.
            let u = p[0] as f64 / p[2] as f64 * k.fx + k.cx - u0 + 0.5;
            let v = p[1] as f64 / p[2] as f64 * k.fy + k.cy - v0 + 0.5;
            if u < 0.0 || v < 0.0 || u >= width as f64 || v >= height as f64 {
                continue;
            }
            let cell = &mut grid[v as usize * width + u as usize];
            if !is_finite(cell) || cell[2] > p[2] {
                *cell = *p;
            }
        }
        Ok(PointCloud {
            points: grid,
            width,
            height,
            intrinsics: Some(Intrinsics {
                fx: k.fx,
                fy: k.fy,
                cx: k.cx - u0,
                cy: k.cy - v0,
            }),
        })
    }
}

impl PointCloud {
    /// [`PointCloud::to_organized`] in one pass for the usual case: an unorganized cloud from a
    /// camera with these intrinsics, every point in front of it rounding to a pixel at or right
    /// of column 0 and at or below row 0, inside the image the intrinsics describe (2 cx + 1
    /// by 2 cy + 1 pixels). The grid is then the one the general path builds (its
    /// width and height reach the farthest point's pixel), without the copy of the points in
    /// front and the pass for the bounds. `None` when a point falls outside (the general path
    /// then sizes the grid to the points) or the image would exceed `max_points`.
    /// With the grid, whether any coordinate was infinite (the pass sees every value, so a
    /// caller that validates need not make a pass of its own when none was).
    fn organize_in_view(&self, k: Intrinsics, max_points: usize) -> Option<(PointCloud, bool)> {
        let w0 = (2.0 * k.cx + 1.0).ceil() as usize;
        let h0 = (2.0 * k.cy + 1.0).ceil() as usize;
        if !(1..=1 << 15).contains(&w0) || !(1..=1 << 15).contains(&h0) || w0 * h0 > max_points {
            return None;
        }
        // Two passes, each on two threads for large clouds. First the cell of every point
        // (or none), from pixel coordinates in f32 (about 1e-4 pixel at 640 columns: a point
        // lands on another pixel than the general path's f64 puts it only within that of a
        // pixel's edge), without branches, so that the compiler vectorizes it. Then the points
        // written to their cells, the nearest kept; each thread writes one half of the grid.
        let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
        let view = ViewProjection {
            f: [fx, fy],
            c: [cx + 0.5, cy + 0.5],
            limit: [w0 as f32, h0 as f32],
            width: w0 as u32,
        };
        let n = self.points.len();
        let mut cells = vec![NO_CELL; n];
        let parallel = n >= 100_000;
        let half = if parallel { n / 2 } else { n };
        let (pts_a, pts_b) = self.points.split_at(half);
        let stats = {
            let (cells_a, cells_b) = cells.split_at_mut(half);
            if parallel {
                let (a, b) =
                    on_two_threads(|| view.cells(pts_a, cells_a), || view.cells(pts_b, cells_b));
                a.merge(b)
            } else {
                view.cells(pts_a, cells_a)
            }
        };
        if stats.outside || stats.in_front == 0 {
            return None;
        }
        let mut grid = vec![[f32::NAN; 3]; w0 * h0];
        let split = if parallel { (h0 / 2) * w0 } else { w0 * h0 };
        {
            let (grid_a, grid_b) = grid.split_at_mut(split);
            let cells = &cells;
            if parallel {
                on_two_threads(
                    || scatter_nearest(&self.points, cells, grid_a, 0),
                    || scatter_nearest(&self.points, cells, grid_b, split as u32),
                );
            } else {
                scatter_nearest(&self.points, cells, grid_a, 0);
            }
        }
        let (u_max, v_max, infinite) = (stats.u_max, stats.v_max, stats.infinite);
        // The general path's size: from column and row 0 to the farthest point's pixel.
        let width = u_max as usize + 1;
        let height = (v_max as usize + 1).max(2);
        if width > w0 || height > h0 {
            return None;
        }
        let points = if width == w0 {
            grid.truncate(width * height);
            grid
        } else {
            let mut out = Vec::with_capacity(width * height);
            for row in grid.chunks_exact(w0).take(height) {
                out.extend_from_slice(&row[..width]);
            }
            out
        };
        Some((
            PointCloud {
                points,
                width,
                height,
                intrinsics: Some(k),
            },
            infinite,
        ))
    }
}

/// No cell: the point is not in front of the camera.
const NO_CELL: u32 = u32::MAX;

/// The pinhole projection of [`PointCloud::organize_in_view`], in f32, with the image bounds.
#[derive(Clone, Copy)]
struct ViewProjection {
    f: [f32; 2],
    /// The principal point plus half a pixel (rounding half up by truncation).
    c: [f32; 2],
    limit: [f32; 2],
    width: u32,
}

/// What the cell pass saw: the farthest column and row, the points in front, whether any was
/// outside the image, whether any coordinate was infinite.
#[derive(Clone, Copy)]
struct ViewStats {
    u_max: u32,
    v_max: u32,
    in_front: usize,
    outside: bool,
    infinite: bool,
}

impl ViewStats {
    fn merge(self, o: ViewStats) -> ViewStats {
        ViewStats {
            u_max: self.u_max.max(o.u_max),
            v_max: self.v_max.max(o.v_max),
            in_front: self.in_front + o.in_front,
            outside: self.outside | o.outside,
            infinite: self.infinite | o.infinite,
        }
    }
}

impl ViewProjection {
    /// The cell (row-major pixel index) of each point, [`NO_CELL`] for a point not in front.
    fn cells(&self, points: &[[f32; 3]], cells: &mut [u32]) -> ViewStats {
        const EXP: u32 = 0x7F80_0000;
        let (mut u_max, mut v_max) = (0u32, 0u32);
        let (mut in_front, mut outside, mut infinite) = (0usize, 0u32, 0u32);
        for (cell, p) in cells.iter_mut().zip(points) {
            let bits = p.map(|c| c.to_bits() & 0x7FFF_FFFF);
            infinite |= u32::from((bits[0] == EXP) | (bits[1] == EXP) | (bits[2] == EXP));
            // In front: finite, and z beyond a millimetre (a NaN z fails the comparison).
            let front = (bits[0] < EXP) & (bits[1] < EXP) & (bits[2] < EXP) & (p[2] > 1e-3);
            let inv_z = 1.0 / p[2];
            let u = p[0] * inv_z * self.f[0] + self.c[0];
            let v = p[1] * inv_z * self.f[1] + self.c[1];
            let inside = (u >= 0.0) & (v >= 0.0) & (u < self.limit[0]) & (v < self.limit[1]);
            outside |= u32::from(front & !inside);
            let keep = front & inside;
            let (u, v) = if keep { (u, v) } else { (0.0, 0.0) };
            // SAFETY: `u` and `v` are 0 or a coordinate checked above to lie in [0, limit)
            // with limit <= 2^15 (`inside`, which NaN fails), so both are finite and fit an
            // i32. The unchecked conversion lets the pass vectorize: `as` saturates one lane
            // at a time, and took a third of the pass.
            let (ui, vi) = unsafe {
                (
                    u.to_int_unchecked::<i32>() as u32,
                    v.to_int_unchecked::<i32>() as u32,
                )
            };
            u_max = u_max.max(ui);
            v_max = v_max.max(vi);
            in_front += usize::from(keep);
            *cell = if keep { vi * self.width + ui } else { NO_CELL };
        }
        ViewStats {
            u_max,
            v_max,
            in_front,
            outside: outside != 0,
            infinite: infinite != 0,
        }
    }
}

/// Writes each point whose cell falls in `grid` (the cells from `first` on) there, the nearest
/// (smallest z) of those sharing a cell kept.
fn scatter_nearest(points: &[[f32; 3]], cells: &[u32], grid: &mut [[f32; 3]], first: u32) {
    let end = first as usize + grid.len();
    for (&c, p) in cells.iter().zip(points) {
        if c >= first && (c as usize) < end {
            let cell = &mut grid[(c - first) as usize];
            // Empty cells hold NaN: their z is not less than or equal to anything.
            if cell[2].is_nan() || cell[2] > p[2] {
                *cell = *p;
            }
        }
    }
}

/// Least-squares fit of `u = fx * x/z + cx` over the finite points of an organized grid.
fn fit_intrinsics(cloud: &PointCloud) -> Option<Intrinsics> {
    let (mut su, mut sa, mut saa, mut sau, mut nu) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut sv, mut sb, mut sbb, mut sbv) = (0.0, 0.0, 0.0, 0.0);
    let step = (cloud.points.len() / 1_500).max(1);
    for i in (0..cloud.points.len()).step_by(step) {
        let p = &cloud.points[i];
        if !is_finite(p) || p[2] <= 0.0 {
            continue;
        }
        let u = (i % cloud.width) as f64;
        let v = (i / cloud.width) as f64;
        let a = p[0] as f64 / p[2] as f64;
        let b = p[1] as f64 / p[2] as f64;
        su += u;
        sa += a;
        saa += a * a;
        sau += a * u;
        sv += v;
        sb += b;
        sbb += b * b;
        sbv += b * v;
        nu += 1.0;
    }
    if nu < 10.0 {
        return None;
    }
    let den_a = nu * saa - sa * sa;
    let den_b = nu * sbb - sb * sb;
    if den_a.abs() < 1e-12 || den_b.abs() < 1e-12 {
        return None;
    }
    let fx = (nu * sau - sa * su) / den_a;
    let cx = (su - fx * sa) / nu;
    let fy = (nu * sbv - sb * sv) / den_b;
    let cy = (sv - fy * sb) / nu;
    let k = Intrinsics { fx, fy, cx, cy };
    k.validate().ok().map(|_| k)
}

/// Median angular distance (radians on the image plane z = 1) from a sample of points to their
/// nearest neighbour, using a hash grid on the normalised image coordinates.
fn median_angular_spacing(points: &[[f32; 3]]) -> f64 {
    let uv: Vec<(f64, f64)> = points
        .iter()
        .map(|p| (p[0] as f64 / p[2] as f64, p[1] as f64 / p[2] as f64))
        .collect();
    let (mut umin, mut umax, mut vmin, mut vmax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(u, v) in &uv {
        umin = umin.min(u);
        umax = umax.max(u);
        vmin = vmin.min(v);
        vmax = vmax.max(v);
    }
    let area = ((umax - umin) * (vmax - vmin)).max(1e-12);
    // A cell size that puts a few points in each cell if the cloud filled its bounding box;
    // the cells are a dense array filled by a counting sort (no hashing).
    let cell = (area / uv.len() as f64 * 4.0).sqrt().max(1e-7);
    let nx = (((umax - umin) / cell).floor() as usize + 1).min(1 << 16);
    let ny = (((vmax - vmin) / cell).floor() as usize + 1).min(1 << 16);
    let cell_of = |u: f64, v: f64| -> (usize, usize) {
        (
            (((u - umin) / cell) as usize).min(nx - 1),
            (((v - vmin) / cell) as usize).min(ny - 1),
        )
    };
    let mut start = vec![0u32; nx * ny + 1];
    for &(u, v) in &uv {
        let (cx, cy) = cell_of(u, v);
        start[cy * nx + cx + 1] += 1;
    }
    for i in 1..start.len() {
        start[i] += start[i - 1];
    }
    let mut fill = start.clone();
    let mut order = vec![0u32; uv.len()];
    for (i, &(u, v)) in uv.iter().enumerate() {
        let (cx, cy) = cell_of(u, v);
        let c = cy * nx + cx;
        order[fill[c] as usize] = i as u32;
        fill[c] += 1;
    }
    let step = (uv.len() / 2000).max(1);
    let mut d: Vec<f64> = Vec::new();
    for i in (0..uv.len()).step_by(step) {
        let (u, v) = uv[i];
        let (cx, cy) = cell_of(u, v);
        let mut best = f64::MAX;
        for gy in cy.saturating_sub(1)..=(cy + 1).min(ny - 1) {
            for gx in cx.saturating_sub(1)..=(cx + 1).min(nx - 1) {
                let c = gy * nx + gx;
                for &j in &order[start[c] as usize..start[c + 1] as usize] {
                    let j = j as usize;
                    if j != i {
                        let dd = (uv[j].0 - u).hypot(uv[j].1 - v);
                        if dd > 0.0 && dd < best {
                            best = dd;
                        }
                    }
                }
            }
        }
        if best < f64::MAX {
            d.push(best);
        }
    }
    if d.is_empty() {
        return cell;
    }
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(k: Intrinsics, w: usize, h: usize, z: f32) -> PointCloud {
        let mut pts = Vec::new();
        for v in 0..h {
            for u in 0..w {
                let x = (u as f64 - k.cx) / k.fx * z as f64;
                let y = (v as f64 - k.cy) / k.fy * z as f64;
                pts.push([x as f32, y as f32, z]);
            }
        }
        PointCloud {
            points: pts,
            width: w,
            height: h,
            intrinsics: None,
        }
    }

    #[test]
    fn intrinsics_are_fitted_from_an_organized_grid() {
        let k = Intrinsics {
            fx: 600.0,
            fy: 590.0,
            cx: 30.0,
            cy: 20.0,
        };
        let c = grid(k, 64, 48, 1.0);
        let f = c.effective_intrinsics().unwrap();
        assert!(
            (f.fx - 600.0).abs() < 0.1 && (f.cy - 20.0).abs() < 0.1,
            "{f:?}"
        );
    }

    #[test]
    fn validation_names_the_problem() {
        let mut c = PointCloud::unorganized(vec![[f32::NAN; 3]; 4]);
        assert_eq!(c.validate(10), Err(CloudError::AllNan));
        c.points[0] = [0.0, 0.0, 1.0];
        assert_eq!(c.validate(10), Ok(1));
        c.points[0] = [f32::NAN; 3];
        c.points[1] = [0.0, f32::INFINITY, 1.0];
        assert_eq!(c.validate(10), Err(CloudError::InfiniteValue { index: 1 }));
        assert!(matches!(
            c.validate(2),
            Err(CloudError::TooManyPoints { limit: 2, .. })
        ));
        assert_eq!(
            PointCloud::unorganized(vec![]).validate(10),
            Err(CloudError::Empty)
        );
    }

    /// The one-pass path (values checked while projecting) answers as validating first and
    /// organizing after does, on a small cloud and on one large enough for two threads.
    #[test]
    fn organizing_in_one_pass_gives_the_errors_of_validating_first() {
        let k = Intrinsics::KINECT_V1;
        for (w, h) in [(40, 30), (640, 480)] {
            let mut u = PointCloud::unorganized(grid(k, w, h, 1.0).points);
            u.intrinsics = Some(k);
            let both = |c: &PointCloud| {
                let one = c.validated_to_organized(usize::MAX);
                let two = c.validate_values().and_then(|_| c.to_organized(usize::MAX));
                assert_eq!(one.as_ref().err(), two.as_ref().err());
                if let (Ok(a), Ok(b)) = (&one, &two) {
                    assert_eq!((a.width, a.height), (b.width, b.height));
                    let same = |p: &[f32; 3], q: &[f32; 3]| {
                        p == q || (p.iter().all(|v| v.is_nan()) && q.iter().all(|v| v.is_nan()))
                    };
                    assert!(a.points.iter().zip(&b.points).all(|(p, q)| same(p, q)));
                }
                one.err()
            };
            assert_eq!(both(&u), None);
            // An infinite coordinate late in the cloud (in the second thread's half).
            let last = u.points.len() - 3;
            u.points[last][0] = f32::NEG_INFINITY;
            assert_eq!(both(&u), Some(CloudError::InfiniteValue { index: last }));
            // Every point missing.
            u.points.iter_mut().for_each(|p| *p = [f32::NAN; 3]);
            assert_eq!(both(&u), Some(CloudError::AllNan));
            // Every point behind the camera.
            u.points.iter_mut().for_each(|p| *p = [0.0, 0.0, -1.0]);
            assert_eq!(both(&u), Some(CloudError::NothingInFront));
        }
    }

    #[test]
    fn unorganized_cloud_is_rasterized_back_to_its_grid() {
        let k = Intrinsics::KINECT_V1;
        let c = grid(k, 40, 30, 1.0);
        let mut u = PointCloud::unorganized(c.points.clone());
        u.intrinsics = Some(k);
        let o = u.to_organized(1_000_000).unwrap();
        assert_eq!(o.finite_count(), 40 * 30);
        // Without intrinsics the virtual camera's pitch matches the point spacing.
        let u2 = PointCloud::unorganized(c.points);
        let o2 = u2.to_organized(1_000_000).unwrap();
        let f = o2.intrinsics.unwrap().fx;
        assert!((f - 525.0).abs() < 5.0, "{f}");
        assert!(o2.finite_count() > 40 * 30 * 9 / 10);
    }

    /// A rendered 640x480 scene with its missing depth dropped, organized again through the
    /// camera's intrinsics (the one-pass path), and with one point moved out of the image (the
    /// general path): every point back at its pixel, the grid from pixel 0 to the last row
    /// holding a point, and no spurious column where a point on column 0 computes a hair left.
    #[test]
    #[cfg(feature = "harness")]
    fn an_unorganized_scene_goes_back_to_its_pixels_by_either_path() {
        let scene = crate::synth::scene::generate(1000);
        let organized = scene.render(1000);
        let k = Intrinsics::KINECT_V1;
        let last_row = (0..organized.height)
            .rev()
            .find(|&v| (0..organized.width).any(|u| is_finite(&organized.points[v * 640 + u])))
            .unwrap();
        let mut unorganized =
            PointCloud::unorganized(organized.points.iter().copied().filter(is_finite).collect());
        unorganized.intrinsics = Some(k);
        let fast = unorganized.to_organized(usize::MAX).unwrap();
        assert_eq!((fast.width, fast.height), (640, last_row + 1));
        let same = |a: &[f32; 3], b: &[f32; 3]| a == b || (!is_finite(a) && !is_finite(b));
        let moved = (0..fast.points.len())
            .filter(|&i| !same(&fast.points[i], &organized.points[i]))
            .count();
        assert_eq!(moved, 0);
        // One point far left of the image: the general path, a grid that reaches it.
        let mut wide = unorganized.clone();
        wide.points.push([-2.0, 0.0, 1.0]);
        let general = wide.to_organized(usize::MAX).unwrap();
        // Its principal point moves right by the columns added on the left (the point at -730.5
        // rounds half up to column -730).
        let shift = (general.intrinsics.unwrap().cx - k.cx) as usize;
        assert_eq!((shift, general.width), (730, 730 + 640));
        for v in 0..=last_row {
            for u in 0..640 {
                let (a, b) = (
                    &general.points[v * general.width + u + shift],
                    &organized.points[v * 640 + u],
                );
                assert!(same(a, b), "pixel ({u}, {v}): {a:?} against {b:?}");
            }
        }
    }
}
