//! Learning-curve PNGs, drawn directly into a bitmap (no font or plotting
//! library needed on the machine): axes with numbered ticks from a built-in
//! 3x5 digit font, one smoothed curve per run, each run's colour listed in
//! the legend file beside the PNG.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

const W: usize = 720;
const H: usize = 420;
const L: usize = 60; // left margin
const B: usize = 40; // bottom margin
const T: usize = 20;
const R: usize = 20;
const COLOURS: [[u8; 3]; 6] =
    [[31, 119, 180], [214, 39, 40], [44, 160, 44], [148, 103, 189], [255, 127, 14], [23, 190, 207]];

/// 3x5 glyphs for tick labels.
fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        'k' => [4, 5, 6, 5, 5],
        _ => [0; 5],
    }
}

struct Img(Vec<u8>);

impl Img {
    fn put(&mut self, x: usize, y: usize, c: [u8; 3]) {
        if x < W && y < H {
            self.0[(y * W + x) * 3..(y * W + x) * 3 + 3].copy_from_slice(&c);
        }
    }
    fn text(&mut self, x: usize, y: usize, s: &str, scale: usize) {
        for (i, ch) in s.chars().enumerate() {
            for (row, bits) in glyph(ch).iter().enumerate() {
                for col in 0..3 {
                    if bits >> (2 - col) & 1 == 1 {
                        for dy in 0..scale {
                            for dx in 0..scale {
                                self.put(x + (i * 4 + col) * scale + dx, y + row * scale + dy, [0, 0, 0]);
                            }
                        }
                    }
                }
            }
        }
    }
    fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: [u8; 3]) {
        let n = ((x1 - x0).abs().max((y1 - y0).abs()) as usize).max(1);
        for i in 0..=n {
            let t = i as f64 / n as f64;
            let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
            if x >= 0.0 && y >= 0.0 {
                self.put(x as usize, y as usize, c);
                self.put(x as usize, y as usize + 1, c);
            }
        }
    }
}

fn fmt_tick(v: f64) -> String {
    if v.abs() >= 1000.0 {
        format!("{}k", (v / 1000.0).round())
    } else if v.abs() >= 10.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

/// (step, episode reward) of a run, from its episodes.csv.
fn episodes(run: &Path) -> Result<Vec<(f64, f64)>> {
    let p = run.join("episodes.csv");
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    Ok(text
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((f.first()?.parse().ok()?, f.get(3)?.parse().ok()?))
        })
        .collect())
}

/// Moving average over `w` episodes.
fn smooth(v: &[(f64, f64)], w: usize) -> Vec<(f64, f64)> {
    (0..v.len())
        .map(|i| {
            let lo = i.saturating_sub(w - 1);
            let s = &v[lo..=i];
            (v[i].0, s.iter().map(|p| p.1).sum::<f64>() / s.len() as f64)
        })
        .collect()
}

/// The experiment name of a run (its config's `name`), so that seeds of one
/// experiment are grouped; the directory name when there is no config.
fn experiment(run: &Path) -> String {
    std::fs::read_to_string(run.join("config.toml"))
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
        .and_then(|t| t.get("name").and_then(|v| v.as_str()).map(str::to_owned))
        .unwrap_or_else(|| run.display().to_string())
}

/// Linear interpolation of a curve sorted by x.
fn interp(c: &[(f64, f64)], x: f64) -> f64 {
    match c.iter().position(|p| p.0 >= x) {
        Some(0) => c[0].1,
        Some(i) => {
            let (a, b) = (c[i - 1], c[i]);
            if b.0 - a.0 < 1e-9 { b.1 } else { a.1 + (b.1 - a.1) * (x - a.0) / (b.0 - a.0) }
        }
        None => c.last().map_or(0.0, |p| p.1),
    }
}

/// One experiment's curve: mean over its runs (seeds) and the band of one
/// standard deviation, on a common grid of steps.
struct Curve {
    name: String,
    runs: usize,
    pts: Vec<(f64, f64, f64)>,
}

/// Smoothed (step, reward) points of one run.
type Series = Vec<(f64, f64)>;

fn curves(runs: &[PathBuf]) -> Result<Vec<Curve>> {
    let mut groups: Vec<(String, Vec<Series>)> = Vec::new();
    for r in runs {
        let e = episodes(r)?;
        if e.is_empty() {
            continue;
        }
        let name = experiment(r);
        let s = smooth(&e, 20);
        match groups.iter_mut().find(|g| g.0 == name) {
            Some(g) => g.1.push(s),
            None => groups.push((name, vec![s])),
        }
    }
    Ok(groups
        .into_iter()
        .map(|(name, rs)| {
            let x_end = rs.iter().map(|c| c.last().map_or(0.0, |p| p.0)).fold(f64::INFINITY, f64::min);
            let x_start = rs.iter().map(|c| c[0].0).fold(0.0, f64::max);
            let n = 200;
            let pts = (0..=n)
                .map(|i| {
                    let x = x_start + (x_end - x_start) * i as f64 / n as f64;
                    let ys: Vec<f64> = rs.iter().map(|c| interp(c, x)).collect();
                    let m = ys.iter().sum::<f64>() / ys.len() as f64;
                    let sd = (ys.iter().map(|y| (y - m).powi(2)).sum::<f64>() / ys.len() as f64).sqrt();
                    (x, m, sd)
                })
                .collect();
            Curve { name, runs: rs.len(), pts }
        })
        .collect())
}

/// Draws each experiment's smoothed episode reward into `out`: the mean over
/// its runs (seeds) as a line, plus or minus one standard deviation as a band.
pub fn plot_runs(runs: &[PathBuf], out: &Path) -> Result<()> {
    let series = curves(runs)?;
    if series.is_empty() {
        bail!("no finished episodes to plot in {runs:?}");
    }
    let (mut x1, mut y0, mut y1) = (f64::MIN, f64::MAX, f64::MIN);
    for &(x, m, sd) in series.iter().flat_map(|c| c.pts.iter()) {
        x1 = x1.max(x);
        y0 = y0.min(m - sd);
        y1 = y1.max(m + sd);
    }
    let x0 = 0.0;
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if y1 - y0 < 1e-6 {
        y1 = y0 + 1.0;
    }
    let pad = (y1 - y0) * 0.05;
    let (y0, y1) = (y0 - pad, y1 + pad);
    let mut img = Img(vec![255; W * H * 3]);
    let px = |x: f64| L as f64 + (x - x0) / (x1 - x0) * (W - L - R) as f64;
    let py = |y: f64| (H - B) as f64 - (y - y0) / (y1 - y0) * (H - B - T) as f64;
    for i in 0..=5 {
        let (xv, yv) = (x0 + (x1 - x0) * i as f64 / 5.0, y0 + (y1 - y0) * i as f64 / 5.0);
        img.line((px(xv), T as f64), (px(xv), (H - B) as f64), [225, 225, 225]);
        img.line((L as f64, py(yv)), ((W - R) as f64, py(yv)), [225, 225, 225]);
        img.text((px(xv) as usize).saturating_sub(8), H - B + 8, &fmt_tick(xv), 2);
        img.text(4, (py(yv) as usize).saturating_sub(5), &fmt_tick(yv), 2);
    }
    let mut legend = String::from(
        "# x: environment steps; y: episode reward, mean of the last 20 episodes;\n# line: mean over runs, band: +- one std over runs\n",
    );
    for (k, c) in series.iter().enumerate() {
        let col = COLOURS[k % COLOURS.len()];
        let light = col.map(|v| (v as u16 + 3 * 255).div_euclid(4) as u8);
        if c.runs > 1 {
            for &(x, m, sd) in &c.pts {
                img.line((px(x), py(m + sd)), (px(x), py(m - sd)), light);
            }
        }
        for w in c.pts.windows(2) {
            img.line((px(w[0].0), py(w[0].1)), (px(w[1].0), py(w[1].1)), col);
        }
        legend.push_str(&format!("{} ({} runs) rgb({},{},{})\n", c.name, c.runs, col[0], col[1], col[2]));
    }
    img.line((L as f64, T as f64), (L as f64, (H - B) as f64), [0, 0, 0]);
    img.line((L as f64, (H - B) as f64), ((W - R) as f64, (H - B) as f64), [0, 0, 0]);
    image::save_buffer(out, &img.0, W as u32, H as u32, image::ExtendedColorType::Rgb8)
        .with_context(|| format!("writing {}", out.display()))?;
    std::fs::write(out.with_extension("legend.txt"), legend)?;
    Ok(())
}

/// `runs/X/learning_curve.png` of one run.
pub fn learning_curve(run: &Path) -> Result<()> {
    match plot_runs(&[run.to_path_buf()], &run.join("learning_curve.png")) {
        Err(e) if e.to_string().contains("no finished episodes") => {
            tracing::warn!("no finished episode yet: no learning curve");
            Ok(())
        }
        r => r,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smoothing_and_interpolation_known_answers() {
        let v = [(0.0, 0.0), (10.0, 2.0), (20.0, 4.0)];
        assert_eq!(smooth(&v, 2), vec![(0.0, 0.0), (10.0, 1.0), (20.0, 3.0)]);
        assert_eq!(interp(&v, 5.0), 1.0);
        assert_eq!(interp(&v, -1.0), 0.0);
        assert_eq!(interp(&v, 99.0), 4.0);
    }

    #[test]
    fn seeds_of_one_experiment_make_one_band() {
        let root = std::env::temp_dir().join(format!("slamdoom-plot-{}", std::process::id()));
        let mk = |dir: &str, name: &str, off: f64| {
            let d = root.join(dir);
            std::fs::create_dir_all(&d).expect("dir");
            std::fs::write(d.join("config.toml"), format!("name = '{name}'\n")).expect("cfg");
            let mut csv = String::from("step,episode,slot,reward,kills,steps,final_health,died\n");
            for i in 0..50 {
                csv.push_str(&format!("{},{i},0,{},0,10,100,1\n", i * 100, off + i as f64 * 0.1));
            }
            std::fs::write(d.join("episodes.csv"), csv).expect("csv");
            d
        };
        let runs = vec![mk("a1", "a", 0.0), mk("a2", "a", 1.0), mk("b1", "b", 5.0)];
        let cs = curves(&runs).expect("curves");
        assert_eq!(cs.len(), 2);
        assert_eq!((cs[0].runs, cs[1].runs), (2, 1));
        // Two seeds 1.0 apart: the std over runs is 0.5 everywhere.
        assert!(cs[0].pts.iter().all(|p| (p.2 - 0.5).abs() < 1e-9));
        let out = root.join("p.png");
        plot_runs(&runs, &out).expect("plot");
        assert!(std::fs::metadata(&out).expect("png").len() > 1000);
        let _ = std::fs::remove_dir_all(root);
    }
}
