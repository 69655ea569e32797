//! Criterion benchmarks of the robot model: forward kinematics of one arm, one IK solve (the
//! TRAC-IK protocol's kind of pose), and one full-arm collision check (self and environment)
//! against the scene of a synthetic 640x480 cloud.

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};

use holeplan::robot::collision::{CollisionModel, EnvPaddings, joint_values};
use holeplan::robot::fk::Kinematics;
use holeplan::robot::ik::{IkOptions, solve};
use holeplan::robot::urdf::baxter;
use holeplan::synth::scene::generate;
use holeplan::{DetectOptions, Viewpoint, detect};

fn bench(c: &mut Criterion) {
    let m = baxter().expect("embedded model");
    let k = Kinematics::new(&m, "base", "left_gripper").expect("chain");
    let q = [0.2, -0.4, 0.1, 1.2, 0.3, 0.9, -0.2];
    c.bench_function("fk/left_gripper", |b| {
        b.iter(|| k.tip_pose_unchecked(std::hint::black_box(&q)))
    });
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
    let targets: Vec<_> = (0..64)
        .map(|_| {
            let q: Vec<f64> = k
                .limits
                .iter()
                .map(|l| rng.random_range(l.lower..=l.upper))
                .collect();
            k.tip_pose_unchecked(&q)
        })
        .collect();
    let seed = k.mid_range();
    let mut i = 0;
    c.bench_function("ik/left_gripper_random_pose", |b| {
        b.iter(|| {
            i = (i + 1) % targets.len();
            solve(&k, &targets[i], &seed, &IkOptions::default()).ok()
        })
    });
    // A full-arm check against the scene of a synthetic 640x480 cloud.
    let scene = generate(holeplan::eval::BENCHMARK_FIRST_SEED);
    let camera = scene.camera();
    let cloud = scene.render(1);
    let det = detect(
        &cloud,
        &DetectOptions::default(),
        &Viewpoint::from_camera(camera),
    )
    .expect("detects");
    let target = det
        .holes
        .first()
        .map(|h| h.object_cluster_ids.clone())
        .unwrap_or_default();
    let env = holeplan::pipeline::environment(
        &det,
        &cloud,
        &camera,
        &target,
        &EnvPaddings {
            table_m: 0.0,
            objects_m: 0.01,
            target_m: Some(0.003),
        },
    );
    let cm = CollisionModel::new(&m, 300, 3);
    let left: Vec<usize> = (0..m.links.len())
        .filter(|&l| {
            m.links[l].name.starts_with("left_") || m.links[l].name.starts_with("l_gripper")
        })
        .collect();
    let named: Vec<(String, f64)> = ["s0", "s1", "e0", "e1", "w0", "w1", "w2"]
        .iter()
        .zip([-0.08, -1.0, -1.19, 1.94, 0.67, 1.03, -0.50])
        .map(|(j, v)| (format!("left_{j}"), v))
        .collect();
    let v: Vec<(&str, f64)> = named.iter().map(|(n, x)| (n.as_str(), *x)).collect();
    let qv = joint_values(&m, &v);
    eprintln!(
        "scene: {} environment shapes ({} robot shapes, {} self pairs)",
        env.shape_count(),
        cm.shape_count(),
        cm.checked_pairs()
    );
    c.bench_function("collision/left_arm_vs_640x480_scene", |b| {
        b.iter(|| {
            let e = cm.environment_collisions(&m, &qv, &left, &env);
            let s = cm.self_collisions(&m, &qv);
            (e.len(), s.len())
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench
}
criterion_main!(benches);
