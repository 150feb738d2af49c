//! Speed of the ORB extractor on stored Doom frames: loads PNG frames
//! (e.g. a detector dataset's `frames/`, 320x240), times the extractor on
//! them (`slamdoom_slam::orb_bench`) and prints one JSON object with the
//! median and 95th-percentile ms per frame, the mean feature count and a
//! checksum of the features. With `--opencv` it also times OpenCV's ORB
//! (same settings: 1000 features, 8 levels, scale 1.2) on the same frames
//! in the venv's Python, when `cv2` is importable there. `slamdoom bench
//! orb` does the same on frames it plays itself.
//! `cargo run --release -p slamdoom-slam --example orb_speed -- data/det/frames 200 [--opencv]`

use std::path::PathBuf;

use slamdoom_slam::orb_bench;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = PathBuf::from(args.first().map_or("data/det/frames", String::as_str));
    let n: usize = args.get(1).map_or(Ok(200), |s| s.parse())?;
    let opencv = args.iter().any(|a| a == "--opencv");
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    paths.sort();
    let step = (paths.len() / n.max(1)).max(1);
    let picked: Vec<PathBuf> = paths.into_iter().step_by(step).take(n).collect();
    let mut frames = Vec::new();
    for p in &picked {
        let img = image::open(p)?.to_rgb8();
        let (w, h) = (img.width() as usize, img.height() as usize);
        let mut gray = Vec::new();
        slamdoom_core::image::rgb_to_gray(img.as_raw(), &mut gray);
        frames.push((gray, w, h));
    }
    let ours = orb_bench::time_extraction(&frames, Default::default())
        .ok_or_else(|| format!("no PNG frames in {}", dir.display()))?;
    let out = if opencv {
        let venv = std::env::var("SLAMDOOM_VENV").unwrap_or_else(|_| ".venv".into());
        orb_bench::report(&ours, orb_bench::opencv_reference(&PathBuf::from(format!("{venv}/bin/python")), &picked))
    } else {
        serde_json::to_value(&ours)?
    };
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
