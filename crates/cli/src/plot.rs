//! Learning curves and bar charts as PNGs, drawn directly into a bitmap:
//! axes with numbered ticks, a title, axis labels and a legend in the
//! public-domain 8x8 font of the `font8x8` crate (no font or plotting
//! library needed on the machine).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use font8x8::UnicodeFonts;

const W: usize = 960;
const H: usize = 540;
const L: usize = 84; // left margin
const B: usize = 64; // bottom margin
const T: usize = 48; // top margin (title)
const R: usize = 230; // right margin (legend)
const COLOURS: [[u8; 3]; 6] =
    [[31, 119, 180], [214, 39, 40], [44, 160, 44], [148, 103, 189], [255, 127, 14], [23, 190, 207]];
const BLACK: [u8; 3] = [0, 0, 0];
const GRID: [u8; 3] = [225, 225, 225];

/// An RGB canvas of W x H and its bottom margin (B, or taller for a bar
/// chart's labels).
struct Img(Vec<u8>, usize);

impl Img {
    fn new() -> Self {
        Img(vec![255; W * H * 3], B)
    }
    fn put(&mut self, x: usize, y: usize, c: [u8; 3]) {
        if x < W && y < H {
            self.0[(y * W + x) * 3..(y * W + x) * 3 + 3].copy_from_slice(&c);
        }
    }
    /// Text with its top-left corner at (x, y), 8 * scale pixels a glyph.
    fn text(&mut self, x: usize, y: usize, s: &str, scale: usize, c: [u8; 3]) {
        for (i, ch) in s.chars().enumerate() {
            let rows = font8x8::BASIC_FONTS.get(ch).unwrap_or([0; 8]);
            for (row, bits) in rows.iter().enumerate() {
                for col in 0..8 {
                    if bits >> col & 1 == 1 {
                        for d in 0..scale * scale {
                            self.put(x + (i * 8 + col) * scale + d % scale, y + row * scale + d / scale, c);
                        }
                    }
                }
            }
        }
    }
    /// Text read bottom to top, its first glyph's bottom-left at (x, y).
    fn text_up(&mut self, x: usize, y: usize, s: &str, c: [u8; 3]) {
        for (i, ch) in s.chars().enumerate() {
            let rows = font8x8::BASIC_FONTS.get(ch).unwrap_or([0; 8]);
            for (row, bits) in rows.iter().enumerate() {
                for col in 0..8 {
                    if bits >> col & 1 == 1 {
                        self.put(x + row, (y + 8).saturating_sub(i * 8 + col + 8), c);
                    }
                }
            }
        }
    }
    /// Pixel width of `s` at `scale`.
    fn width(s: &str, scale: usize) -> usize {
        s.chars().count() * 8 * scale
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
    fn rect(&mut self, x0: usize, y0: usize, x1: usize, y1: usize, c: [u8; 3]) {
        for y in y0.min(y1)..y0.max(y1) {
            for x in x0..x1 {
                self.put(x, y, c);
            }
        }
    }
    /// The title centred above the plot, the x label below it, the y label
    /// up the left edge.
    fn frame(&mut self, title: &str, x_label: &str, y_label: &str) {
        let tw = Img::width(title, 2);
        self.text(((W - R + L) / 2).saturating_sub(tw / 2).max(4), 14, title, 2, BLACK);
        let xw = Img::width(x_label, 1);
        self.text(((W - R + L) / 2).saturating_sub(xw / 2), H - 22, x_label, 1, BLACK);
        let yw = Img::width(y_label, 1);
        self.text_up(6, (T + (H - self.1 - T) / 2 + yw / 2).min(H - 8), y_label, BLACK);
        self.line((L as f64, T as f64), (L as f64, (H - self.1) as f64), BLACK);
        self.line((L as f64, (H - self.1) as f64), ((W - R) as f64, (H - self.1) as f64), BLACK);
    }
    /// One legend entry in the right margin: a swatch, the text, and a
    /// second line of detail in grey.
    fn legend(&mut self, k: usize, text: &str, detail: &str, c: [u8; 3]) {
        let y = T + 8 + k * 30;
        let fit = |s: &str| s.chars().take((R - 46) / 8).collect::<String>();
        self.rect(W - R + 14, y, W - R + 34, y + 8, c);
        self.text(W - R + 40, y, &fit(text), 1, BLACK);
        self.text(W - R + 40, y + 11, &fit(detail), 1, [110, 110, 110]);
    }
    fn save(&self, out: &Path) -> Result<()> {
        image::save_buffer(out, &self.0, W as u32, H as u32, image::ExtendedColorType::Rgb8)
            .with_context(|| format!("writing {}", out.display()))
    }
}

fn fmt_tick(v: f64) -> String {
    if v.abs() >= 1e6 {
        format!("{}M", ((v / 1e5).round() / 10.0))
    } else if v.abs() >= 1000.0 {
        format!("{}k", (v / 1000.0).round())
    } else if v.abs() >= 10.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

/// What a learning curve shows of each training episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Metric {
    /// The episode's reward.
    Reward,
    /// The steps the agent lived (the episode's length).
    StepsLived,
}

impl Metric {
    /// The column of episodes.csv.
    fn column(self) -> usize {
        match self {
            Metric::Reward => 3,
            Metric::StepsLived => 5,
        }
    }
    fn label(self) -> &'static str {
        match self {
            Metric::Reward => "episode reward (mean of the last 20 training episodes)",
            Metric::StepsLived => "steps lived (mean of the last 20 training episodes)",
        }
    }
}

/// (step, metric) of each training episode of a run, from its episodes.csv.
fn episodes(run: &Path, metric: Metric) -> Result<Vec<(f64, f64)>> {
    let p = run.join("episodes.csv");
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    Ok(text
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((f.first()?.parse().ok()?, f.get(metric.column())?.parse().ok()?))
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

fn curves(runs: &[PathBuf], metric: Metric) -> Result<Vec<Curve>> {
    let mut groups: Vec<(String, Vec<Series>)> = Vec::new();
    for r in runs {
        let e = episodes(r, metric)?;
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
    plot_curves(runs, out, "Learning curves", Metric::Reward)
}

/// Draws each experiment's smoothed `metric` per training episode into
/// `out` under `title`: the mean over its runs (seeds) as a line, plus or
/// minus one standard deviation across them as a band, each experiment
/// named in the legend with its number of runs.
pub fn plot_curves(runs: &[PathBuf], out: &Path, title: &str, metric: Metric) -> Result<()> {
    let series = curves(runs, metric)?;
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
    let mut img = Img::new();
    let px = |x: f64| L as f64 + (x - x0) / (x1 - x0) * (W - L - R) as f64;
    let py = |y: f64| (H - B) as f64 - (y - y0) / (y1 - y0) * (H - B - T) as f64;
    for i in 0..=5 {
        let (xv, yv) = (x0 + (x1 - x0) * i as f64 / 5.0, y0 + (y1 - y0) * i as f64 / 5.0);
        img.line((px(xv), T as f64), (px(xv), (H - B) as f64), GRID);
        img.line((L as f64, py(yv)), ((W - R) as f64, py(yv)), GRID);
        let (xt, yt) = (fmt_tick(xv), fmt_tick(yv));
        img.text((px(xv) as usize).saturating_sub(Img::width(&xt, 1) / 2), H - B + 8, &xt, 1, BLACK);
        img.text(L.saturating_sub(Img::width(&yt, 1) + 6), (py(yv) as usize).saturating_sub(4), &yt, 1, BLACK);
    }
    for (k, c) in series.iter().enumerate() {
        let col = COLOURS[k % COLOURS.len()];
        let light = col.map(|v| (v as u16 + 3 * 255).div_euclid(4) as u8);
        if c.runs > 1 {
            for &(x, m, sd) in &c.pts {
                img.line((px(x), py(m + sd)), (px(x), py(m - sd)), light);
            }
        }
    }
    for (k, c) in series.iter().enumerate() {
        let col = COLOURS[k % COLOURS.len()];
        for w in c.pts.windows(2) {
            img.line((px(w[0].0), py(w[0].1)), (px(w[1].0), py(w[1].1)), col);
        }
        let seeds = if c.runs == 1 { "1 run".to_owned() } else { format!("{} runs, band: 1 sd", c.runs) };
        img.legend(k, &c.name, &seeds, col);
    }
    img.frame(title, "environment steps", metric.label());
    img.save(out)
}

/// One bar of [`bar_chart`].
#[derive(Clone, Debug)]
pub struct Bar {
    /// The bar's name, under it.
    pub label: String,
    /// Its height; `None` draws no bar (e.g. a row not run).
    pub value: Option<f64>,
    /// An error bar, [low, high].
    pub interval: Option<[f64; 2]>,
    /// A reference value marked across the bar (e.g. the paper's).
    pub reference: Option<f64>,
}

/// A bar chart: one bar per entry with its error bar, a black mark at each
/// reference value, and a legend saying what each means.
pub fn bar_chart(bars: &[Bar], out: &Path, title: &str, y_label: &str, legend: [(&str, &str); 3]) -> Result<()> {
    if bars.is_empty() {
        bail!("no bars to draw");
    }
    let vals = bars.iter().flat_map(|b| {
        b.value.into_iter().chain(b.interval.into_iter().flatten()).chain(b.reference).filter(|v| v.is_finite())
    });
    let (lo, hi) = vals.fold((0.0f64, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
    let (y0, y1) = (lo - (hi - lo).max(1.0) * 0.05, hi + (hi - lo).max(1.0) * 0.08);
    let mut img = Img::new();
    // A bottom margin the longest label fits in, read upwards (at most
    // half the picture).
    let longest = bars.iter().map(|b| Img::width(&b.label, 1)).max().unwrap_or(0);
    img.1 = (longest + 12).clamp(B, H / 2);
    let bm = img.1;
    let py = |y: f64| (H - bm) as f64 - (y - y0) / (y1 - y0) * (H - bm - T) as f64;
    for i in 0..=5 {
        let yv = y0 + (y1 - y0) * i as f64 / 5.0;
        img.line((L as f64, py(yv)), ((W - R) as f64, py(yv)), GRID);
        let yt = fmt_tick(yv);
        img.text(L.saturating_sub(Img::width(&yt, 1) + 6), (py(yv) as usize).saturating_sub(4), &yt, 1, BLACK);
    }
    img.line((L as f64, py(0.0)), ((W - R) as f64, py(0.0)), [150, 150, 150]);
    let slot = (W - L - R) as f64 / bars.len() as f64;
    let bar_col = COLOURS[0];
    for (i, b) in bars.iter().enumerate() {
        let cx = L as f64 + slot * (i as f64 + 0.5);
        let half = (slot * 0.32).max(2.0);
        if let Some(v) = b.value.filter(|v| v.is_finite()) {
            img.rect((cx - half) as usize, py(0.0) as usize, (cx + half) as usize, py(v) as usize, bar_col);
        }
        if let Some([a, z]) = b.interval.filter(|iv| iv.iter().all(|v| v.is_finite())) {
            img.line((cx, py(a)), (cx, py(z)), BLACK);
            img.line((cx - half / 2.0, py(a)), (cx + half / 2.0, py(a)), BLACK);
            img.line((cx - half / 2.0, py(z)), (cx + half / 2.0, py(z)), BLACK);
        }
        if let Some(r) = b.reference {
            for d in 0..3 {
                img.line(
                    (cx - half - 3.0, py(r) + d as f64 - 1.0),
                    (cx + half + 3.0, py(r) + d as f64 - 1.0),
                    COLOURS[1],
                );
            }
        }
        // Labels under the bars, read upwards so that long names fit.
        let lw = Img::width(&b.label, 1);
        img.text_up((cx as usize).saturating_sub(4), H - bm + 4 + lw.min(bm - 8), &b.label, BLACK);
    }
    img.legend(0, legend[0].0, legend[0].1, bar_col);
    img.legend(1, legend[1].0, legend[1].1, BLACK);
    img.legend(2, legend[2].0, legend[2].1, COLOURS[1]);
    img.frame(title, "", y_label);
    img.save(out)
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
    fn text_is_drawn_in_the_font() {
        let mut img = Img::new();
        img.text(0, 0, "A", 1, BLACK);
        let ink = |img: &Img| img.0.chunks(3).filter(|p| p[0] == 0).count();
        let a = ink(&img);
        // font8x8's 'A': 0x0C, 0x1E, 0x33, 0x33, 0x3F, 0x33, 0x33, 0x00.
        let bits: u32 = [0x0Cu8, 0x1E, 0x33, 0x33, 0x3F, 0x33, 0x33, 0x00].iter().map(|b| b.count_ones()).sum();
        assert_eq!(a as u32, bits);
        // The top row of 'A' (0x0C): pixels 2 and 3 from the left.
        assert_eq!(&img.0[2 * 3..2 * 3 + 3], &BLACK);
        assert_eq!(&img.0[3 * 3..3 * 3 + 3], &BLACK);
        assert_eq!(&img.0[0..3], &[255, 255, 255]);
        img.text_up(100, 100, "A", BLACK);
        assert_eq!(ink(&img), 2 * a, "rotated, the same ink");
    }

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
        let cs = curves(&runs, Metric::Reward).expect("curves");
        assert_eq!(cs.len(), 2);
        assert_eq!((cs[0].runs, cs[1].runs), (2, 1));
        // Two seeds 1.0 apart: the std over runs is 0.5 everywhere.
        assert!(cs[0].pts.iter().all(|p| (p.2 - 0.5).abs() < 1e-9));
        let out = root.join("p.png");
        plot_runs(&runs, &out).expect("plot");
        assert!(std::fs::metadata(&out).expect("png").len() > 1000);
        // The steps-lived column: 10 in every episode.
        let cs = curves(&runs, Metric::StepsLived).expect("curves");
        assert!(cs.iter().all(|c| c.pts.iter().all(|p| (p.1 - 10.0).abs() < 1e-9)));
        // A bar chart with a missing bar, an interval and a reference.
        let bars = vec![
            Bar { label: "a".into(), value: Some(1.0), interval: Some([0.5, 1.5]), reference: Some(2.0) },
            Bar { label: "not run".into(), value: None, interval: None, reference: Some(3.0) },
        ];
        let out = root.join("bars.png");
        bar_chart(&bars, &out, "t", "y", [("ours", ""), ("95% CI", ""), ("paper", "")]).expect("bars");
        assert!(std::fs::metadata(&out).expect("png").len() > 1000);
        let _ = std::fs::remove_dir_all(root);
    }
}
