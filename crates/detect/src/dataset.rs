//! The on-disk detection dataset: what `slamdoom detect dataset` writes and
//! training and evaluation read.
//!
//! ```text
//! DIR/meta.json          how it was made (scenario, resolution, rule, episodes)
//! DIR/index.jsonl        one line per frame: split, seed, step, files, boxes
//! DIR/frames/SEED_STEP.png   the RGB frame (lossless, ~40-90 KB at 320x240)
//! DIR/masks/SEED_STEP.png    class mask: 0 background, 1 + class index
//! ```
//! Frames are kept at the engine's resolution; a model reads them at its
//! own input size through [`downsample_chw`] (an integer factor smaller) or
//! [`AreaResize`] (any smaller size).

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use slamdoom_core::Observation;
use slamdoom_core::image::area_taps;

use crate::boxes::{GtBox, LabelRule, boxes_from_labels, class_mask, class_names};
use crate::error::{Error, Result};

/// Which part of the data a frame belongs to (chosen per episode seed, so
/// no episode is split across both).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Training frames.
    Train,
    /// Held-out frames.
    Val,
}

impl Split {
    /// The split's name as the index and the reports spell it ("train",
    /// "val"); a report over every frame says "all" instead.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
        }
    }
}

/// One episode of the dataset.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EpisodeMeta {
    /// Engine seed.
    pub seed: u64,
    /// Its split.
    pub split: Split,
    /// Policy that played it.
    pub policy: String,
    /// Played invulnerable.
    pub god: bool,
    /// Steps played.
    pub steps: u32,
    /// Frames kept.
    pub frames: u32,
}

/// How a dataset was made.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Meta {
    /// Format version.
    pub version: u32,
    /// Scenario played.
    pub scenario: String,
    /// Frame width.
    pub width: usize,
    /// Frame height.
    pub height: usize,
    /// Class names in index order.
    pub classes: Vec<String>,
    /// The difficult-box rule applied.
    pub rule: LabelRule,
    /// One frame kept every this many steps.
    pub every: u32,
    /// The episodes.
    pub episodes: Vec<EpisodeMeta>,
}

/// One frame's index line.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Record {
    /// Split.
    pub split: Split,
    /// Episode seed.
    pub seed: u64,
    /// Step within the episode.
    pub step: u32,
    /// RGB frame, relative to the dataset directory.
    pub frame: String,
    /// Class mask, relative to the dataset directory.
    pub mask: String,
    /// Depth buffer (the engine's u8 z-depth, see `docs/vizdoom-facts.md`),
    /// relative to the dataset directory; `None` in datasets written
    /// before depth was stored.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<String>,
    /// Ground-truth boxes in frame pixels.
    pub boxes: Vec<GtBox>,
}

const VERSION: u32 = 1;

/// Writes a dataset frame by frame.
pub struct Writer {
    dir: PathBuf,
    index: std::io::BufWriter<std::fs::File>,
    rule: LabelRule,
    /// Frames written.
    pub frames: usize,
}

impl Writer {
    /// Creates `dir` (refusing one that already holds a dataset).
    pub fn create(dir: &Path, rule: LabelRule) -> Result<Self> {
        if dir.join("index.jsonl").exists() {
            return Err(Error::Dataset(format!(
                "{} already holds a dataset: remove it or choose another --out",
                dir.display()
            )));
        }
        for sub in ["frames", "masks", "depth"] {
            let d = dir.join(sub);
            std::fs::create_dir_all(&d).map_err(|e| Error::io(&d, e))?;
        }
        let p = dir.join("index.jsonl.partial");
        let f = std::fs::File::create(&p).map_err(|e| Error::io(&p, e))?;
        Ok(Self { dir: dir.to_path_buf(), index: std::io::BufWriter::new(f), rule, frames: 0 })
    }

    /// Writes one observation (it needs its labels buffer); returns its boxes.
    pub fn write(&mut self, obs: &Observation, split: Split, seed: u64, step: u32) -> Result<Vec<GtBox>> {
        if obs.labels_buffer.is_none() {
            return Err(Error::Dataset("the observation has no labels buffer".into()));
        }
        let boxes = boxes_from_labels(obs, &self.rule);
        let name = format!("{seed:06}_{step:05}.png");
        let (frame, mask) = (format!("frames/{name}"), format!("masks/{name}"));
        let (w, h) = (obs.width as u32, obs.height as u32);
        let fp = self.dir.join(&frame);
        image::save_buffer(&fp, &obs.rgb, w, h, image::ExtendedColorType::Rgb8).map_err(|e| Error::image(&fp, e))?;
        let mp = self.dir.join(&mask);
        image::save_buffer(&mp, &class_mask(obs), w, h, image::ExtendedColorType::L8)
            .map_err(|e| Error::image(&mp, e))?;
        let depth = match obs.depth.as_deref() {
            Some(d) if d.len() == obs.width * obs.height => {
                let name = format!("depth/{name}");
                let dp = self.dir.join(&name);
                image::save_buffer(&dp, d, w, h, image::ExtendedColorType::L8).map_err(|e| Error::image(&dp, e))?;
                Some(name)
            }
            _ => None,
        };
        let rec = Record { split, seed, step, frame, mask, depth, boxes: boxes.clone() };
        let line = serde_json::to_string(&rec).map_err(|e| Error::Dataset(e.to_string()))?;
        writeln!(self.index, "{line}").map_err(|e| Error::io(&self.dir, e))?;
        self.frames += 1;
        Ok(boxes)
    }

    /// Writes `meta.json` and publishes the index (until then the directory
    /// holds only `index.jsonl.partial`, which readers refuse).
    pub fn finish(mut self, meta: &Meta) -> Result<()> {
        self.index.flush().map_err(|e| Error::io(&self.dir, e))?;
        let m = self.dir.join("meta.json");
        let text = serde_json::to_string_pretty(meta).map_err(|e| Error::Dataset(e.to_string()))?;
        std::fs::write(&m, text).map_err(|e| Error::io(&m, e))?;
        let (from, to) = (self.dir.join("index.jsonl.partial"), self.dir.join("index.jsonl"));
        std::fs::rename(&from, &to).map_err(|e| Error::io(&to, e))
    }

    /// A `Meta` for this writer's rule (the caller fills the rest).
    pub fn meta(&self, scenario: &str, width: usize, height: usize, every: u32, episodes: Vec<EpisodeMeta>) -> Meta {
        Meta {
            version: VERSION,
            scenario: scenario.to_owned(),
            width,
            height,
            classes: class_names().into_iter().map(String::from).collect(),
            rule: self.rule,
            every,
            episodes,
        }
    }
}

/// A dataset directory opened for reading.
#[derive(Debug)]
pub struct Dataset {
    /// Its directory.
    pub dir: PathBuf,
    /// How it was made.
    pub meta: Meta,
    /// Every frame.
    pub records: Vec<Record>,
}

impl Dataset {
    /// Reads `meta.json` and `index.jsonl`.
    pub fn open(dir: &Path) -> Result<Self> {
        let mp = dir.join("meta.json");
        let ip = dir.join("index.jsonl");
        if !ip.exists() {
            let why = if dir.join("index.jsonl.partial").exists() {
                "its generation did not finish (index.jsonl.partial only)"
            } else {
                "no index.jsonl: make one with `slamdoom detect dataset`"
            };
            return Err(Error::Dataset(format!("{} is not a dataset: {why}", dir.display())));
        }
        let meta: Meta = serde_json::from_str(&std::fs::read_to_string(&mp).map_err(|e| Error::io(&mp, e))?)
            .map_err(|e| Error::Dataset(format!("{}: {e}", mp.display())))?;
        if meta.version != VERSION {
            return Err(Error::Dataset(format!(
                "{}: format version {} (expected {VERSION})",
                mp.display(),
                meta.version
            )));
        }
        let f = std::fs::File::open(&ip).map_err(|e| Error::io(&ip, e))?;
        let mut records = Vec::new();
        for (i, line) in std::io::BufReader::new(f).lines().enumerate() {
            let line = line.map_err(|e| Error::io(&ip, e))?;
            if line.trim().is_empty() {
                continue;
            }
            records.push(
                serde_json::from_str(&line)
                    .map_err(|e| Error::Dataset(format!("{} line {}: {e}", ip.display(), i + 1)))?,
            );
        }
        Ok(Self { dir: dir.to_path_buf(), meta, records })
    }

    /// The records of a split (`None`: all).
    pub fn split(&self, split: Option<Split>) -> Vec<&Record> {
        self.records.iter().filter(|r| split.is_none_or(|s| r.split == s)).collect()
    }

    /// Loads a record's RGB frame (`width * height * 3` bytes).
    pub fn load_rgb(&self, r: &Record) -> Result<Vec<u8>> {
        let p = self.dir.join(&r.frame);
        let img = image::open(&p).map_err(|e| Error::image(&p, e))?.into_rgb8();
        if (img.width() as usize, img.height() as usize) != (self.meta.width, self.meta.height) {
            return Err(Error::Dataset(format!(
                "{} is {}x{}, the dataset says {}x{}",
                p.display(),
                img.width(),
                img.height(),
                self.meta.width,
                self.meta.height
            )));
        }
        Ok(img.into_raw())
    }

    /// Loads a record's depth buffer (`width * height` bytes); an error for
    /// a record stored without one.
    pub fn load_depth(&self, r: &Record) -> Result<Vec<u8>> {
        let Some(name) = &r.depth else {
            return Err(Error::Dataset(format!(
                "{} has no depth for {} (written before depth was stored): make the dataset again \
                 with `slamdoom detect dataset`",
                self.dir.display(),
                r.frame
            )));
        };
        self.load_plane(name)
    }

    /// Loads a record's class mask (`width * height` bytes).
    pub fn load_mask(&self, r: &Record) -> Result<Vec<u8>> {
        self.load_plane(&r.mask)
    }

    /// Loads a one-plane PNG of the frame size (a mask or a depth buffer),
    /// relative to the dataset directory.
    fn load_plane(&self, name: &str) -> Result<Vec<u8>> {
        let p = self.dir.join(name);
        let img = image::open(&p).map_err(|e| Error::image(&p, e))?.into_luma8();
        if (img.width() as usize, img.height() as usize) != (self.meta.width, self.meta.height) {
            return Err(Error::Dataset(format!("{} does not match the frame size", p.display())));
        }
        Ok(img.into_raw())
    }
}

/// Downsamples an interleaved RGB frame by an integer factor (averaging each
/// `f x f` block) into planar CHW bytes, the model's input layout.
pub fn downsample_chw(rgb: &[u8], w: usize, h: usize, f: usize, out: &mut Vec<u8>) {
    let (ow, oh) = (w / f, h / f);
    out.clear();
    out.resize(3 * ow * oh, 0);
    let norm = (f * f) as u32;
    let mut acc = vec![0u32; ow * 3];
    for oy in 0..oh {
        acc.iter_mut().for_each(|a| *a = 0);
        for y in oy * f..oy * f + f {
            let row = &rgb[y * w * 3..(y * w + ow * f) * 3];
            for (ox, block) in row.chunks_exact(3 * f).enumerate() {
                for px in block.chunks_exact(3) {
                    acc[ox * 3] += px[0] as u32;
                    acc[ox * 3 + 1] += px[1] as u32;
                    acc[ox * 3 + 2] += px[2] as u32;
                }
            }
        }
        for ox in 0..ow {
            for c in 0..3 {
                out[c * ow * oh + oy * ow + ox] = ((acc[ox * 3 + c] + norm / 2) / norm) as u8;
            }
        }
    }
}

/// Area resampling of interleaved RGB frames to a smaller planar CHW size
/// by any factor (box filter: each output pixel averages the input area it
/// covers, partial pixels weighted by their covered fraction). For a whole
/// factor it equals [`downsample_chw`]. The RGB, planar-output sibling of
/// `slamdoom_core::image::resize_area` (same taps), keeping its taps and
/// buffers between frames; the `image` crate's filters have no exact area
/// mode.
#[derive(Clone, Debug)]
pub struct AreaResize {
    /// Input width and height.
    pub from: (usize, usize),
    /// Output width and height.
    pub to: (usize, usize),
    taps_x: Vec<Vec<(usize, f32)>>,
    taps_y: Vec<Vec<(usize, f32)>>,
    /// Horizontally resampled rows, `from.1 x to.0 x 3`.
    rows: Vec<f32>,
    /// One output row being summed, `to.0 x 3`.
    acc: Vec<f32>,
}

impl AreaResize {
    /// A resampler from `from` (width, height) to the smaller or equal `to`.
    pub fn new(from: (usize, usize), to: (usize, usize)) -> Self {
        Self {
            from,
            to,
            taps_x: area_taps(from.0, to.0),
            taps_y: area_taps(from.1, to.1),
            rows: vec![0.0; from.1 * to.0 * 3],
            acc: vec![0.0; to.0 * 3],
        }
    }

    /// Resamples one interleaved RGB frame of size `from` into planar CHW
    /// bytes of size `to`.
    pub fn apply(&mut self, rgb: &[u8], out: &mut Vec<u8>) {
        let ((w, h), (ow, oh)) = (self.from, self.to);
        for y in 0..h {
            let src = &rgb[y * w * 3..(y + 1) * w * 3];
            let row = &mut self.rows[y * ow * 3..(y + 1) * ow * 3];
            for (ox, taps) in self.taps_x.iter().enumerate() {
                let mut acc = [0f32; 3];
                for &(x, wt) in taps {
                    for c in 0..3 {
                        acc[c] += wt * src[x * 3 + c] as f32;
                    }
                }
                row[ox * 3..ox * 3 + 3].copy_from_slice(&acc);
            }
        }
        out.clear();
        out.resize(3 * ow * oh, 0);
        let acc = &mut self.acc;
        for (oy, taps) in self.taps_y.iter().enumerate() {
            acc.iter_mut().for_each(|a| *a = 0.0);
            for &(y, wt) in taps {
                for (a, v) in acc.iter_mut().zip(&self.rows[y * ow * 3..(y + 1) * ow * 3]) {
                    *a += wt * v;
                }
            }
            for ox in 0..ow {
                for c in 0..3 {
                    out[c * ow * oh + oy * ow + ox] = (acc[ox * 3 + c] + 0.5).clamp(0.0, 255.0) as u8;
                }
            }
        }
    }
}

impl AreaResize {
    /// Resamples one single-plane frame of size `from` (a depth buffer)
    /// with the same taps and appends the plane of size `to` to `out`
    /// (after [`AreaResize::apply`]'s three colour planes, say).
    pub fn append_plane(&mut self, plane: &[u8], out: &mut Vec<u8>) {
        let ((w, h), (ow, _)) = (self.from, self.to);
        for y in 0..h {
            let src = &plane[y * w..(y + 1) * w];
            let row = &mut self.rows[y * ow..(y + 1) * ow];
            for (r, taps) in row.iter_mut().zip(&self.taps_x) {
                *r = taps.iter().map(|&(x, wt)| wt * src[x] as f32).sum();
            }
        }
        for taps in &self.taps_y {
            let acc = &mut self.acc[..ow];
            acc.iter_mut().for_each(|a| *a = 0.0);
            for &(y, wt) in taps {
                for (a, v) in acc.iter_mut().zip(&self.rows[y * ow..(y + 1) * ow]) {
                    *a += wt * v;
                }
            }
            out.extend(acc.iter().map(|a| (a + 0.5).clamp(0.0, 255.0) as u8));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_split_is_named_as_the_index_spells_it() {
        for s in [Split::Train, Split::Val] {
            assert_eq!(serde_json::to_string(&s).expect("JSON"), format!("\"{}\"", s.name()));
        }
        assert_eq!((Split::Train.name(), Split::Val.name()), ("train", "val"));
    }

    #[test]
    fn downsample_averages_blocks_into_planes() {
        // 4x2 RGB frame, factor 2 -> 2x1.
        let mut rgb = vec![0u8; 4 * 2 * 3];
        for (i, px) in rgb.chunks_exact_mut(3).enumerate() {
            px[0] = (i * 10) as u8;
            px[1] = 100;
            px[2] = if i % 4 < 2 { 0 } else { 255 };
        }
        let mut out = Vec::new();
        downsample_chw(&rgb, 4, 2, 2, &mut out);
        // Red: block 0 holds pixels 0, 1, 4, 5 -> (0+10+40+50)/4 = 25.
        assert_eq!(out, vec![25, 45, 100, 100, 0, 255]);
    }

    #[test]
    fn area_resize_matches_block_average_and_weights_partial_pixels() {
        let mut rgb = vec![0u8; 6 * 4 * 3];
        for (i, v) in rgb.iter_mut().enumerate() {
            *v = ((i * 37) % 251) as u8;
        }
        let (mut a, mut b) = (Vec::new(), Vec::new());
        downsample_chw(&rgb, 6, 4, 2, &mut a);
        AreaResize::new((6, 4), (3, 2)).apply(&rgb, &mut b);
        for (x, y) in a.iter().zip(&b) {
            assert!((*x as i32 - *y as i32).abs() <= 1, "{a:?} vs {b:?}");
        }
        // One row 0, 30, 60 (grey), 3 -> 2 pixels: [0 + 30/2] / 1.5 = 10,
        // [30/2 + 60] / 1.5 = 50.
        let row: Vec<u8> = [0u8, 30, 60].iter().flat_map(|&v| [v, v, v]).collect();
        AreaResize::new((3, 1), (2, 1)).apply(&row, &mut b);
        assert_eq!(b, vec![10, 50, 10, 50, 10, 50]);
    }

    #[test]
    fn a_plane_resamples_as_a_grey_colour_channel() {
        let plane: Vec<u8> = (0..6 * 4).map(|i| ((i * 53) % 241) as u8).collect();
        let grey: Vec<u8> = plane.iter().flat_map(|&v| [v, v, v]).collect();
        let mut z = AreaResize::new((6, 4), (4, 3));
        let mut rgb = Vec::new();
        z.apply(&grey, &mut rgb);
        // Appended after the colour planes, equal to each of them.
        let mut out = rgb.clone();
        z.append_plane(&plane, &mut out);
        assert_eq!(out.len(), 4 * 12);
        assert_eq!(&out[36..], &rgb[..12]);
        // One row 0, 30, 60, 3 -> 2 pixels: 10, 50 (as the colour case).
        let mut one = Vec::new();
        AreaResize::new((3, 1), (2, 1)).append_plane(&[0, 30, 60], &mut one);
        assert_eq!(one, vec![10, 50]);
    }
}
