//! `slamdoom detect tune`: the decoding of each class (Soft-NMS sigma,
//! second-stage scoring) or the relational rescoring, chosen on frames
//! apart from the held-out ones and written into the checkpoint.

use std::path::PathBuf;

use anyhow::Result;
use slamdoom_core::Precision;
use slamdoom_detect::{Dataset, DetectOptions, Split};

use super::{bar, load_ensemble};

/// Arguments of `slamdoom detect tune`.
#[derive(clap::Args, Debug)]
pub struct TuneArgs {
    /// Dataset directory of tuning frames, e.g. `slamdoom detect dataset
    /// --seed 1001 --episodes 20 --val-every 0 --out data/det-tune`
    /// (episodes neither training nor the held-out split holds).
    #[arg(long, default_value = "data/det-tune")]
    data: PathBuf,
    /// Checkpoint directory.
    #[arg(long, default_value = slamdoom_detect::DEFAULT_DIR)]
    model: PathBuf,
    /// Tune on the dataset's validation episodes only, not on all its
    /// frames.
    #[arg(long)]
    val: bool,
    /// Soft-NMS sigmas to try, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = slamdoom_detect::TuneGrid::default().sigmas)]
    sigmas: Vec<f32>,
    /// Second-stage powers to try (score x IoU^P), comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = slamdoom_detect::TuneGrid::POWERS)]
    powers: Vec<f64>,
    /// Second-stage logit offsets to try (sigmoid(logit score + logit
    /// IoU + OFFSET)), comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = slamdoom_detect::TuneGrid::OFFSETS)]
    offsets: Vec<f64>,
    /// Fit the relational rescoring instead (a small MLP scoring each
    /// candidate from its neighbours' boxes and scores, applied after
    /// the second stage; see the detect crate's `relate` module) and
    /// choose its offset; the sigmas are left as they are.
    #[arg(long)]
    relations: bool,
    /// Offsets of the relational rescoring's logit to try,
    /// comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = [-1.0f32, 0.0, 1.0, 2.0])]
    relation_offsets: Vec<f32>,
    /// Passes of the relational rescoring's fit over the candidates.
    #[arg(long, default_value_t = 16)]
    relation_epochs: usize,
    /// Ensemble: the candidates of these further checkpoints (comma
    /// separated) pooled with the model's, as `detect eval
    /// --ensemble`; a relational rescoring fitted on them applies only
    /// with the same ensemble; the grid of decodings only with
    /// --dry-run (a written decoding would apply to the detector
    /// alone too).
    #[arg(long, value_delimiter = ',')]
    ensemble: Vec<PathBuf>,
    /// Print the choice and the scores without writing the checkpoint.
    #[arg(long)]
    dry_run: bool,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

/// Tunes and writes the choice (or, with --dry-run, only reports it).
pub fn run(a: TuneArgs) -> Result<()> {
    let TuneArgs {
        data,
        model,
        val,
        sigmas,
        powers,
        offsets,
        relations,
        relation_offsets,
        relation_epochs,
        ensemble,
        dry_run,
        json,
    } = a;
    if !ensemble.is_empty() && !relations && !dry_run {
        // A per-class decoding is not tagged with the ensemble it
        // was chosen on, so written into the checkpoint it would
        // decode the detector alone too.
        anyhow::bail!(
            "detect tune --ensemble chooses a decoding for pooled candidates, which the checkpoint cannot \
             tell from its own: add --dry-run to score the grid, or --relations to fit a rescoring tagged \
             with the ensemble"
        );
    }
    let ds = Dataset::open(&data)?;
    let mut det = load_ensemble(&model, &ensemble)?;
    det.configure(DetectOptions { precision: Precision::Auto, ..DetectOptions::default() })?;
    if relations {
        let split = if val { Some(Split::Val) } else { None };
        let frames = ds.split(split).len();
        eprintln!("fitting the relational rescoring of {} on {frames} frames of {}", model.display(), data.display());
        let pb = bar((frames + relation_offsets.len() + 2) as u64, "frames, then the fit and offsets");
        let (rel, rep) =
            slamdoom_detect::fit_relations(&mut det, &ds, split, &relation_offsets, relation_epochs, |i, _| {
                pb.set_position(i as u64)
            })?;
        pb.finish_and_clear();
        if json {
            println!("{}", serde_json::to_string_pretty(&rep)?);
        } else {
            println!("map50 on {} frames ({}): before {:.4}", rep.images, rep.split, rep.before_map50);
            for p in &rep.offsets {
                println!("  relations, offset {:>4}: {:.4}", p.offset, p.map50);
            }
            println!("  chosen offset {} ({} candidates, {} passes)", rep.chosen_offset, rep.candidates, rep.epochs);
        }
        if dry_run {
            eprintln!("dry run: {} left as it was", model.display());
        } else {
            det.meta.relations = Some(rel);
            det.meta.validate()?;
            det.meta.write(&model)?;
            eprintln!("wrote the relational rescoring into {}", model.join("detector.json").display());
        }
        return Ok(());
    }
    let grid = slamdoom_detect::TuneGrid::new(sigmas, &powers, &offsets);
    let split = if val { Some(Split::Val) } else { None };
    let same = std::fs::canonicalize(&data).ok() == std::fs::canonicalize(&det.meta.dataset).ok();
    if same {
        eprintln!(
            "warning: {} is the detector's training dataset: {}",
            data.display(),
            if val {
                "its held-out episodes then score a decoding chosen on them"
            } else {
                "its training frames score the second stage too well"
            }
        );
    }
    let frames = ds.split(split).len();
    eprintln!("tuning the decoding of {} on {frames} frames of {}", model.display(), data.display());
    let points = grid.sigmas.len() * if det.roi().is_some() { grid.scores.len() } else { 1 };
    let pb = bar((frames + points + 2) as u64, "frames, then settings");
    let rep = slamdoom_detect::tune(&mut det, &ds, split, &grid, |i, _| pb.set_position(i as u64))?;
    pb.finish_and_clear();
    if !dry_run {
        det.meta.decoding = Some(rep.chosen.clone());
        det.meta.validate()?;
        det.meta.write(&model)?;
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
    } else {
        let b = &rep.uniform_best;
        let power = |p: Option<slamdoom_detect::RoiScore>| match p {
            None => "-".to_string(),
            Some(slamdoom_detect::RoiScore::Power(p)) => format!("x IoU^{p}"),
            Some(slamdoom_detect::RoiScore::Logit { weight, offset }) => format!("logit {weight},{offset}"),
        };
        println!("map50 on {} frames ({}): before {:.4}", rep.images, rep.split, rep.before_map50);
        println!(
            "  best setting for all classes: sigma {} scoring {}: {:.4}",
            b.soft_sigma,
            power(b.roi_score),
            b.map50
        );
        println!("  chosen per class: {:.4}", rep.chosen_map50);
        for (k, c) in &rep.chosen {
            let ap = rep.chosen_ap50[k].map_or("-".to_string(), |a| format!("{a:.4}"));
            println!(
                "    {k:<10} sigma {:<5} scoring {:<12} AP50 {ap}",
                c.soft_sigma,
                power(det.roi().map(|_| c.roi_score))
            );
        }
    }
    if dry_run {
        eprintln!("dry run: {} left as it was", model.display());
    } else {
        eprintln!("wrote the per-class decoding into {}", model.join("detector.json").display());
    }
    Ok(())
}
