//! `slamdoom detect train`: the detector, then its second stage, on a
//! dataset's training episodes. The settings are `TrainConfig`'s
//! defaults, then a TOML file's fields (`--config`), then the flags given.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Result;
use slamdoom_core::Precision;
use slamdoom_detect::{Dataset, DetectorMeta, Split, TrainConfig};

use super::{MaybeSize, bar, parse_opt_size, parse_precision};

/// Arguments of `slamdoom detect train`. A setting's flag left out leaves
/// the setting as the defaults or --config say.
#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// Dataset directory.
    #[arg(long, default_value = "data/det")]
    data: PathBuf,
    /// Checkpoint directory.
    #[arg(long, default_value = slamdoom_detect::DEFAULT_DIR)]
    out: PathBuf,
    /// Training settings from this TOML file: the fields of
    /// `slamdoom_detect::TrainConfig` (e.g. `iterations = 4000`, `scales =
    /// [[160, 120], [224, 168]]`, `precision = "f32"`). A field left out
    /// keeps its default, an unknown key is an error, and the flags given
    /// apply on top of the file.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Iterations (batches of --batch images; default 26000).
    #[arg(long)]
    iterations: Option<u64>,
    /// Images per batch (default 16).
    #[arg(long)]
    batch: Option<usize>,
    /// Peak learning rate (default 0.002).
    #[arg(long)]
    lr: Option<f64>,
    /// Frame pixels per input pixel when frames are averaged down (--input
    /// none; default 2: 320x240 -> 160x120).
    #[arg(long)]
    factor: Option<usize>,
    /// Detection size WxH: frames are area-resampled to it (default
    /// 224x168). `--input none` averages them down by --factor instead
    /// (with `--scales none --crop none --no-depth`).
    #[arg(long, value_parser = parse_opt_size)]
    input: Option<MaybeSize>,
    /// Train on random WxH crops of each (rescaled) image: the training
    /// cost of the crop, detection at --input (default 160x120; `none`:
    /// whole images).
    #[arg(long, value_parser = parse_opt_size)]
    crop: Option<MaybeSize>,
    /// Scale augmentation: sizes WxH, each training image resampled to one
    /// of them, then cropped to --crop (default 160x120,192x144,224x168,256x192;
    /// `none`: the --input size only).
    #[arg(long, value_parser = parse_opt_size, value_delimiter = ',')]
    scales: Option<Vec<MaybeSize>>,
    /// No dilated context block at stride 16 (on by default).
    #[arg(long)]
    no_context: bool,
    /// Give the box outputs (sizes, offsets, box quality) their own 3x3
    /// layer beside the heatmap's (a decoupled head).
    #[arg(long)]
    box_head: bool,
    /// RGB only: no depth-buffer input plane (by default the network reads
    /// the depth buffer as a fourth plane, which needs a dataset written
    /// with depth, a resampled --input and the depth buffer at detection).
    #[arg(long)]
    no_depth: bool,
    /// Channel width multiplier of the network (1: 16-32-64-128; compute
    /// grows with its square; default 1.5).
    #[arg(long)]
    width: Option<f64>,
    /// Weight of a GIoU loss on the regressed boxes (0: off; default 2).
    #[arg(long)]
    giou_weight: Option<f64>,
    /// Weight of the box-quality loss: above 0 the network gets a head
    /// that predicts each cell's box IoU, used to rescore detections (0: no
    /// head, the detectors before it; default 1).
    #[arg(long)]
    quality_weight: Option<f64>,
    /// Repeat-factor sampling threshold t: images of classes shown in
    /// fewer than a share t of the training images are drawn more often
    /// (0: uniform; default 0.3).
    #[arg(long)]
    repeat_threshold: Option<f64>,
    /// Iterations of the second stage (a head that rescores each candidate
    /// box by the IoU it reads in the box's features), trained after the
    /// detector with the detector frozen (0: none; default 6000). With
    /// --resume on a finished detector, only this stage trains.
    #[arg(long)]
    roi_iterations: Option<u64>,
    /// Peak learning rate of the second stage (default 0.002).
    #[arg(long)]
    roi_lr: Option<f64>,
    /// Random seed (default 1).
    #[arg(long)]
    seed: Option<u64>,
    /// Continue the checkpoint in --out.
    #[arg(long)]
    resume: bool,
    /// Torch threads (0: every core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// cpu, cuda or auto.
    #[arg(long, default_value = "auto")]
    device: String,
    /// Training arithmetic: f32, bf16 (mixed) or auto (bf16 on a CPU with
    /// native bf16; the default).
    #[arg(long, value_parser = parse_precision)]
    precision: Option<Precision>,
}

impl TrainArgs {
    /// `base` (the defaults, or --config's) with the settings these
    /// arguments give.
    fn config(&self, mut cfg: TrainConfig) -> TrainConfig {
        if let Some(v) = self.iterations {
            cfg.iterations = v;
        }
        if let Some(v) = self.batch {
            cfg.batch = v;
        }
        if let Some(v) = self.lr {
            cfg.lr = v;
        }
        if let Some(v) = self.factor {
            cfg.factor = v;
        }
        if let Some(MaybeSize(v)) = self.input {
            cfg.input = v;
        }
        if let Some(MaybeSize(v)) = self.crop {
            cfg.crop = v;
        }
        if let Some(v) = &self.scales {
            cfg.scales = v.iter().filter_map(|m| m.0).collect();
        }
        if self.no_context {
            cfg.context = false;
        }
        if self.box_head {
            cfg.box_head = true;
        }
        if self.no_depth {
            cfg.depth = false;
        }
        if let Some(v) = self.width {
            cfg.width = v;
        }
        if let Some(v) = self.giou_weight {
            cfg.giou_weight = v;
        }
        if let Some(v) = self.quality_weight {
            cfg.quality_weight = v;
        }
        if let Some(v) = self.repeat_threshold {
            cfg.repeat_threshold = v;
        }
        if let Some(v) = self.roi_iterations {
            cfg.roi_iterations = v;
        }
        if let Some(v) = self.roi_lr {
            cfg.roi_lr = v;
        }
        if let Some(v) = self.seed {
            cfg.seed = v;
        }
        if let Some(v) = self.precision {
            cfg.precision = v;
        }
        cfg
    }
}

/// Trains the detector, then its second stage, into `--out`.
pub fn run(a: TrainArgs, stop: &AtomicBool) -> Result<()> {
    let base = match &a.config {
        Some(path) => crate::config::read_toml::<TrainConfig>(path, "training config")?,
        None => TrainConfig::default(),
    };
    let cfg = a.config(base);
    if a.threads > 0 {
        tch::set_num_threads(a.threads as i32);
    }
    let dev = crate::train::device(&a.device)?;
    let ds = Dataset::open(&a.data)?;
    let (data, out, iterations, batch, resume) = (&a.data, &a.out, cfg.iterations, cfg.batch, a.resume);
    eprintln!(
        "training on {} ({} train frames) into {}, {} iterations of {} images, {} torch threads",
        data.display(),
        ds.split(Some(Split::Train)).len(),
        out.display(),
        iterations,
        batch,
        tch::get_num_threads()
    );
    eprintln!("loading the training frames");
    let frames = slamdoom_detect::training_frames(&ds, &cfg)?;
    let pb = bar(iterations, "iterations");
    let mut det = slamdoom_detect::train_on(&ds, &frames, &cfg, out, resume, dev, stop, |p| {
        pb.set_position(p.iter);
        let [t, h, s, o, iou, q] = p.loss;
        let line = format!(
            "loss {t:.3} (heat {h:.3} size {s:.3} off {o:.3} giou {iou:.3} quality {q:.3}) {:.0} img/s lr {:.1e}",
            p.images_per_s, p.lr
        );
        if pb.is_hidden() && p.iter % 500 == 0 {
            eprintln!("[detect train] {}/{} {line}", p.iter, p.of);
        }
        pb.set_message(line);
    })?;
    pb.finish_and_clear();
    let stage1_done = det.meta.iterations >= det.meta.planned_iterations;
    if stage1_done && cfg.roi_iterations > det.meta.roi_iterations && !stop.load(Ordering::Relaxed) {
        eprintln!("second stage: {} iterations of {batch} frames, the detector frozen", cfg.roi_iterations);
        let pb = bar(cfg.roi_iterations, "second stage");
        slamdoom_detect::train_roi_on(&ds, Some(&frames), &cfg, out, &mut det, dev, stop, |p| {
            pb.set_position(p.iter);
            let line = format!(
                "loss {:.3} {:.0} boxes/frame {:.0} img/s lr {:.1e}",
                p.loss, p.boxes_per_image, p.images_per_s, p.lr
            );
            if pb.is_hidden() && p.iter % 500 == 0 {
                eprintln!("[detect train roi] {}/{} {line}", p.iter, p.of);
            }
            pb.set_message(line);
        })?;
        pb.finish_and_clear();
    }
    let m: &DetectorMeta = &det.meta;
    eprintln!(
        "{} at iteration {}/{} after {:.0} s (loss {:.3}){}",
        out.display(),
        m.iterations,
        m.planned_iterations,
        m.train_seconds,
        m.last_loss,
        if m.iterations < m.planned_iterations { ": interrupted, continue with --resume" } else { "" }
    );
    if m.roi_head {
        let left = if m.roi_iterations < cfg.roi_iterations { ": interrupted, continue with --resume" } else { "" };
        eprintln!("second stage at iteration {}/{}{left}", m.roi_iterations, cfg.roi_iterations);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::{Args, Parser};

    use super::*;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: TrainArgs,
    }

    fn parse(args: &[&str]) -> TrainArgs {
        Cli::try_parse_from([&["train"], args].concat()).expect("arguments").args
    }

    #[test]
    fn a_train_config_with_one_field_parses_and_an_unknown_key_is_refused() {
        let cfg = crate::config::parse_toml::<TrainConfig>("iterations = 4000\n").expect("one field");
        assert_eq!(cfg, TrainConfig { iterations: 4000, ..TrainConfig::default() });
        let cfg = crate::config::parse_toml::<TrainConfig>(
            "scales = [[160, 120]]\ninput = [192, 144]\nprecision = \"f32\"\n",
        )
        .expect("three");
        assert_eq!((cfg.scales, cfg.input, cfg.precision), (vec![[160, 120]], Some([192, 144]), Precision::F32));
        let e =
            format!("{:#}", crate::config::parse_toml::<TrainConfig>("iteration = 4000\n").expect_err("unknown key"));
        assert!(e.contains("unknown field `iteration`"), "{e}");
        // A removed option is an unknown key too.
        let e = format!("{:#}", crate::config::parse_toml::<TrainConfig>("seg_weight = 1.0\n").expect_err("removed"));
        assert!(e.contains("unknown field `seg_weight`"), "{e}");
    }

    #[test]
    fn flags_apply_on_top_of_the_file_and_leave_the_rest_alone() {
        assert_eq!(parse(&[]).config(TrainConfig::default()), TrainConfig::default());
        let file =
            crate::config::parse_toml::<TrainConfig>("iterations = 4000\nbatch = 8\nbox_head = true\n").expect("file");
        let cfg = parse(&["--iterations", "50", "--no-depth", "--scales", "none"]).config(file);
        let want = TrainConfig {
            iterations: 50,
            batch: 8,
            box_head: true,
            depth: false,
            scales: Vec::new(),
            ..TrainConfig::default()
        };
        assert_eq!(cfg, want);
    }

    #[test]
    fn the_flags_say_the_defaults_they_leave_alone() {
        let d = TrainConfig::default();
        let cmd = TrainArgs::augment_args(clap::Command::new("train"));
        let help = |id: &str| {
            let arg = cmd.get_arguments().find(|a| a.get_id() == id).unwrap_or_else(|| panic!("--{id}"));
            arg.get_long_help().or(arg.get_help()).map(|h| h.to_string()).unwrap_or_default()
        };
        for (id, default) in [
            ("iterations", d.iterations.to_string()),
            ("batch", d.batch.to_string()),
            ("lr", d.lr.to_string()),
            ("factor", d.factor.to_string()),
            ("width", d.width.to_string()),
            ("giou_weight", d.giou_weight.to_string()),
            ("quality_weight", d.quality_weight.to_string()),
            ("repeat_threshold", d.repeat_threshold.to_string()),
            ("roi_iterations", d.roi_iterations.to_string()),
            ("roi_lr", d.roi_lr.to_string()),
            ("seed", d.seed.to_string()),
        ] {
            let h = help(id);
            assert!(h.contains(&format!("default {default}")), "--{id}: {h}");
        }
    }
}
