//! Tests against the real engine: a small dataset is played, written, read
//! back and checked against its own masks; a detector trains on it a little.

use std::sync::atomic::AtomicBool;

use slamdoom_detect::dataset::Dataset;
use slamdoom_detect::{DetectOptions, Split, TrainConfig};
use slamdoom_eval::detect_dataset::{GenConfig, generate};

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("slamdoom-detect-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn small(out: &std::path::Path) -> Dataset {
    let cfg = GenConfig { episodes: 3, max_steps: 120, every: 6, val_every: 3, ..GenConfig::default() };
    let metas = generate(&cfg, out, |_| {}).expect("generate");
    assert_eq!(metas.len(), 3);
    // Episode 3 of every 3 is held out; the split follows the episode.
    assert_eq!(metas.iter().map(|m| m.split).collect::<Vec<_>>(), vec![Split::Train, Split::Train, Split::Val]);
    Dataset::open(out).expect("open")
}

/// Every box is the tight bound of mask pixels of its class, and every
/// classified mask pixel lies in a box of its class.
#[test]
fn dataset_boxes_agree_with_their_masks() {
    let out = tmp("masks");
    let ds = small(&out);
    assert!(ds.records.len() >= 30, "{} frames", ds.records.len());
    let (w, h) = (ds.meta.width, ds.meta.height);
    let mut boxes = 0;
    for r in &ds.records {
        assert_eq!(r.split, ds.meta.episodes.iter().find(|e| e.seed == r.seed).expect("episode").split);
        let mask = image::open(ds.dir.join(&r.mask)).expect("mask png").into_luma8().into_raw();
        assert_eq!(mask.len(), w * h);
        // The depth buffer is stored beside the frame: a full plane whose
        // values vary over the scene (floors recede, walls stand at many
        // distances).
        let depth = ds.load_depth(r).expect("depth png");
        assert_eq!(depth.len(), w * h);
        let (lo, hi) = (depth.iter().min().copied().unwrap_or(0), depth.iter().max().copied().unwrap_or(0));
        assert!(hi - lo > 10, "depth of {} spans {lo}..{hi}", r.frame);
        for b in &r.boxes {
            boxes += 1;
            let (x0, y0, x1, y1) = (b.bbox.x0 as usize, b.bbox.y0 as usize, b.bbox.x1 as usize, b.bbox.y1 as usize);
            assert!(x1 <= w && y1 <= h && x0 < x1 && y0 < y1, "{b:?}");
            let v = 1 + b.class as u8;
            let inside =
                (y0..y1).flat_map(|y| (x0..x1).map(move |x| (x, y))).filter(|&(x, y)| mask[y * w + x] == v).count();
            assert!(inside >= b.pixels as usize, "box {b:?} holds {inside} pixels of its class");
            // Tight: each edge row/column has a pixel of the class.
            let col = |x: usize| (y0..y1).any(|y| mask[y * w + x] == v);
            let row = |y: usize| (x0..x1).any(|x| mask[y * w + x] == v);
            assert!(col(x0) && col(x1 - 1) && row(y0) && row(y1 - 1), "box {b:?} is not tight");
        }
        for (i, &m) in mask.iter().enumerate() {
            if m != 0 {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                assert!(
                    r.boxes.iter().any(|b| 1 + b.class as u8 == m
                        && b.bbox.x0 <= x
                        && x < b.bbox.x1
                        && b.bbox.y0 <= y
                        && y < b.bbox.y1),
                    "mask pixel ({x}, {y}) of class {} outside every box of {}",
                    m - 1,
                    r.frame
                );
            }
        }
    }
    assert!(boxes > 20, "only {boxes} boxes in the small dataset");
    // A second dataset into the same directory is refused.
    let again = generate(&GenConfig { episodes: 1, max_steps: 5, ..GenConfig::default() }, &out, |_| {});
    assert!(again.is_err());
    let _ = std::fs::remove_dir_all(&out);
}

/// A hundred iterations on real frames lower the loss well below where it
/// starts, the checkpoint loads back, and evaluation runs end to end.
#[test]
fn the_detector_learns_and_round_trips() {
    let out = tmp("learn");
    let ds = small(&out);
    let dir = out.join("model");
    // The default geometry: three scales, 160x120 crops, detection at
    // 224x168, the context block.
    let cfg = TrainConfig { iterations: 100, batch: 8, warmup: 5, checkpoint_every: 1000, ..TrainConfig::default() };
    let mut losses = Vec::new();
    let stop = AtomicBool::new(false);
    let det = slamdoom_detect::train(&ds, &cfg, &dir, false, tch::Device::Cpu, &stop, |p| losses.push(p.loss[0]))
        .expect("train");
    assert_eq!(det.meta.iterations, 100);
    // Two logged windows (iterations 1-50, 51-100): the second clearly lower.
    assert_eq!(losses.len(), 2, "{losses:?}");
    assert!(losses[1] < 0.85 * losses[0], "{losses:?}");
    let csv = std::fs::read_to_string(dir.join("train.csv")).expect("train.csv");
    assert_eq!(csv.lines().count(), 3, "{csv}");
    assert!(csv.starts_with("iter,loss,") && csv.contains("\n100,"), "{csv}");
    // The last four columns split an iteration's ms: batch, forward,
    // losses, backward + step; together under the window's ms per
    // iteration (8 images at images_per_s), and the network's passes not 0.
    let row: Vec<f64> = csv.lines().nth(2).map(|l| l.split(',').filter_map(|v| v.parse().ok()).collect()).expect("row");
    assert_eq!(row.len(), 13, "{csv}");
    let per_iter_ms = 8.0 / row[7] * 1e3;
    let split: f64 = row[9..].iter().sum();
    assert!(row[10] > 0.0 && row[12] > 0.0 && split <= per_iter_ms * 1.05, "{split} of {per_iter_ms} ms: {csv}");
    let mut back = slamdoom_detect::Detector::load(&dir, tch::Device::Cpu).expect("load");
    assert_eq!(back.meta.iterations, 100);
    assert_eq!((back.meta.input, back.meta.context), (Some([224, 168]), true));
    // The box-quality head is on by default, trained and used in scoring.
    assert!(back.meta.quality && back.quality_power() == Some(slamdoom_detect::DEFAULT_QUALITY_POWER));
    let q: f64 = csv.lines().nth(1).and_then(|l| l.split(',').nth(6)).and_then(|v| v.parse().ok()).expect("quality");
    assert!(q > 0.0, "the quality loss ran: {csv}");
    let no_head = TrainConfig { iterations: 110, quality_weight: 0.0, ..cfg.clone() };
    let refused = slamdoom_detect::train(&ds, &no_head, &dir, true, tch::Device::Cpu, &AtomicBool::new(false), |_| {});
    assert!(refused.is_err(), "resuming a quality-head checkpoint without the head is refused");
    let rep = slamdoom_detect::evaluate(&mut back, &ds, Some(Split::Val), |_, _| {}).expect("eval");
    assert!(rep.images > 0 && rep.infer_ms > 0.0);
    assert!(rep.map50.is_nan() || (0.0..=1.0).contains(&rep.map50));
    // Same weights, same frame, same detections. The default network reads
    // the depth buffer as a fourth plane: detection without it is refused.
    assert!(back.meta.depth && back.meta.in_channels() == 4);
    let r = &ds.records[0];
    let rgb = ds.load_rgb(r).expect("frame");
    let depth = ds.load_depth(r).expect("depth");
    let mut again = slamdoom_detect::Detector::load(&dir, tch::Device::Cpu).expect("load");
    let a = back.detect(&rgb, Some(&depth), ds.meta.width, ds.meta.height, 20, 0.0).expect("detect");
    let b = again.detect(&rgb, Some(&depth), ds.meta.width, ds.meta.height, 20, 0.0).expect("detect");
    assert_eq!(a, b);
    assert!(back.detect(&rgb, None, ds.meta.width, ds.meta.height, 20, 0.0).is_err());
    assert!(back.detect(&rgb, Some(&depth[1..]), ds.meta.width, ds.meta.height, 20, 0.0).is_err());
    // The second stage, trained on the frozen detector's candidates: its
    // loss falls, it loads back, it only lowers scores (power 0 gives the
    // first stage's detections back), and it is dropped when the detector
    // trains further.
    let staged_cfg = TrainConfig { roi_iterations: 100, ..cfg.clone() };
    let mut staged = slamdoom_detect::Detector::load(&dir, tch::Device::Cpu).expect("load");
    let mut roi_losses = Vec::new();
    slamdoom_detect::train_roi(&ds, &staged_cfg, &dir, &mut staged, tch::Device::Cpu, &stop, |p| {
        roi_losses.push(p.loss)
    })
    .expect("train the second stage");
    assert_eq!(roi_losses.len(), 2, "{roi_losses:?}");
    assert!(roi_losses[1] < roi_losses[0], "{roi_losses:?}");
    let mut with_roi = slamdoom_detect::Detector::load(&dir, tch::Device::Cpu).expect("load with the second stage");
    assert!(with_roi.meta.roi_head && with_roi.meta.roi_iterations == 100);
    // A fresh stage on the same detector, its frames loaded by itself...
    let mut other = slamdoom_detect::Detector::load(&dir, tch::Device::Cpu).expect("load");
    other.drop_roi_head();
    let fresh_dir = out.join("model-fresh");
    let mut fresh_losses = Vec::new();
    tch::manual_seed(7);
    slamdoom_detect::train_roi(&ds, &staged_cfg, &fresh_dir, &mut other, tch::Device::Cpu, &stop, |p| {
        fresh_losses.push(p.loss)
    })
    .expect("train a fresh stage");
    assert!(fresh_losses.len() == 2 && fresh_losses[1] < fresh_losses[0], "{fresh_losses:?}");
    // ...and on the frames the detector's training loaded (the detection
    // size is one of the default scales): the stage learns exactly alike.
    let frames = slamdoom_detect::training_frames(&ds, &staged_cfg).expect("frames");
    assert!(frames.level((224, 168, 224.0 / 320.0), 4).is_some() && frames.levels.len() == staged_cfg.scales.len());
    let mut twin = slamdoom_detect::Detector::load(&dir, tch::Device::Cpu).expect("load");
    twin.drop_roi_head();
    let mut twin_losses = Vec::new();
    tch::manual_seed(7);
    slamdoom_detect::train_roi_on(
        &ds,
        Some(&frames),
        &staged_cfg,
        &out.join("model-fresh-twin"),
        &mut twin,
        tch::Device::Cpu,
        &stop,
        |p| twin_losses.push(p.loss),
    )
    .expect("train a fresh stage on the loaded frames");
    assert_eq!(twin_losses, fresh_losses);
    assert_eq!(with_roi.roi_scores(), Some(vec![slamdoom_detect::DEFAULT_ROI_SCORE; 5]));
    assert_eq!(back.roi_scores(), None);
    let c = with_roi.detect(&rgb, Some(&depth), ds.meta.width, ds.meta.height, 20, 0.0).expect("detect");
    assert_eq!(c, staged.detect(&rgb, Some(&depth), ds.meta.width, ds.meta.height, 20, 0.0).expect("detect"));
    assert_ne!(c, a, "the second stage rescored");
    // As a power of the IoU, the stage only lowers scores.
    let power = |p| DetectOptions { roi_score: Some(slamdoom_detect::RoiScore::Power(p)), ..DetectOptions::default() };
    with_roi.configure(power(0.5)).expect("power 0.5");
    let lowered = with_roi.detect(&rgb, Some(&depth), ds.meta.width, ds.meta.height, 20, 0.0).expect("detect");
    let best = |d: &[slamdoom_detect::Detection]| d.iter().map(|x| x.score).fold(0.0, f32::max);
    assert!(!lowered.is_empty() && best(&lowered) <= best(&a) + 1e-6, "{lowered:?} vs {a:?}");
    // A detector with a stage decodes with its own default; at the first
    // stage's decoding and power 0 it gives the first stage's detections.
    assert_eq!(with_roi.nms(), slamdoom_detect::DEFAULT_DECODING_ROI);
    assert_eq!(back.nms(), slamdoom_detect::DEFAULT_DECODING);
    with_roi.configure(DetectOptions { nms: Some(slamdoom_detect::DEFAULT_DECODING), ..power(0.0) }).expect("power 0");
    assert_eq!(with_roi.detect(&rgb, Some(&depth), ds.meta.width, ds.meta.height, 20, 0.0).expect("detect"), a);
    // Tuning the decoding per class: the grid point of the defaults and
    // the decoding before scored as `evaluate` scores them, and the choice,
    // written into the checkpoint, scored by `evaluate` as tuning said.
    let mut tuner = slamdoom_detect::Detector::load(&dir, tch::Device::Cpu).expect("load");
    let grid = slamdoom_detect::TuneGrid::new(vec![0.3, 0.6], &[0.0, 1.5], &[2.0]);
    let t = slamdoom_detect::tune(&mut tuner, &ds, Some(Split::Train), &grid, |_, _| {}).expect("tune");
    assert_eq!(t.grid.len(), 6);
    let plain = slamdoom_detect::evaluate(&mut tuner, &ds, Some(Split::Train), |_, _| {}).expect("eval").map50;
    assert!(plain.is_finite(), "objects to score: {plain}");
    let default = Some(slamdoom_detect::DEFAULT_ROI_SCORE);
    let at_default = t.grid.iter().find(|p| p.soft_sigma == 0.3 && p.roi_score == default).expect("in the grid");
    assert_eq!((t.before_map50, at_default.map50), (plain, plain), "{t:?}");
    assert!(t.grid.iter().all(|p| p.map50 <= t.uniform_best.map50), "{t:?}");
    assert!(tuner.meta.decoding.is_none(), "tuning leaves the detector as it was");
    tuner.meta.decoding = Some(t.chosen.clone());
    tuner.meta.write(&dir).expect("write the decoding");
    let mut tuned = slamdoom_detect::Detector::load(&dir, tch::Device::Cpu).expect("load tuned");
    let sigmas: Vec<f32> = tuned.meta.classes.iter().map(|c| t.chosen[c].soft_sigma).collect();
    assert_eq!(tuned.class_sigmas(), Some(sigmas));
    let got = slamdoom_detect::evaluate(&mut tuned, &ds, Some(Split::Train), |_, _| {}).expect("eval").map50;
    assert_eq!(got, t.chosen_map50, "{t:?}");
    // An explicit decoding or power overrides the per-class one.
    tuned
        .configure(DetectOptions { nms: Some(slamdoom_detect::Suppression::Soft { sigma: 0.5 }), ..power(0.25) })
        .expect("options");
    let power = slamdoom_detect::RoiScore::Power(0.25);
    assert_eq!((tuned.class_sigmas(), tuned.roi_scores()), (None, Some(vec![power; 5])));
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("detector.json")).expect("meta")).expect("json");
    m["decoding"].as_object_mut().expect("a decoding per class").remove("monster");
    let broken = out.join("broken");
    std::fs::create_dir_all(&broken).expect("mkdir");
    std::fs::copy(dir.join("model.safetensors"), broken.join("model.safetensors")).expect("copy");
    std::fs::write(broken.join("detector.json"), m.to_string()).expect("write");
    let err = slamdoom_detect::Detector::load(&broken, tch::Device::Cpu).err().expect("a class without decoding");
    assert!(err.to_string().contains("monster"), "{err}");
    // A checkpoint that says it has a second stage but lacks its weights.
    let lacking = out.join("lacking");
    std::fs::create_dir_all(&lacking).expect("mkdir");
    let further = TrainConfig { iterations: 105, ..cfg.clone() };
    let d = slamdoom_detect::train(&ds, &further, &dir, true, tch::Device::Cpu, &stop, |_| {}).expect("resume");
    assert!(d.roi().is_none() && !d.meta.roi_head, "training further drops the second stage");
    assert!(d.meta.decoding.is_none(), "and the decoding tuned on its scores");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("detector.json")).expect("meta")).expect("json");
    assert_eq!(m["roi_head"], serde_json::Value::Bool(false));
    std::fs::copy(dir.join("model.safetensors"), lacking.join("model.safetensors")).expect("copy");
    let mut m = m;
    m["roi_head"] = serde_json::Value::Bool(true);
    std::fs::write(lacking.join("detector.json"), m.to_string()).expect("write");
    let err = slamdoom_detect::Detector::load(&lacking, tch::Device::Cpu).err().expect("refused");
    assert!(err.to_string().contains("roi."), "{err}");
    // A second training into the same directory is refused without --resume.
    assert!(slamdoom_detect::train(&ds, &cfg, &dir, false, tch::Device::Cpu, &stop, |_| {}).is_err());
    // RGB only: three input planes, detection without the depth buffer
    // (a depth buffer given is unused); resuming it with depth is refused.
    let rgb_dir = out.join("rgb");
    let rgb_only = TrainConfig { iterations: 10, depth: false, ..cfg.clone() };
    slamdoom_detect::train(&ds, &rgb_only, &rgb_dir, false, tch::Device::Cpu, &stop, |_| {}).expect("train RGB only");
    let mut d = slamdoom_detect::Detector::load(&rgb_dir, tch::Device::Cpu).expect("load");
    assert!(!d.meta.depth && d.meta.in_channels() == 3);
    let plain = d.detect(&rgb, None, ds.meta.width, ds.meta.height, 20, 0.0).expect("detect RGB only");
    assert_eq!(plain, d.detect(&rgb, Some(&depth), ds.meta.width, ds.meta.height, 20, 0.0).expect("detect"));
    let with_depth = TrainConfig { iterations: 12, ..cfg.clone() };
    assert!(slamdoom_detect::train(&ds, &with_depth, &rgb_dir, true, tch::Device::Cpu, &stop, |_| {}).is_err());
    let _ = std::fs::remove_dir_all(&out);
}
