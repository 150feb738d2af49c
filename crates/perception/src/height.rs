//! The view height the fusion integrates at.
//!
//! The tracker's height is noisy (a few units from frame to frame on a
//! flat floor: only the planar pose is well constrained), and the fusion
//! drops frames while the height changes so that a step or a lift does not
//! smear the map (`slamdoom_fusion::BackProjectConfig::settle_frames`).
//! Fed the raw height it would drop most frames. Doom's floors change
//! height in steps of 8 units or more, so [`HeightFilter`] holds the
//! height until the tracker has agreed on a new one, at least `tolerance`
//! away, for `frames` frames in a row, and then moves to their median.

/// Holds the view height through the tracker's noise (module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct HeightFilter {
    /// A change smaller than this is noise, map units (default 12).
    pub tolerance: f64,
    /// Frames a new height must hold (default 4).
    pub frames: usize,
    held: Option<f64>,
    pending: Vec<f64>,
}

impl Default for HeightFilter {
    fn default() -> Self {
        Self { tolerance: 12.0, frames: 4, held: None, pending: Vec::new() }
    }
}

impl HeightFilter {
    /// Forgets the held height (a new map).
    pub fn reset(&mut self) {
        self.held = None;
        self.pending.clear();
    }

    /// The height to use for a frame the tracker put at `z`.
    pub fn update(&mut self, z: f64) -> f64 {
        let Some(held) = self.held else {
            self.held = Some(z);
            return z;
        };
        if (z - held).abs() <= self.tolerance {
            self.pending.clear();
            return held;
        }
        // Away from the held height: a new one once the last `frames`
        // agree among themselves.
        if self.pending.last().is_some_and(|&p| (z - p).abs() > self.tolerance) {
            self.pending.clear();
        }
        self.pending.push(z);
        if self.pending.len() >= self.frames {
            let mut v = self.pending.clone();
            v.sort_by(f64::total_cmp);
            let m = v[v.len() / 2];
            self.held = Some(m);
            self.pending.clear();
            return m;
        }
        held
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_held_and_a_step_is_taken_after_it_holds() {
        let mut f = HeightFilter::default();
        assert_eq!(f.update(0.0), 0.0);
        for z in [3.0, -5.4, 7.4, -1.0, 10.3, 2.0] {
            assert_eq!(f.update(z), 0.0, "noise {z}");
        }
        // A 24-unit step up: held for three frames, taken at the fourth.
        assert_eq!(f.update(24.0), 0.0);
        assert_eq!(f.update(26.0), 0.0);
        assert_eq!(f.update(22.0), 0.0);
        assert_eq!(f.update(25.0), 25.0, "median of 22, 24, 25, 26 (upper)");
        assert_eq!(f.update(21.0), 25.0);
        // Outliers that disagree with each other never move it.
        for z in [60.0, -40.0, 60.0, -40.0, 60.0] {
            assert_eq!(f.update(z), 25.0);
        }
        f.reset();
        assert_eq!(f.update(-7.0), -7.0);
    }
}
