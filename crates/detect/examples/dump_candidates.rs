//! The candidates a detector decodes, before suppression, for offline
//! studies of the decoding.
//!
//! `cargo run --release -p slamdoom-detect --example dump_candidates -- MODEL_DIR DATA_DIR OUT.jsonl [all] [input=WxH]`
//! runs the detector on the held-out frames of DATA_DIR (every frame with
//! `all`; frames resampled to WxH instead of the checkpoint's detection
//! size with `input=WxH`, as `slamdoom detect eval --input`) and writes one JSON line per frame: `{"frame": ..., "c": [[class,
//! score, x0, y0, x1, y1, iou], ...]}`, the candidates
//! [`Detector::scored_candidates`] gives `detect` (at most 400, score ≥
//! 0.01, heatmap × quality, boxes in frame pixels) with the second stage's
//! IoU of each (−1 without a stage). `detect` multiplies each score by
//! IoU^power and suppresses them with Soft-NMS.

use std::io::Write;
use std::path::PathBuf;

use slamdoom_detect::eval::{EVAL_MIN_SCORE, EVAL_TOP_K};
use slamdoom_detect::{Dataset, DetectOptions, Detector, Split};
use tch::Device;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [model, data, out, rest @ ..] = args.as_slice() else {
        return Err("usage: dump_candidates MODEL_DIR DATA_DIR OUT.jsonl [all] [input=WxH]".into());
    };
    let split = if rest.iter().any(|a| a == "all") { None } else { Some(Split::Val) };
    let input = match rest.iter().find_map(|a| a.strip_prefix("input=")) {
        Some(s) => {
            let (w, h) = slamdoom_core::image::parse_wxh(s)?;
            Some([w, h])
        }
        None => None,
    };
    let ds = Dataset::open(&PathBuf::from(data))?;
    let mut det = Detector::load(&PathBuf::from(model), Device::Cpu)?;
    det.configure(DetectOptions { input, ..DetectOptions::default() })?;
    det.meta.check_frames(&ds)?;
    let mut w = std::io::BufWriter::new(std::fs::File::create(out)?);
    let recs = ds.split(split);
    for (i, r) in recs.iter().enumerate() {
        let rgb = ds.load_rgb(r)?;
        let depth = if det.meta.depth { Some(ds.load_depth(r)?) } else { None };
        let (w_, h_) = (ds.meta.width, ds.meta.height);
        let slamdoom_detect::Candidates { dets: cands, ious, .. } =
            det.scored_candidates(&rgb, depth.as_deref(), w_, h_, EVAL_TOP_K, EVAL_MIN_SCORE, true)?;
        let rows: Vec<[f32; 7]> = cands
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let q = ious.as_ref().and_then(|q| q.get(k).copied()).unwrap_or(-1.0);
                let b = c.bbox;
                [c.class as f32, c.score, b.x0, b.y0, b.x1, b.y1, q]
            })
            .collect();
        writeln!(w, "{}", serde_json::json!({ "frame": r.frame, "c": rows }))?;
        if (i + 1) % 500 == 0 {
            eprintln!("{}/{} frames", i + 1, recs.len());
        }
    }
    w.flush()?;
    Ok(())
}
