//! A Kinect v1 depth sensor model for ray-cast scenes: 640x480, fx = fy = 525, axial noise
//! sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2 m, 11-bit disparity quantisation, 0.8-4 m range,
//! missing depth at grazing angles and in the shadow between projector and camera (the
//! projector sits 7.5 cm along the camera's +x axis).

use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use rand_pcg::Pcg64Mcg;

use crate::geometry::{Iso3, Point, Real, Vec3};
use crate::perception::cloud::{Intrinsics, PointCloud};
use crate::perception::mesh2d::kinect_sigma_m;

/// Something a ray can hit: returns (distance along the direction, surface normal).
pub trait RayTarget: Sync {
    fn cast(&self, origin: &Point, dir: &Vec3, t_min: Real, t_max: Real) -> Option<(Real, Vec3)>;
}

/// Sensor parameters.
#[derive(Debug, Clone)]
pub struct KinectModel {
    pub width: usize,
    pub height: usize,
    pub intrinsics: Intrinsics,
    pub min_range_m: Real,
    pub max_range_m: Real,
    /// Offset of the projector from the camera, camera frame, metres.
    pub projector_in_camera: Vec3,
    /// Incidence angles (from the surface normal) above which depth starts to drop out, and
    /// above which it is always missing.
    pub grazing_start_rad: Real,
    pub grazing_end_rad: Real,
    /// Noise and quantisation on (false gives exact depth, for tests).
    pub noisy: bool,
}

impl Default for KinectModel {
    fn default() -> Self {
        KinectModel {
            width: 640,
            height: 480,
            intrinsics: Intrinsics::KINECT_V1,
            min_range_m: 0.8,
            max_range_m: 4.0,
            projector_in_camera: Vec3::new(0.075, 0.0, 0.0),
            grazing_start_rad: 72f64.to_radians(),
            grazing_end_rad: 84f64.to_radians(),
            noisy: true,
        }
    }
}

/// Kinect v1 disparity-to-depth constants (depth = 1 / (A + B d)).
const DISP_A: Real = 3.330_949_516_056_75;
const DISP_B: Real = -0.003_071_101_563_743_73;

/// Depth after 11-bit disparity quantisation.
pub fn quantise(z: Real) -> Real {
    let d = ((1.0 / z - DISP_A) / DISP_B).round().clamp(0.0, 2047.0);
    1.0 / (DISP_A + DISP_B * d)
}

/// Renders an organized cloud in the camera frame of `world_from_camera`.
pub fn render(
    scene: &dyn RayTarget,
    world_from_camera: &Iso3,
    model: &KinectModel,
    seed: u64,
) -> PointCloud {
    let (w, h) = (model.width, model.height);
    let k = model.intrinsics;
    let origin = Point::from(world_from_camera.translation.vector);
    let projector = world_from_camera * Point::from(model.projector_in_camera);
    let mut points = vec![[f32::NAN; 3]; w * h];
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(8);
    let rows_per = h.div_ceil(threads);
    std::thread::scope(|s| {
        for (chunk_i, chunk) in points.chunks_mut(rows_per * w).enumerate() {
            s.spawn(move || {
                for (r, row) in chunk.chunks_mut(w).enumerate() {
                    let v = chunk_i * rows_per + r;
                    let mut rng = Pcg64Mcg::seed_from_u64(
                        seed ^ (v as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
                    );
                    for (u, out) in row.iter_mut().enumerate() {
                        let d_cam =
                            Vec3::new((u as Real - k.cx) / k.fx, (v as Real - k.cy) / k.fy, 1.0);
                        let d = world_from_camera.rotation * d_cam;
                        let Some((z, n)) = scene.cast(&origin, &d, 1e-4, 20.0) else {
                            continue;
                        };
                        let p = origin + d * z;
                        // Grazing incidence.
                        let cos_inc = (n.dot(&d) / d.norm()).abs().clamp(0.0, 1.0);
                        let inc = cos_inc.acos();
                        if inc >= model.grazing_end_rad {
                            continue;
                        }
                        if inc > model.grazing_start_rad && model.noisy {
                            let f = (inc - model.grazing_start_rad)
                                / (model.grazing_end_rad - model.grazing_start_rad);
                            if rng.random::<Real>() < f {
                                continue;
                            }
                        }
                        // Projector shadow: the projector must see the point too.
                        let to_p = p - projector;
                        if scene.cast(&projector, &to_p, 1e-6, 1.0 - 2e-4).is_some() {
                            continue;
                        }
                        let mut zq = z;
                        if model.noisy {
                            let sigma = kinect_sigma_m(z);
                            let noise = Normal::new(0.0, sigma)
                                .map(|nd| nd.sample(&mut rng))
                                .unwrap_or(0.0);
                            zq = quantise(z + noise);
                        }
                        if !(model.min_range_m..=model.max_range_m).contains(&zq) {
                            continue;
                        }
                        let q = d_cam * zq;
                        *out = [q.x as f32, q.y as f32, q.z as f32];
                    }
                }
            });
        }
    });
    PointCloud {
        points,
        width: w,
        height: h,
        intrinsics: Some(k),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantisation_steps_grow_with_depth() {
        let a = quantise(1.0);
        assert!((a - 1.0).abs() < 0.002);
        // Distinct levels near 1 m are about 3.07 mm apart, near 2 m four times that.
        let levels = |z0: Real| {
            let mut v: Vec<Real> = (0..400).map(|i| quantise(z0 + i as Real * 1e-4)).collect();
            v.dedup();
            (v[v.len() - 1] - v[1]) / (v.len() - 2) as Real
        };
        assert!((levels(1.0) - 0.00307).abs() < 0.0002, "{}", levels(1.0));
        assert!(
            (levels(2.0) - 4.0 * 0.00307).abs() < 0.001,
            "{}",
            levels(2.0)
        );
    }
}
