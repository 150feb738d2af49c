//! Ensembles: further detectors whose candidates for each frame are
//! pooled with the detector's own, or fused by a vote, before its
//! rescoring and suppression.

use std::path::PathBuf;

use crate::ap::Detection;
use crate::boxes::BBox;
use crate::error::{Error, Result};

use super::Detector;

impl Detector {
    /// Adds a further detector to an ensemble test: `other`'s candidates
    /// for each frame (at its own input size, with its own second stage's
    /// IoUs) are pooled with this one's before the rescoring and the
    /// suppression, which stay this detector's. The precision, flip test,
    /// decoding and quality exponent of this detector's options are the
    /// partners' too, now and when [`Detector::configure`] changes them.
    /// Fails, adding nothing, on a detector of other classes or frames, or
    /// one that lacks the second stage (or the depth input) this one's
    /// rescoring needs.
    pub fn add_partner(&mut self, mut other: Detector) -> Result<()> {
        let (a, b) = (&self.meta, &other.meta);
        let name = other.dir_name();
        if a.classes != b.classes {
            return Err(Error::Config(format!(
                "the ensemble's detectors must find the same classes: {:?} against {name}'s {:?}",
                a.classes, b.classes
            )));
        }
        if (a.frame_width, a.frame_height) != (b.frame_width, b.frame_height) {
            return Err(Error::Config(format!(
                "the ensemble's detectors must take the same frames: {}x{} against {name}'s {}x{}",
                a.frame_width, a.frame_height, b.frame_width, b.frame_height
            )));
        }
        if self.roi.is_some() != other.roi.is_some() {
            return Err(Error::Config(format!(
                "the ensemble's detectors must all have a second stage or none ({name} {})",
                if other.roi.is_some() { "has one" } else { "has none" }
            )));
        }
        if b.depth && !a.depth {
            return Err(Error::Config(format!("{name} reads the depth buffer, which this detector is not given")));
        }
        other.share_options(&self.opts);
        self.partners.push(other);
        Ok(())
    }

    /// The names of the ensemble's further detectors
    /// ([`Detector::add_partner`]): their checkpoint directories.
    pub fn partner_names(&self) -> Vec<String> {
        self.partners.iter().map(Detector::dir_name).collect()
    }

    /// The checkpoint directory this detector was loaded from, or
    /// `(in memory)`.
    pub fn dir_name(&self) -> String {
        self.dir.as_ref().map_or_else(|| "(in memory)".to_string(), |d| d.display().to_string())
    }

    /// Whether the checkpoint's relational rescoring, if it has one, was
    /// fitted on the candidates of this detector's ensemble (or of the
    /// detector alone, without partners), pooled as they are: else
    /// [`Detector::relations`] leaves it out. It is fitted on pooled
    /// candidates (`detect tune --relations`), so an ensemble's vote
    /// ([`super::DetectOptions::vote`]) leaves it out too (held out 0.9251
    /// with the vote alone, 0.9041 with both:
    /// `results/detect-eval-ensemble-vote-relations.json`).
    pub fn relations_fit_ensemble(&self) -> bool {
        self.meta
            .relations
            .as_ref()
            .is_none_or(|r| self.same_partners(&r.partners) && (self.opts.vote.is_none() || self.partners.is_empty()))
    }

    /// Whether relations fitted with the partners `fitted` fit this
    /// detector's ensemble: the same checkpoints (compared by their
    /// canonical paths where they exist), in the same order.
    fn same_partners(&self, fitted: &[String]) -> bool {
        let canon = |p: &str| std::fs::canonicalize(p).unwrap_or_else(|_| PathBuf::from(p));
        let ours = self.partner_names();
        ours.len() == fitted.len() && ours.iter().zip(fitted).all(|(a, b)| a == b || canon(a) == canon(b))
    }
}

/// Fuses an ensemble's candidates as weighted boxes fusion does
/// (Solovyev et al. 2019), one candidate at a time: `blocks` gives how
/// many consecutive candidates each of the M detectors gave. Each
/// candidate is matched, in every other detector's block, to the
/// candidate of its class it overlaps most, if that IoU reaches `iou`;
/// its score becomes the sum of its own and its matches' scores over M (a
/// box only one detector finds keeps 1/M of its score), its box the
/// score-weighted mean of its own and its matches' boxes. Every candidate
/// stays: the duplicates the vote leaves are for the suppression.
///
/// # Panics
/// If `blocks` holds more candidates than `c`.
pub fn vote(c: &mut [Detection], blocks: &[usize], iou: f32) {
    if blocks.len() < 2 {
        return;
    }
    let mut starts = Vec::with_capacity(blocks.len() + 1);
    starts.push(0);
    for n in blocks {
        starts.push(starts[starts.len() - 1] + n);
    }
    let before: Vec<Detection> = c.to_vec();
    let m = blocks.len() as f32;
    for (g, w) in starts.windows(2).enumerate() {
        for i in w[0]..w[1] {
            let d = &before[i];
            let (mut score, mut weight) = (d.score, d.score);
            let mut b = [d.bbox.x0 * d.score, d.bbox.y0 * d.score, d.bbox.x1 * d.score, d.bbox.y1 * d.score];
            for (h, other) in starts.windows(2).enumerate() {
                if h == g {
                    continue;
                }
                let best = before[other[0]..other[1]]
                    .iter()
                    .filter(|o| o.class == d.class)
                    .map(|o| (o.bbox.iou(&d.bbox), o))
                    .max_by(|a, b| a.0.total_cmp(&b.0));
                if let Some((overlap, o)) = best
                    && overlap >= iou
                {
                    score += o.score;
                    weight += o.score;
                    for (v, e) in b.iter_mut().zip([o.bbox.x0, o.bbox.y0, o.bbox.x1, o.bbox.y1]) {
                        *v += e * o.score;
                    }
                }
            }
            if weight > 0.0 {
                c[i].bbox = BBox { x0: b[0] / weight, y0: b[1] / weight, x1: b[2] / weight, y1: b[3] / weight };
            }
            c[i].score = score / m;
        }
    }
}

#[cfg(test)]
mod tests {
    use tch::Device;

    use super::super::tests::{frame, meta};
    use super::super::{DetectOptions, DetectorMeta};
    use super::*;
    use crate::relate::Relations;

    #[test]
    fn an_ensemble_pools_its_partners_candidates_after_its_own() {
        let (w, h, rgb) = (64, 48, frame());
        let found = |d: &mut Detector| d.scored_candidates(&rgb, None, w, h, 30, 0.0, true).expect("candidates");
        let cands = |d: &mut Detector| {
            let c = found(d);
            (c.dets, c.ious)
        };
        let mut det = Detector::new(meta(), Device::Cpu).expect("a detector");
        let mut other = Detector::new(meta(), Device::Cpu).expect("another");
        det.add_roi_head().expect("a second stage");
        other.add_roi_head().expect("a second stage");
        let (own, own_q) = cands(&mut det);
        let (theirs, their_q) = cands(&mut other);
        assert_ne!(own, theirs, "two initialisations see different boxes");
        det.add_partner(other).expect("a partner");
        assert_eq!(det.partner_names(), vec!["(in memory)".to_string()]);
        assert_eq!(found(&mut det).blocks, vec![own.len(), theirs.len()], "each detector's count");
        let (pooled, pooled_q) = cands(&mut det);
        assert_eq!(pooled.len(), own.len() + theirs.len());
        assert_eq!(&pooled[..own.len()], own.as_slice(), "the detector's own candidates first");
        assert_eq!(&pooled[own.len()..], theirs.as_slice(), "then the partner's");
        let (own_q, their_q, pooled_q) = (own_q.expect("ious"), their_q.expect("ious"), pooled_q.expect("ious"));
        assert_eq!(pooled_q, [own_q, their_q].concat(), "each candidate with its own stage's IoU");
        det.configure(DetectOptions { flip_test: false, quality_power: 0.5, ..DetectOptions::default() })
            .expect("options");
        assert!(
            det.partners.iter().all(|p| !p.options().flip_test && p.options().quality_power == 0.5),
            "options reach the partners"
        );
        // A partner added after takes them too.
        let mut late = Detector::new(meta(), Device::Cpu).expect("a third");
        late.add_roi_head().expect("a second stage");
        det.add_partner(late).expect("a partner");
        assert!(!det.partners[1].options().flip_test);
    }

    #[test]
    fn a_vote_averages_matched_scores_and_boxes_over_the_ensemble() {
        let d = |class, score, x0, x1| Detection { class, score, bbox: BBox { x0, y0: 0.0, x1, y1: 10.0 } };
        let mut c = vec![d(0, 0.8, 0.0, 10.0), d(0, 0.4, 20.0, 30.0), d(0, 0.6, 1.0, 11.0), d(1, 0.9, 0.0, 10.0)];
        vote(&mut c, &[2, 2], 0.5);
        let close = |a: f32, b: f32| (a - b).abs() < 1e-5;
        // IoU of the first with the third: 90 / 110 = 0.818, a match.
        assert!(close(c[0].score, 0.7) && close(c[2].score, 0.7), "{c:?}");
        assert!(close(c[0].bbox.x0, 0.6 / 1.4) && close(c[0].bbox.x1, 14.6 / 1.4), "{:?}", c[0].bbox);
        assert_eq!(c[0].bbox, c[2].bbox, "both ends of a match fuse to one box");
        assert!(close(c[1].score, 0.2) && c[1].bbox.x0 == 20.0, "unmatched: half its score, its box");
        assert!(close(c[3].score, 0.45), "another class is no match");
        let mut c = vec![d(0, 0.8, 0.0, 10.0), d(0, 0.6, 1.0, 11.0)];
        vote(&mut c, &[1, 1], 0.9);
        assert!(close(c[0].score, 0.4) && close(c[1].score, 0.3), "below the vote's IoU: no match");
        let mut one = vec![d(0, 0.8, 0.0, 10.0)];
        vote(&mut one, &[1], 0.5);
        assert!(close(one[0].score, 0.8), "a detector alone does not vote");
        let mut det = Detector::new(meta(), Device::Cpu).expect("a detector");
        let with = |v| DetectOptions { vote: Some(v), ..DetectOptions::default() };
        assert!(det.configure(with(0.0)).is_err() && det.configure(with(1.5)).is_err());
        assert!(det.options().vote.is_none());
        det.configure(with(0.55)).expect("a vote");
        assert_eq!(det.options().vote, Some(0.55));
    }

    #[test]
    fn an_ensemble_refuses_partners_that_do_not_fit_and_relations_fitted_on_another() {
        let mut det = Detector::new(meta(), Device::Cpu).expect("a detector");
        det.add_roi_head().expect("a second stage");
        let other_classes = DetectorMeta { classes: vec!["a".into()], ..meta() };
        let e = det.add_partner(Detector::new(other_classes, Device::Cpu).expect("a detector")).expect_err("classes");
        assert!(e.to_string().contains("same classes"), "{e}");
        let e = det.add_partner(Detector::new(meta(), Device::Cpu).expect("a detector")).expect_err("no stage");
        assert!(e.to_string().contains("second stage"), "{e}");
        assert!(det.partner_names().is_empty(), "nothing added");
        let f = crate::relate::BASE_FEATURES + 2;
        let one = crate::relate::Dense { inputs: f, outputs: 1, weight: vec![0.0; f], bias: vec![0.0] };
        let fitted_with = |partners: Vec<String>| Relations {
            classes: 2,
            mean: vec![0.0; f],
            scale: vec![1.0; f],
            layers: vec![one.clone()],
            offset: 0.0,
            frames: 1,
            partners,
        };
        det.meta.relations = Some(fitted_with(Vec::new()));
        assert!(det.relations().is_some() && det.relations_fit_ensemble(), "fitted on the detector alone");
        det.meta.relations = Some(fitted_with(vec!["runs/elsewhere".into()]));
        assert!(det.relations().is_none() && !det.relations_fit_ensemble(), "fitted on an ensemble");
        let mut partner = Detector::new(meta(), Device::Cpu).expect("a detector");
        partner.add_roi_head().expect("a second stage");
        det.add_partner(partner).expect("a partner");
        assert!(det.relations().is_none(), "fitted on another ensemble");
        det.meta.relations = Some(fitted_with(vec!["(in memory)".into()]));
        assert!(det.relations().is_some(), "fitted on this one");
        det.configure(DetectOptions { vote: Some(0.55), ..DetectOptions::default() }).expect("a vote");
        assert!(det.relations().is_none() && !det.relations_fit_ensemble(), "fitted on pooled candidates, not a vote");
    }
}
