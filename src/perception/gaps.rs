//! Joining loose ends (the paper's smoothing step), done on the image grid before meshing.
//!
//! A handle is often cut from its body by a strip of missing depth (the Kinect's projector
//! shadow along an edge), or the body's silhouette hides where the handle joins it, so the
//! handle and the body fall into different Euclidean clusters and the loop around the hole is
//! open. Two things close it again:
//! - clusters whose pixels meet in the image, directly or across at most `max_gap_px` pixels of
//!   missing depth, and whose depths there differ by less than `max_depth_step_m`, form one
//!   *object group* whose mesh is searched for holes;
//! - each such run of missing pixels between two pixels of one group is filled with points
//!   interpolated between its ends ("bridge" pixels). Bridges only ever replace NaN: a gap
//!   across measured background is never closed, so a real hole stays open to what is seen
//!   through it. Bridges go into the [`Grid`] overlay; the cloud is not written.

use crate::geometry::Real;
use crate::perception::cloud::is_finite;
use crate::perception::cluster::Cluster;
use crate::perception::grid::Grid;

/// Options of gap joining.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GapOptions {
    /// Longest run of missing pixels that is bridged.
    pub max_gap_px: usize,
    /// Largest depth difference between two clusters that may be grouped (metres).
    pub max_depth_step_m: Real,
}

impl Default for GapOptions {
    fn default() -> Self {
        GapOptions {
            max_gap_px: 5,
            max_depth_step_m: 0.08,
        }
    }
}

/// A group of clusters meshed together, with the bridge pixels that join them.
#[derive(Debug, Clone)]
pub struct ObjectGroup {
    /// Cluster ids in the group, ascending.
    pub cluster_ids: Vec<usize>,
    /// Pixel indices: the clusters' points followed by bridge pixels.
    pub indices: Vec<u32>,
    pub pixel_bbox: [usize; 4],
    /// Number of bridge pixels at the end of `indices`.
    pub bridges: usize,
}

const FORWARD: [(isize, isize); 4] = [(1, 0), (0, 1), (1, 1), (-1, 1)];

fn find(p: &mut [usize], mut x: usize) -> usize {
    while p[x] != x {
        p[x] = p[p[x]];
        x = p[x];
    }
    x
}

/// Walks from pixel `i` along `d` over at most `max_gap` NaN pixels; returns the first
/// labelled pixel reached and the number of NaN pixels crossed.
fn walk(
    cloud: &Grid<'_>,
    label: &[u32],
    i: usize,
    d: (isize, isize),
    max_gap: usize,
) -> Option<(usize, usize)> {
    let (w, h) = (cloud.width as isize, cloud.height as isize);
    let (u, v) = ((i % cloud.width) as isize, (i / cloud.width) as isize);
    for k in 1..=(max_gap as isize + 1) {
        let (uu, vv) = (u + d.0 * k, v + d.1 * k);
        if uu < 0 || vv < 0 || uu >= w || vv >= h {
            return None;
        }
        let j = (vv * w + uu) as usize;
        if label[j] != u32::MAX {
            return Some((j, (k - 1) as usize));
        }
        if is_finite(&cloud.point(j)) {
            return None;
        }
    }
    None
}

/// Groups clusters and fills bridge pixels into `points` (a working copy of the grid).
/// `label` is the cluster label image (see `cluster::clusters_and_labels`); bridge pixels
/// take the label of the pixel they were filled from.
pub fn group_and_bridge(
    cloud: &mut Grid<'_>,
    clusters: &[Cluster],
    label: &mut [u32],
    opts: &GapOptions,
) -> Vec<ObjectGroup> {
    let mut parent: Vec<usize> = (0..clusters.len()).collect();
    let step = opts.max_depth_step_m as f32;
    for c in clusters {
        for &i in &c.indices {
            let i = i as usize;
            for d in FORWARD {
                if let Some((j, _)) = walk(cloud, label, i, d, opts.max_gap_px) {
                    let (a, b) = (label[i] as usize, label[j] as usize);
                    if a != b && (cloud.point(i)[2] - cloud.point(j)[2]).abs() < step {
                        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
                        if ra != rb {
                            parent[ra.max(rb)] = ra.min(rb);
                        }
                    }
                }
            }
        }
    }
    let mut groups: Vec<ObjectGroup> = Vec::new();
    let mut group_of = vec![usize::MAX; clusters.len()];
    for c in clusters {
        let r = find(&mut parent, c.id);
        if group_of[r] == usize::MAX {
            group_of[r] = groups.len();
            groups.push(ObjectGroup {
                cluster_ids: Vec::new(),
                indices: Vec::new(),
                pixel_bbox: c.pixel_bbox,
                bridges: 0,
            });
        }
        let g = &mut groups[group_of[r]];
        g.cluster_ids.push(c.id);
        g.indices.extend_from_slice(&c.indices);
        let b = &mut g.pixel_bbox;
        *b = [
            b[0].min(c.pixel_bbox[0]),
            b[1].min(c.pixel_bbox[1]),
            b[2].max(c.pixel_bbox[2]),
            b[3].max(c.pixel_bbox[3]),
        ];
    }
    let gid = |parent: &mut [usize], l: u32| group_of[find(parent, l as usize)];
    let w = cloud.width as isize;
    let mut bridge: Vec<(usize, u32)> = Vec::new();
    for c in clusters {
        for &i in &c.indices {
            let i = i as usize;
            for d in FORWARD {
                let Some((j, gap)) = walk(cloud, label, i, d, opts.max_gap_px) else {
                    continue;
                };
                if gap == 0 {
                    continue;
                }
                let g = gid(&mut parent, label[i]);
                if g != gid(&mut parent, label[j]) {
                    continue;
                }
                let (pi, pj) = (cloud.point(i), cloud.point(j));
                for k in 1..=gap {
                    let t = k as f32 / (gap + 1) as f32;
                    let q = (i as isize + (d.1 * w + d.0) * k as isize) as usize;
                    if is_finite(&cloud.point(q)) {
                        continue;
                    }
                    cloud.add_bridge(
                        q,
                        [
                            pi[0] + t * (pj[0] - pi[0]),
                            pi[1] + t * (pj[1] - pi[1]),
                            pi[2] + t * (pj[2] - pi[2]),
                        ],
                    );
                    label[q] = label[i];
                    bridge.push((q, g as u32));
                }
            }
        }
    }
    for (q, g) in bridge {
        let grp = &mut groups[g as usize];
        grp.indices.push(q as u32);
        grp.bridges += 1;
    }
    groups
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_nan_strip_between_two_clusters_is_bridged_and_background_is_not() {
        // Row-major 12x3: cluster 0 at u 0..4, NaN at u 4..7, cluster 1 at u 7..12 in rows 0-1;
        // row 2 has background (measured, not clustered) between the two.
        let (w, h) = (12, 3);
        let mut pts = vec![[0.0f32, 0.0, 1.0]; w * h];
        let mut c0 = Vec::new();
        let mut c1 = Vec::new();
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                pts[i] = [u as f32 * 0.002, v as f32 * 0.002, 1.0];
                if (4..7).contains(&u) {
                    if v < 2 {
                        pts[i] = [f32::NAN; 3];
                    } else {
                        pts[i][2] = 1.3;
                    }
                } else if u < 4 {
                    c0.push(i as u32);
                } else {
                    c1.push(i as u32);
                }
            }
        }
        let mk = |id, indices: Vec<u32>, bb| Cluster {
            id,
            size: indices.len(),
            bbox_min_camera: [0.0; 3],
            bbox_max_camera: [0.0; 3],
            height_range_m: [0.0; 2],
            pixel_bbox: bb,
            indices,
        };
        let clusters = vec![mk(0, c0, [0, 0, 3, 2]), mk(1, c1, [7, 0, 11, 2])];
        let base = crate::perception::cloud::PointCloud {
            points: pts,
            width: w,
            height: h,
            intrinsics: None,
        };
        let mut cloud = Grid::new(&base);
        let mut label = vec![u32::MAX; w * h];
        for c in &clusters {
            for &i in &c.indices {
                label[i as usize] = c.id as u32;
            }
        }
        let g = group_and_bridge(&mut cloud, &clusters, &mut label, &GapOptions::default());
        assert_eq!(g.len(), 1);
        assert_eq!(g[0].cluster_ids, vec![0, 1]);
        // Rows 0 and 1 are bridged (3 pixels each); row 2's background stays as it is.
        assert_eq!(g[0].bridges, 6);
        assert_eq!(cloud.point(2 * w + 5)[2], 1.3);
        assert!((cloud.point(5)[0] - 0.010).abs() < 1e-6);
    }
}
