//! A read-only view of an organized cloud plus the bridge pixels that `gaps` fills in across
//! missing depth. The cloud itself is never written: stages read points through
//! [`Grid::point`], which returns the bridge point where there is one.

use std::collections::HashMap;

use crate::perception::cloud::PointCloud;

/// An organized cloud with an overlay of bridge points.
pub struct Grid<'a> {
    cloud: &'a PointCloud,
    pub width: usize,
    pub height: usize,
    /// One bit per pixel: set where a bridge point overrides the cloud.
    bridged: Vec<u64>,
    /// One bit per pixel: set where the bridge point is a guess at material that was not
    /// measured at all (see `gaps::fill_near_range`), not an interpolation between measurements.
    guessed: Vec<u64>,
    bridge_points: HashMap<u32, [f32; 3]>,
}

impl<'a> Grid<'a> {
    /// A view of `cloud` (which must be organized) with no bridges.
    pub fn new(cloud: &'a PointCloud) -> Self {
        Grid {
            cloud,
            width: cloud.width,
            height: cloud.height,
            bridged: vec![0; cloud.points.len().div_ceil(64)],
            guessed: vec![0; cloud.points.len().div_ceil(64)],
            bridge_points: HashMap::new(),
        }
    }

    /// The underlying cloud (without bridges).
    pub fn cloud(&self) -> &PointCloud {
        self.cloud
    }

    /// True where a bridge point was added.
    #[inline]
    pub fn is_bridge(&self, i: usize) -> bool {
        self.bridged[i / 64] & (1 << (i % 64)) != 0
    }

    /// True where the bridge point is a guess at unmeasured material; geometry estimates
    /// leave such points out.
    #[inline]
    pub fn is_guessed(&self, i: usize) -> bool {
        self.guessed[i / 64] & (1 << (i % 64)) != 0
    }

    /// The point of pixel `i`: the bridge point where there is one, else the cloud's.
    #[inline]
    pub fn point(&self, i: usize) -> [f32; 3] {
        if self.is_bridge(i) {
            self.bridge_points[&(i as u32)]
        } else {
            self.cloud.points[i]
        }
    }

    /// Adds a bridge point at pixel `i`.
    pub fn add_bridge(&mut self, i: usize, p: [f32; 3]) {
        self.bridged[i / 64] |= 1 << (i % 64);
        self.bridge_points.insert(i as u32, p);
    }

    /// Adds a guessed bridge point at pixel `i` (see [`Grid::is_guessed`]).
    pub fn add_guess(&mut self, i: usize, p: [f32; 3]) {
        self.add_bridge(i, p);
        self.guessed[i / 64] |= 1 << (i % 64);
    }

    /// Number of bridge points.
    pub fn bridges(&self) -> usize {
        self.bridge_points.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bridges_override_only_their_pixel() {
        let c = PointCloud {
            points: vec![[f32::NAN; 3]; 130],
            width: 13,
            height: 10,
            intrinsics: None,
        };
        let mut g = Grid::new(&c);
        g.add_bridge(70, [1.0, 2.0, 3.0]);
        assert_eq!(g.point(70), [1.0, 2.0, 3.0]);
        assert!(g.point(71)[0].is_nan() && g.point(69)[0].is_nan());
        assert!(g.is_bridge(70) && !g.is_bridge(6));
        assert!(!g.is_guessed(70));
        g.add_guess(71, [1.0, 2.0, 4.0]);
        assert!(g.is_bridge(71) && g.is_guessed(71) && !g.is_guessed(72));
        assert_eq!(g.point(71), [1.0, 2.0, 4.0]);
        assert_eq!(g.bridges(), 2);
    }
}
