//! Missing depth that is an object's own material nearer than the sensor's minimum range (a
//! mug's body in front of its handle when the camera is near 0.8 m): found from the pixels
//! measured just beyond the range, filled as guessed points, and joined to the groups it
//! touches. In stages: the window, the seeds, the breadth-first fill, the filled regions with
//! the groups each touches, and the merged groups.

use std::collections::{HashMap, VecDeque};

use crate::geometry::Real;
use crate::perception::cloud::{Intrinsics, PointCloud, is_finite};
use crate::perception::gaps::shadow::projector_shadows;
use crate::perception::gaps::{GapOptions, ObjectGroup};
use crate::perception::grid::Grid;
use crate::perception::plane::Plane;
use crate::perception::raster::{UnionFind, Window, pixel_uv};

/// The 4-neighbours a fill grows through.
const N4: [(isize, isize); 4] = [(1, 0), (-1, 0), (0, 1), (0, -1)];

/// Fills missing depth that is material nearer than the sensor's minimum range, and groups the
/// clusters that this material joins.
///
/// A surface that comes closer than the minimum range drops out of the image where it crosses
/// the range: missing depth next to an above-table pixel measured just beyond the minimum range
/// is more of that object (a mug's body in front of its handle), not something seen past it.
/// Missing pixels within `near_range_fill_px` of such seeds (through missing depth only) are
/// filled as bridge pixels at the depth of the nearest seed, back-projected through the
/// intrinsics; the groups each connected filled region touches are merged into one, with the
/// region's pixels, so that a hole bounded partly by that material is closed. A region that
/// touches no group is left empty. Measured pixels are never changed, so whatever is seen
/// through a hole stays open. Missing pixels explained as the projector's shadow are not filled
/// (the table in a handle's shadow is what is seen through it). When more than 0.1 % of the
/// window searched (the groups' bounding box grown by the fill distance) is measured nearer
/// than the range, the sensor is not the one the range describes and nothing is filled.
pub fn fill_near_range(
    cloud: &mut Grid<'_>,
    groups: Vec<ObjectGroup>,
    label: &mut [u32],
    plane: &Plane,
    heights_m: [Real; 2],
    k: &Intrinsics,
    opts: &GapOptions,
) -> Vec<ObjectGroup> {
    // Seeds are object pixels measured just beyond the minimum range: when no group comes that
    // near, there is nothing to fill and the window is not even scanned.
    let near_m = opts.min_range_m + opts.near_range_margin_m;
    if opts.min_range_m <= 0.0
        || opts.near_range_fill_px == 0
        || groups.iter().all(|g| g.nearest_m >= near_m)
    {
        return groups;
    }
    let raw = cloud.cloud();
    // Work in the groups' bounding box grown by the fill distance: a filled region must touch
    // a group.
    let pad = opts.near_range_fill_px.min(u16::MAX as usize - 1);
    let win = Window::around(
        groups.iter().map(|g| g.pixel_bbox),
        pad,
        cloud.width,
        cloud.height,
    );
    let Some(seeds) = seeds(raw, &win, plane, heights_m, opts) else {
        return groups;
    };
    let shadow = projector_shadows(raw, k.fx * opts.projector_baseline_m, win.bounds());
    let fillable = |l: usize| {
        let g = win.global(l);
        !shadow[l] && label[g] == u32::MAX && !is_finite(&cloud.point(g))
    };
    let Some(fill) = breadth_first_fill(raw, &win, &seeds, pad, fillable) else {
        return groups;
    };
    let (regions, sets) = regions_touching(&win, &fill.dist, &groups, label);
    if regions.is_empty() {
        return groups;
    }
    let filled = Filled {
        win,
        fill,
        regions,
        sets,
    };
    merge_groups(cloud, groups, label, k, filled)
}

/// Above-table pixels measured just beyond the minimum range (local indices); `None` when
/// there are none, or when more than 0.1 % of the window is measured nearer than the range
/// (the sensor is not the one the range describes).
fn seeds(
    raw: &PointCloud,
    win: &Window,
    plane: &Plane,
    heights_m: [Real; 2],
    opts: &GapOptions,
) -> Option<Vec<usize>> {
    let near = (opts.min_range_m + opts.near_range_margin_m) as f32;
    let too_near = (opts.min_range_m - 0.01) as f32;
    let (mut finite, mut nearer) = (0usize, 0usize);
    let mut seeds = Vec::new();
    for v in 0..win.height {
        let row = &raw.points[(win.v0 + v) * win.image_width + win.u0..][..win.width];
        for (u, p) in row.iter().enumerate() {
            if !is_finite(p) {
                continue;
            }
            finite += 1;
            if p[2] < near {
                nearer += (p[2] < too_near) as usize;
                let ht = plane.height(p);
                if ht >= heights_m[0] && ht <= heights_m[1] {
                    seeds.push(v * win.width + u);
                }
            }
        }
    }
    (!seeds.is_empty() && nearer * 1000 <= finite).then_some(seeds)
}

/// The filled pixels (local indices): steps from the nearest seed (`u16::MAX`: not filled),
/// and the depth each takes (its seed's).
struct Fill {
    dist: Vec<u16>,
    z: Vec<f32>,
}

/// Multi-source breadth-first search from the seeds over fillable pixels, up to `pad` steps;
/// `None` when no seed has a fillable neighbour.
fn breadth_first_fill(
    raw: &PointCloud,
    win: &Window,
    seeds: &[usize],
    pad: usize,
    fillable: impl Fn(usize) -> bool,
) -> Option<Fill> {
    let mut z = vec![f32::NAN; win.pixels()];
    let mut dist = vec![u16::MAX; win.pixels()];
    let mut queue = VecDeque::new();
    for &l in seeds {
        for d in N4 {
            if let Some(m) = win.step(l, d)
                && dist[m] == u16::MAX
                && fillable(m)
            {
                dist[m] = 1;
                z[m] = raw.points[win.global(l)][2];
                queue.push_back(m);
            }
        }
    }
    if queue.is_empty() {
        return None;
    }
    while let Some(l) = queue.pop_front() {
        if dist[l] as usize >= pad {
            continue;
        }
        for d in N4 {
            if let Some(m) = win.step(l, d)
                && dist[m] == u16::MAX
                && fillable(m)
            {
                dist[m] = dist[l] + 1;
                z[m] = z[l];
                queue.push_back(m);
            }
        }
    }
    Some(Fill { dist, z })
}

/// A filled region (its local pixels) and the first group it touches.
type Region = (Vec<usize>, usize);

/// The connected filled regions that touch a group (regions grow through 4-neighbours, groups
/// touch through all 8), and the groups each region joins (union-find over group indices).
fn regions_touching(
    win: &Window,
    dist: &[u16],
    groups: &[ObjectGroup],
    label: &[u32],
) -> (Vec<Region>, UnionFind) {
    let mut group_of_cluster = HashMap::new();
    for (gi, g) in groups.iter().enumerate() {
        for &c in &g.cluster_ids {
            group_of_cluster.insert(c as u32, gi);
        }
    }
    let mut sets = UnionFind::new(groups.len());
    let mut in_region = vec![false; win.pixels()];
    let mut regions: Vec<Region> = Vec::new();
    for s in 0..win.pixels() {
        if dist[s] == u16::MAX || in_region[s] {
            continue;
        }
        let mut pixels = vec![s];
        in_region[s] = true;
        let mut touched: Option<usize> = None;
        let mut next = 0;
        while next < pixels.len() {
            let l = pixels[next];
            next += 1;
            for &(du, dv) in &crate::perception::mesh2d::DIRS {
                let Some(m) = win.step(l, (du as isize, dv as isize)) else {
                    continue;
                };
                if dist[m] != u16::MAX {
                    if !in_region[m] && (du == 0 || dv == 0) {
                        in_region[m] = true;
                        pixels.push(m);
                    }
                } else if let Some(&g) = group_of_cluster.get(&label[win.global(m)]) {
                    if let Some(t) = touched {
                        sets.union(t as u32, g as u32);
                    } else {
                        touched = Some(g);
                    }
                }
            }
        }
        if let Some(g) = touched {
            regions.push((pixels, g));
        }
    }
    (regions, sets)
}

/// What the fill found: its window, the filled pixels, the regions that touch a group, and the
/// groups they join.
struct Filled {
    win: Window,
    fill: Fill,
    regions: Vec<Region>,
    sets: UnionFind,
}

/// Merges the groups that a region joins and adds each region's pixels to its group as guessed
/// points back-projected at their fill depth; measured points first, bridges after (the
/// layout [`ObjectGroup`] documents).
fn merge_groups(
    cloud: &mut Grid<'_>,
    groups: Vec<ObjectGroup>,
    label: &mut [u32],
    k: &Intrinsics,
    filled: Filled,
) -> Vec<ObjectGroup> {
    let Filled {
        win,
        fill,
        regions,
        mut sets,
    } = filled;
    let w = win.image_width;
    let roots: Vec<usize> = (0..groups.len())
        .map(|g| sets.find(g as u32) as usize)
        .collect();
    let mut slot = vec![usize::MAX; groups.len()];
    let mut parts: Vec<(ObjectGroup, Vec<u32>)> = Vec::new();
    for (gi, g) in groups.into_iter().enumerate() {
        let r = roots[gi];
        if slot[r] == usize::MAX {
            slot[r] = parts.len();
            parts.push((
                ObjectGroup {
                    cluster_ids: Vec::new(),
                    indices: Vec::new(),
                    pixel_bbox: g.pixel_bbox,
                    bridges: 0,
                    nearest_m: g.nearest_m,
                },
                Vec::new(),
            ));
        }
        let (o, bridges) = &mut parts[slot[r]];
        let measured = g.indices.len() - g.bridges;
        o.indices.extend_from_slice(&g.indices[..measured]);
        bridges.extend_from_slice(&g.indices[measured..]);
        o.cluster_ids.extend_from_slice(&g.cluster_ids);
        o.pixel_bbox = o.pixel_bbox.union(g.pixel_bbox);
        o.nearest_m = o.nearest_m.min(g.nearest_m);
    }
    for (pixels, g) in regions {
        let (o, bridges) = &mut parts[slot[roots[g]]];
        let l = o.cluster_ids[0] as u32;
        for m in pixels {
            let j = win.global(m);
            let z = fill.z[m] as Real;
            let (u, v) = pixel_uv(j, w);
            let (u, v) = (u as Real, v as Real);
            cloud.add_guess(
                j,
                [
                    ((u - k.cx) / k.fx * z) as f32,
                    ((v - k.cy) / k.fy * z) as f32,
                    z as f32,
                ],
            );
            label[j] = l;
            bridges.push(j as u32);
            let (u, v) = pixel_uv(j, w);
            o.pixel_bbox.include(u, v);
        }
    }
    parts
        .into_iter()
        .map(|(mut o, bridges)| {
            o.bridges = bridges.len();
            o.indices.extend(bridges);
            o.cluster_ids.sort_unstable();
            o
        })
        .collect()
}
