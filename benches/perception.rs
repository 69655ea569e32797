//! Criterion benchmarks of the perception chain: the whole detection on a synthetic 640x480
//! Kinect scene and on the real scan `mosd_test64.pcd`, and its first stages alone.

use criterion::{Criterion, criterion_group, criterion_main};

use holeplan::perception::plane::{PlaneOptions, find_table};
use holeplan::synth::scene::generate;
use holeplan::{DetectOptions, PointCloud, Viewpoint, detect};

fn synthetic() -> PointCloud {
    let scene = generate(holeplan::eval::BENCHMARK_FIRST_SEED);
    scene.render(1)
}

fn scan() -> PointCloud {
    let p = std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/data/scans/mosd_test64.pcd"
    ));
    holeplan::perception::io::read_cloud(p, None, 1 << 23).expect("fixture")
}

fn bench(c: &mut Criterion) {
    let opts = DetectOptions::default();
    for (name, cloud) in [("synthetic_640x480", synthetic()), ("mosd_test64", scan())] {
        c.bench_function(&format!("detect/{name}"), |b| {
            b.iter(|| detect(&cloud, &opts, &Viewpoint::default()).expect("detects"))
        });
        let organized = cloud.to_organized(1 << 23).expect("organizes");
        c.bench_function(&format!("plane/{name}"), |b| {
            b.iter(|| find_table(&organized, &PlaneOptions::default()).expect("plane"))
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench
}
criterion_main!(benches);
