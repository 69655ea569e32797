//! Property tests with fixed seeds: detection on random and degenerate clouds never panics and
//! answers either a result or a named error.

use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};

use holeplan::perception::error::{CloudError, DetectError};
use holeplan::{DetectOptions, PointCloud, Viewpoint, detect};

fn config() -> Config {
    Config {
        cases: 48,
        rng_seed: RngSeed::Fixed(20261212),
        failure_persistence: None,
        ..Config::default()
    }
}

fn organized(w: usize, h: usize, pts: Vec<[f32; 3]>) -> PointCloud {
    PointCloud {
        points: pts,
        width: w,
        height: h,
        intrinsics: None,
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn random_clouds_give_a_result_or_a_named_error(
        w in 1usize..40, h in 1usize..30,
        seed in any::<u64>(),
        kind in 0u8..6,
    ) {
        let n = w * h;
        let mut s = seed | 1;
        let mut rnd = || { s ^= s << 13; s ^= s >> 7; s ^= s << 17; (s % 10_000) as f32 / 10_000.0 };
        let pts: Vec<[f32; 3]> = (0..n).map(|i| match kind {
            0 => [rnd(), rnd(), 1.0 + rnd()],                       // noise
            1 => [i as f32 * 0.01, i as f32 * 0.01, 1.0],            // collinear
            2 => [(i % w) as f32 * 0.01, (i / w) as f32 * 0.01, 1.0], // coplanar
            3 => [0.5, 0.5, 1.0],                                    // duplicated
            4 => [rnd() * 1e7, rnd() * 1e7, 1e7 + rnd()],            // huge coordinates
            _ => if i == 0 { [0.0, 0.0, 1.0] } else { [f32::NAN; 3] }, // a single point
        }).collect();
        let cloud = organized(w, h, pts);
        let flat = PointCloud::unorganized(cloud.points.clone());
        for c in [&cloud, &flat] {
            match detect(c, &DetectOptions::default(), &Viewpoint::default()) {
                Ok(d) => {
                    prop_assert!(d.holes.iter().all(|h| h.width_m.is_finite() && h.score.is_finite()));
                    // A line, a flat patch, one repeated point or one point: nothing to see
                    // through.
                    prop_assert!(kind == 0 || kind == 4 || d.holes.is_empty(), "{:?}", d.holes);
                }
                // What these clouds can be refused for: no plane in them, or (unorganized) a
                // virtual grid too large for the point spacing.
                Err(e) => prop_assert!(
                    matches!(
                        e,
                        DetectError::NoPlane(_)
                            | DetectError::Cloud(CloudError::GridTooLarge { .. })
                    ),
                    "{e:?}"
                ),
            }
        }
    }
}

#[test]
fn two_clusters_touching_and_a_plane_only_cloud() {
    // A table with two touching boxes: clusters and no hole, no panic.
    let (w, h) = (120, 90);
    let mut pts = Vec::with_capacity(w * h);
    for v in 0..h {
        for u in 0..w {
            let x = (u as f32 - 60.0) / 100.0;
            let y = (v as f32 - 45.0) / 100.0;
            let mut z = 1.5 - 0.5 * y;
            if (40..60).contains(&u) && (30..60).contains(&v) {
                z -= 0.1;
            }
            if (60..80).contains(&u) && (30..60).contains(&v) {
                z -= 0.105;
            }
            pts.push([x * z, y * z, z]);
        }
    }
    let det = detect(
        &organized(w, h, pts.clone()),
        &DetectOptions::default(),
        &Viewpoint::default(),
    )
    .unwrap();
    assert!(det.holes.is_empty());
    assert!(!det.clusters.is_empty());
}
