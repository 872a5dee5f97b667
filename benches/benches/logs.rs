//! actorcast-logs benches on the real samples in `shared/data`: WOMD import throughput (scenarios/s,
//! TFRecord framing + protobuf decoding + map/track conversion) and log read throughput (frames/s,
//! `LogReader::frames` over a log of the 91-frame WOMD scene: summary, index seek, zstd, protobuf).
//! `cargo bench -p actorcast-benches --bench logs`.
#![allow(missing_docs)] // criterion_group! generates an undocumented function.

use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::time::Duration;

use actorcast_logs::{LogReader, av2, log, womd};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

fn data() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data"))
}

fn benches(c: &mut Criterion) {
    let files = [data().join("womd/motion_data_one_scenario.tfrecord"), data().join("womd/womd_scenario_input.tfrecord")];
    let bytes: Vec<Vec<u8>> = files.iter().map(|f| std::fs::read(f).expect("sample")).collect();
    let mut g = c.benchmark_group("logs");
    g.sample_size(10).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    g.throughput(Throughput::Elements(2));
    g.bench_function("womd_import_2_scenarios", |b| {
        b.iter(|| {
            let n: usize = bytes.iter().map(|bb| womd::read_tfrecord_bytes_lenient(Path::new("bench"), bb).0.len()).sum();
            assert_eq!(n, 2);
            black_box(n)
        })
    });
    g.throughput(Throughput::Elements(1));
    let av2_dir = data().join("av2/0a1e6f0a-1817-4a98-b02e-db8c9327d151");
    g.bench_function("av2_import_1_scenario", |b| b.iter(|| black_box(av2::read_scenario(&av2_dir).expect("av2"))));

    let scene = womd::read_tfrecord(&files[0]).expect("import").remove(0);
    let path = std::env::temp_dir().join(format!("actorcast-logs-bench-{}.mcap", std::process::id()));
    g.bench_function("log_write_scene", |b| b.iter(|| log::write_scene(&path, &scene, &[]).expect("write")));
    g.throughput(Throughput::Elements(scene.grid.len as u64));
    g.bench_function("log_read_frames", |b| {
        b.iter(|| {
            let r = LogReader::open(&path).expect("open");
            let f = r.frames(None).expect("frames");
            assert_eq!(f.len(), 91);
            black_box(f)
        })
    });
    g.finish();
    let _ = std::fs::remove_file(&path);
}

criterion_group!(logs_benches, benches);
criterion_main!(logs_benches);
