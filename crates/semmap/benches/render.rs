//! Rendering cost per map: `cargo bench -p slamdoom-semmap --bench render`.
//!
//! The level is synthetic but larger than deathmatch (88 walls, x and y in
//! [-256, 1280]): a 6x6 grid of rooms with doorways, 252 wall segments, and
//! 24 visible objects.

use std::hint::black_box;
use std::sync::Arc;

use criterion::{Criterion, criterion_group, criterion_main};
use slamdoom_core::{Label, Line, ObjectClass, Observation, Pose, Sector};
use slamdoom_semmap::{EpisodeInfo, MapSource, OracleSource, RenderConfig, Renderer, SemanticMap};

fn level() -> Arc<Vec<Sector>> {
    let l = |x1: f32, y1: f32, x2: f32, y2: f32| Line { x1, y1, x2, y2, blocking: true };
    let mut lines = Vec::new();
    let (x0, cell, k) = (-256.0f32, 256.0f32, 6);
    for i in 0..=k {
        for j in 0..k {
            let (a, b) = (x0 + i as f32 * cell, x0 + j as f32 * cell);
            // Each cell side in 4 pieces with a doorway gap: 3 segments drawn.
            for (s, e) in [(0.0, 0.25), (0.25, 0.4), (0.6, 1.0)] {
                lines.push(l(a, b + s * cell, a, b + e * cell));
                lines.push(l(b + s * cell, a, b + e * cell, a));
            }
        }
    }
    Arc::new(vec![Sector { floor: 0.0, ceiling: 128.0, lines }])
}

fn observation() -> Observation {
    let labels = (0..24)
        .map(|i| Label {
            value: i as u8 + 1,
            object_id: i,
            name: "Medikit".into(),
            class: Some(ObjectClass::ALL[i as usize % 5]),
            bbox: [0, 0, 4, 4],
            position: [100.0 + 40.0 * i as f32, 300.0 + 20.0 * i as f32, 0.0],
        })
        .collect();
    let mut buf = vec![0u8; 320 * 240];
    for (i, v) in buf.iter_mut().enumerate() {
        *v = (i % 25) as u8;
    }
    Observation {
        width: 320,
        height: 240,
        pose: Pose { x: 500.0, y: 400.0, z: 0.0, yaw: 0.9 },
        labels,
        labels_buffer: Some(buf),
        ..Observation::default()
    }
}

fn map() -> (OracleSource, SemanticMap) {
    let mut oracle = OracleSource::new();
    oracle.reset(&EpisodeInfo::new(level())).expect("level has lines");
    let m = oracle.update(&observation()).expect("update").clone();
    (oracle, m)
}

fn bench(c: &mut Criterion) {
    let (mut oracle, m) = map();
    assert!(m.walls.len() == 252 && m.objects.len() == 24);
    let mut gray = vec![0u8; 84 * 84];
    let mut r = Renderer::new(RenderConfig::agent()).expect("valid");
    c.bench_function("gray 84x84 fixed view", |b| b.iter(|| r.render_gray_into(black_box(&m), &mut gray)));
    let mut ego = Renderer::new(RenderConfig { egocentric: true, ..RenderConfig::agent() }).expect("valid");
    c.bench_function("gray 84x84 egocentric", |b| b.iter(|| ego.render_gray_into(black_box(&m), &mut gray)));
    let mut people = Renderer::new(RenderConfig::people()).expect("valid");
    let mut rgb = vec![0u8; 256 * 256 * 3];
    c.bench_function("rgb 256x256 fixed view", |b| b.iter(|| people.render_rgb_into(black_box(&m), &mut rgb)));
    let obs = observation();
    c.bench_function("oracle update (320x240 labels)", |b| {
        b.iter(|| oracle.update(black_box(&obs)).expect("update").objects.len())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
