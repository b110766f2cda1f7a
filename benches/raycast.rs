//! Ray-casting speed on a roadway-like scene: two parallel 160 m roadways joined by three
//! 110 m cross-cuts (~650 m of arched roadway, 5 m × 4 m, relief, pipes, roof bolts, niches,
//! targets), cast with the OS1-128 × 1024 pattern from points along the corridors.
//!
//! `cargo bench --bench raycast` reports rays/s on one core: one ray at a time through the
//! default mesh caster (`cast/os1_rays_one_core`), the same rays a column at a time as the OS1
//! model casts them, in packets (`cast/os1_fans_one_core`), one at a time through the analytic
//! caster (`cast/os1_rays_one_core_analytic`); and a whole OS1-128 × 1024 scan on the rayon
//! pool (`scan/os1_128x1024`).

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use minenav::sim::lidar::Lidar;
use minenav::sim::lidar::ScanOptions;
use minenav::sim::lidar::spec::LidarSpec;
use minenav::sim::world::World;
use minenav::sim::world::spec::NetworkSpec;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

const SCENE: &str = r#"
[[roadways]]
name = "south"
points = [[-5, 0, 0], [155, 0, 0]]
section = { shape = "arch", width_m = 5.0, height_m = 4.0 }
[[roadways]]
name = "north"
points = [[-5, 100, 0], [155, 100, 0]]
section = { shape = "arch", width_m = 5.0, height_m = 4.0 }
[[roadways]]
name = "west"
points = [[0, -5, 0], [0, 105, 0]]
section = { shape = "arch", width_m = 5.0, height_m = 4.0 }
[[roadways]]
name = "middle"
points = [[75, 0, 0], [75, 100, 0]]
section = { shape = "rectangle", width_m = 4.5, height_m = 3.5 }
[[roadways]]
name = "east"
points = [[150, -5, 0], [150, 105, 0]]
section = { shape = "arch", width_m = 5.0, height_m = 4.0 }

[[chambers]]
roadway = "south"
chainage_m = 40.0
side = "right"
width_m = 4.0
depth_m = 3.0
height_m = 2.8

[[chambers]]
roadway = "north"
chainage_m = 120.0
side = "left"
width_m = 4.0
depth_m = 3.0
height_m = 2.8

[[clutter.pipes]]
roadway = "south"
side = "left"
height_m = 2.2
diameter_m = 0.3

[[clutter.pipes]]
roadway = "north"
side = "right"
height_m = 1.8
diameter_m = 0.06

[[clutter.roof_bolts]]
roadway = "south"

[[clutter.roof_bolts]]
roadway = "west"

[[targets]]
id = 1
centre = [75.0, 2.0, 2.5]
[[targets]]
id = 2
centre = [0.0, 50.0, 2.5]
"#;

fn world() -> World {
    let spec: NetworkSpec = toml::from_str(SCENE).expect("bench scene parses");
    World::build(&spec, 42).expect("bench scene builds")
}

fn os1() -> LidarSpec {
    toml::from_str(
        r#"
name = "front"
model = "os1-128"
columns = 1024
translation_m = [0.8, 0.0, 1.2]
"#,
    )
    .expect("bench lidar parses")
}

/// Sensor positions along the corridors, facing along them.
fn stations() -> Vec<(Vector3<f64>, Vector3<f64>)> {
    let mut out = Vec::new();
    for i in 0..40 {
        let s = 3.0 + i as f64 * 3.7;
        out.push((Vector3::new(s, 0.3, 1.6), Vector3::x()));
        out.push((Vector3::new(0.2, s * 0.65, 1.6), Vector3::y()));
    }
    out
}

fn bench(c: &mut Criterion) {
    let w = world();
    eprintln!("scene: {} triangles", w.triangle_count());
    // The OS1-128 × 1024 directions, generated as the model does.
    let mut dirs = Vec::new();
    for j in 0..1024 {
        let az = std::f64::consts::PI + std::f64::consts::TAU * j as f64 / 1024.0;
        for b in 0..128 {
            let el = (22.5 - 45.0 * b as f64 / 127.0f64).to_radians();
            dirs.push(Vector3::new(
                el.cos() * az.cos(),
                el.cos() * az.sin(),
                el.sin(),
            ));
        }
    }
    let st = stations();
    let mut group = c.benchmark_group("cast");
    let per_iter = 128 * 64;
    group.throughput(Throughput::Elements(per_iter as u64));
    let mut k = 0usize;
    group.bench_function("os1_rays_one_core", |b| {
        b.iter(|| {
            // 64 columns from one station per iteration, rotating through stations.
            let (o, _) = st[k % st.len()];
            let col0 = (k * 97) % (1024 - 64);
            k += 1;
            let mut sum = 0.0;
            for d in &dirs[col0 * 128..(col0 + 64) * 128] {
                if let Some(h) = w.cast(&o, d, 100.0) {
                    sum += h.range;
                }
            }
            black_box(sum)
        })
    });
    // The same rays, each column's cast as fans of neighbouring beams (as the OS1 model does).
    let mut k = 0usize;
    let dirs_f64: Vec<Vector3<f64>> = dirs.clone();
    let skip = [false; 128];
    let mut hits = vec![None; 128];
    group.bench_function("os1_fans_one_core", |b| {
        b.iter(|| {
            let (o, _) = st[k % st.len()];
            let col0 = (k * 97) % (1024 - 64);
            k += 1;
            let mut sum = 0.0;
            for col in dirs_f64[col0 * 128..(col0 + 64) * 128].chunks(128) {
                w.cast_fan(&o, col, &skip, 100.0, true, &mut hits);
                sum += hits.iter().flatten().map(|h| h.range).sum::<f64>();
            }
            black_box(sum)
        })
    });
    let analytic = World::build_analytic(&toml::from_str(SCENE).expect("bench scene parses"), 42)
        .expect("bench scene builds");
    let mut k = 0usize;
    group.bench_function("os1_rays_one_core_analytic", |b| {
        b.iter(|| {
            let (o, _) = st[k % st.len()];
            let col0 = (k * 97) % (1024 - 64);
            k += 1;
            let mut sum = 0.0;
            for d in &dirs[col0 * 128..(col0 + 64) * 128] {
                if let Some(h) = analytic.cast(&o, d, 100.0) {
                    sum += h.range;
                }
            }
            black_box(sum)
        })
    });
    group.finish();

    let lidar = Lidar::new(&os1(), "bench").expect("bench lidar is valid");
    let mut group = c.benchmark_group("scan");
    group.throughput(Throughput::Elements(lidar.rays_per_scan() as u64));
    group.sample_size(10);
    let pose = |t: i64| {
        // 3 m/s along the south roadway.
        let x = 5.0 + 3.0 * (t as f64 * 1e-9);
        Isometry3::from_parts(Translation3::new(x, 0.0, 0.4), UnitQuaternion::identity())
    };
    let mut seed = 0u64;
    group.bench_function("os1_128x1024", |b| {
        b.iter(|| {
            seed += 1;
            let s = lidar.scan(&w, 0, &pose, seed, ScanOptions::default());
            black_box(s.points.len())
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
