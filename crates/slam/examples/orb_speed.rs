//! Speed of the ORB extractor on real Doom frames: loads PNG frames (e.g.
//! the detector dataset's `data/det/frames`, 320x240), extracts ORB
//! features from each a few times over, and prints one JSON object with
//! the median and 95th-percentile ms per frame and the mean feature count.
//! With `--opencv` it also times OpenCV's ORB (same settings: 1000
//! features, 8 levels, scale 1.2) on the same frames in the venv's Python,
//! when `cv2` is importable there.
//! `cargo run --release -p slamdoom-slam --example orb_speed -- data/det/frames 200 [--opencv]`

use std::path::PathBuf;
use std::time::Instant;

use slamdoom_slam::orb::{OrbConfig, OrbExtractor};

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
    if paths.is_empty() {
        return Err(format!("no PNG frames in {}", dir.display()).into());
    }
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
    let mut orb = OrbExtractor::new(OrbConfig::default());
    let mut times = Vec::new();
    let mut features = 0usize;
    // FNV-1a over every keypoint and descriptor of the first round: equal
    // checksums mean a speed change left the features bit for bit alone.
    let mut checksum: u64 = 0xcbf2_9ce4_8422_2325;
    let mut mix = |v: u64| {
        for b in v.to_le_bytes() {
            checksum = (checksum ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    };
    const ROUNDS: usize = 3;
    for round in 0..ROUNDS {
        for (g, w, h) in &frames {
            let t0 = Instant::now();
            let f = orb.extract(g, *w, *h);
            times.push(t0.elapsed().as_secs_f64() * 1e3);
            if round == 0 {
                features += f.keypoints.len();
                for (k, d) in f.keypoints.iter().zip(&f.descriptors) {
                    mix(u64::from(k.x.to_bits()) << 32 | u64::from(k.y.to_bits()));
                    mix(u64::from(k.angle.to_bits()) << 32 | u64::from(k.score) << 8 | u64::from(k.level));
                    d.iter().for_each(|&w| mix(w));
                }
            }
        }
    }
    times.sort_by(f64::total_cmp);
    let q = |f: f64| times[((times.len() - 1) as f64 * f).round() as usize];
    let mut out = serde_json::json!({
        "frames": frames.len(),
        "rounds": ROUNDS,
        "size": format!("{}x{}", frames[0].1, frames[0].2),
        "extract_ms_median": q(0.5),
        "extract_ms_p95": q(0.95),
        "features_mean": features as f64 / frames.len() as f64,
        "features_checksum": format!("{checksum:016x}"),
    });
    if opencv {
        let venv = std::env::var("SLAMDOOM_VENV").unwrap_or_else(|_| ".venv".into());
        let script = r#"
import sys, time, json, cv2
cv2.setNumThreads(1)
paths = sys.argv[1:]
imgs = [cv2.imread(p, cv2.IMREAD_GRAYSCALE) for p in paths]
orb = cv2.ORB_create(nfeatures=1000, scaleFactor=1.2, nlevels=8)
ts, nf = [], 0
for r in range(3):
    for im in imgs:
        t = time.perf_counter(); k, d = orb.detectAndCompute(im, None); ts.append((time.perf_counter() - t) * 1e3)
        nf += len(k) if r == 0 else 0
ts.sort()
print(json.dumps({"extract_ms_median": ts[len(ts) // 2], "extract_ms_p95": ts[int((len(ts) - 1) * 0.95)],
                  "features_mean": nf / len(imgs), "cv2": cv2.__version__}))
"#;
        let o =
            std::process::Command::new(format!("{venv}/bin/python")).arg("-c").arg(script).args(&picked).output()?;
        if o.status.success() {
            let r: serde_json::Value = serde_json::from_slice(&o.stdout)?;
            let ratio = out["extract_ms_median"].as_f64().unwrap_or(f64::NAN)
                / r["extract_ms_median"].as_f64().unwrap_or(f64::NAN);
            out["opencv"] = r;
            out["ratio_vs_opencv"] = ratio.into();
        } else {
            out["opencv"] = format!("not run: {}", String::from_utf8_lossy(&o.stderr).trim()).into();
        }
    }
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
