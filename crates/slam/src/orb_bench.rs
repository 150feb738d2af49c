//! The ORB extractor's speed on grey frames, next to OpenCV's ORB on the
//! same frames in the same call (`slamdoom bench orb`, and the `orb_speed`
//! example on stored PNG frames).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use serde::Serialize;

use crate::orb::{OrbConfig, OrbExtractor};

/// Timed passes over the frames (each frame is extracted this often).
pub const ROUNDS: usize = 3;

/// One grey frame: pixels, width, height.
pub type GrayFrame = (Vec<u8>, usize, usize);

/// What [`time_extraction`] measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OrbTiming {
    /// Frames timed.
    pub frames: usize,
    /// Passes over them.
    pub rounds: usize,
    /// Frame size, `WxH`.
    pub size: String,
    /// Median ms per frame over every pass.
    pub extract_ms_median: f64,
    /// 95th percentile ms per frame.
    pub extract_ms_p95: f64,
    /// Mean keypoints per frame.
    pub features_mean: f64,
    /// FNV-1a over every keypoint and descriptor of the first pass, in hex:
    /// equal checksums mean that a speed change left the features alone,
    /// bit for bit.
    pub features_checksum: String,
}

/// Times an extractor of settings `cfg` on `frames`, [`ROUNDS`] passes,
/// one thread. `None` without frames.
pub fn time_extraction(frames: &[GrayFrame], cfg: OrbConfig) -> Option<OrbTiming> {
    let first = frames.first()?;
    let mut orb = OrbExtractor::new(cfg);
    let mut times = Vec::with_capacity(ROUNDS * frames.len());
    let mut features = 0usize;
    let mut checksum: u64 = 0xcbf2_9ce4_8422_2325;
    let mut mix = |v: u64| {
        for b in v.to_le_bytes() {
            checksum = (checksum ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    };
    for round in 0..ROUNDS {
        for (g, w, h) in frames {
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
    Some(OrbTiming {
        frames: frames.len(),
        rounds: ROUNDS,
        size: format!("{}x{}", first.1, first.2),
        extract_ms_median: q(0.5),
        extract_ms_p95: q(0.95),
        features_mean: features as f64 / frames.len() as f64,
        features_checksum: format!("{checksum:016x}"),
    })
}

/// OpenCV's `ORB_create(1000, 1.2, 8)` on the PNG frames at `paths`, one
/// thread, [`ROUNDS`] passes, in `python` (which must import `cv2`: it is
/// not part of the project's venv). Prints and returns its JSON
/// (`extract_ms_median`, `extract_ms_p95`, `features_mean`, `cv2`).
///
/// # Errors
/// A message saying why it did not run (no `cv2`, say).
pub fn opencv_reference(python: &Path, paths: &[PathBuf]) -> Result<serde_json::Value, String> {
    const SCRIPT: &str = r#"
import sys, time, json, cv2
cv2.setNumThreads(1)
rounds, paths = int(sys.argv[1]), sys.argv[2:]
imgs = [cv2.imread(p, cv2.IMREAD_GRAYSCALE) for p in paths]
orb = cv2.ORB_create(nfeatures=1000, scaleFactor=1.2, nlevels=8)
ts, nf = [], 0
for r in range(rounds):
    for im in imgs:
        t = time.perf_counter(); k, d = orb.detectAndCompute(im, None); ts.append((time.perf_counter() - t) * 1e3)
        nf += len(k) if r == 0 else 0
ts.sort()
print(json.dumps({"extract_ms_median": ts[len(ts) // 2], "extract_ms_p95": ts[int((len(ts) - 1) * 0.95)],
                  "features_mean": nf / len(imgs), "cv2": cv2.__version__}))
"#;
    let o = Command::new(python)
        .arg("-c")
        .arg(SCRIPT)
        .arg(ROUNDS.to_string())
        .args(paths)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("cannot start {}: {e}", python.display()))?;
    if !o.status.success() {
        let err = String::from_utf8_lossy(&o.stderr);
        return Err(err.trim().lines().last().unwrap_or("failed").to_string());
    }
    serde_json::from_slice(&o.stdout).map_err(|e| format!("unreadable output: {e}"))
}

/// The report: our timing, OpenCV's (or why it did not run) and the ratio
/// of the medians (ours / OpenCV's).
pub fn report(ours: &OrbTiming, opencv: Result<serde_json::Value, String>) -> serde_json::Value {
    let mut out = serde_json::to_value(ours).unwrap_or_default();
    match opencv {
        Ok(r) => {
            if let Some(theirs) = r["extract_ms_median"].as_f64() {
                out["ratio_vs_opencv"] = (ours.extract_ms_median / theirs).into();
            }
            out["opencv"] = r;
        }
        Err(why) => out["opencv"] = format!("not run: {why}").into(),
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timing_counts_every_frame_and_pass_and_hashes_the_features() {
        let (w, h) = (96, 80);
        // A checkerboard of 8-pixel squares: corners everywhere.
        let img: Vec<u8> = (0..w * h).map(|i| if ((i % w) / 8 + (i / w) / 8) % 2 == 0 { 40 } else { 200 }).collect();
        let frames = vec![(img.clone(), w, h), (img, w, h)];
        let t = time_extraction(&frames, OrbConfig::default()).expect("frames");
        assert_eq!((t.frames, t.rounds, t.size.as_str()), (2, ROUNDS, "96x80"));
        assert!(t.features_mean > 10.0, "{}", t.features_mean);
        assert!(t.extract_ms_median > 0.0 && t.extract_ms_p95 >= t.extract_ms_median);
        // The same frames give the same checksum; a changed frame another.
        assert_eq!(
            time_extraction(&frames, OrbConfig::default()).expect("frames").features_checksum,
            t.features_checksum
        );
        let mut other = frames.clone();
        other[1].0[w * 40 + 40] = 0;
        assert_ne!(
            time_extraction(&other, OrbConfig::default()).expect("frames").features_checksum,
            t.features_checksum
        );
        assert!(time_extraction(&[], OrbConfig::default()).is_none());
        let r = report(&t, Err("no cv2".into()));
        assert_eq!(r["opencv"], "not run: no cv2");
        let r = report(&t, Ok(serde_json::json!({"extract_ms_median": t.extract_ms_median / 2.0})));
        assert!((r["ratio_vs_opencv"].as_f64().expect("ratio") - 2.0).abs() < 1e-9);
    }
}
