//! Per-keypoint depth from ViZDoom's u8 depth buffer.
//!
//! The buffer holds z-depth (along the view axis) whose scale depends on
//! the surface (`shared/vizdoom-facts.md`, measured at 240 rows):
//! walls z ≈ 7.20 d + 5.0 (saturating at d = 127), floors and ceilings
//! z ≈ (469223 d + 716000) / 65536. The surface is told from the buffer
//! itself: on a vertical wall every pixel of an image column has the same
//! z-depth, on a floor or ceiling it changes from row to row. Pixels on
//! objects (labels buffer != 0: sprites, and the weapon, label 255 with
//! depth 0), saturated walls and depth edges are rejected.

/// Which surface a depth pixel lies on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    /// A vertical wall (constant depth along the column).
    Wall,
    /// A floor or ceiling (depth changes along the column).
    Flat,
}

pub use slamdoom_core::depth::DepthModel;

/// Depth byte at which walls saturate (~920 units at 240 rows).
pub const SATURATED: u8 = slamdoom_core::depth::WALL_SATURATION;

/// Per-keypoint depth: the conversion of [`DepthModel`] plus the rejection
/// rules of this tracker.
pub trait KeypointDepth {
    /// Z-depth at pixel (u, v) of a frame `w` pixels wide, or `None` when
    /// the pixel is on an object or the weapon, on a saturated wall, too close
    /// to the image border, or on a depth edge (the 3x3 neighbourhood spans more
    /// than 2 depth steps). `labels` may be absent (no object rejection).
    fn at(&self, depth: &[u8], labels: Option<&[u8]>, w: usize, u: usize, v: usize) -> Option<(f64, Surface)>;
}

impl KeypointDepth for DepthModel {
    fn at(&self, depth: &[u8], labels: Option<&[u8]>, w: usize, u: usize, v: usize) -> Option<(f64, Surface)> {
        let h = depth.len() / w.max(1);
        if u < 1 || v < 1 || u + 1 >= w || v + 1 >= h {
            return None;
        }
        let (mut lo, mut hi) = (u8::MAX, 0u8);
        for dv in [v - 1, v, v + 1] {
            for du in [u - 1, u, u + 1] {
                let i = dv * w + du;
                // vizdoom 1.3 labels walls 0 and floors/ceilings 1: this
                // rejects floors and ceilings too, on purpose. Accepting
                // them (`> 1`) was measured on the straight-walk engine
                // test: 1085 units tracked for 1003 walked (8% long, end
                // error 82) against 990 (1.3% short, end error 14) without:
                // the floor depth formula or its quantisation biases scale.
                if labels.is_some_and(|l| l[i] != 0) {
                    return None;
                }
                let d = depth[i];
                lo = lo.min(d);
                hi = hi.max(d);
            }
        }
        let d = depth[v * w + u];
        if lo == 0 || hi - lo > 2 {
            return None;
        }
        let surface = if depth[(v - 1) * w + u] == depth[(v + 1) * w + u] { Surface::Wall } else { Surface::Flat };
        // Walls saturate at 127; floors and ceilings go on to 255.
        if surface == Surface::Wall && hi >= SATURATED {
            return None;
        }
        let z = match surface {
            Surface::Wall => self.wall(d),
            Surface::Flat => self.flat(d),
        };
        Some((z, surface))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_conversions() {
        let m = DepthModel::for_rows(240);
        assert!((m.wall(27) - 199.4).abs() < 1e-9);
        assert!((m.flat(0) - 716000.0 / 65536.0).abs() < 1e-9);
        assert!((DepthModel::for_rows(480).wall(27) - 99.7).abs() < 1e-9);
    }

    #[test]
    fn wall_floor_object_saturated_and_edges() {
        let (w, h) = (8, 8);
        // Columns of constant depth (a wall) on the left, rows of increasing
        // depth (a floor) on the right.
        let mut depth = vec![0u8; w * h];
        for v in 0..h {
            for u in 0..w {
                depth[v * w + u] = if u < 4 { 30 } else { 40 + v as u8 };
            }
        }
        let m = DepthModel::for_rows(240);
        assert_eq!(m.at(&depth, None, w, 1, 3), Some((m.wall(30), Surface::Wall)));
        assert_eq!(m.at(&depth, None, w, 5, 3), Some((m.flat(43), Surface::Flat)));
        // Depth edge between the two.
        assert_eq!(m.at(&depth, None, w, 4, 3), None);
        // Border.
        assert_eq!(m.at(&depth, None, w, 0, 3), None);
        // A labelled pixel next to it.
        let mut labels = vec![0u8; w * h];
        labels[5 * w + 3] = 255;
        assert_eq!(m.at(&depth, Some(&labels), w, 1, 3), Some((m.wall(30), Surface::Wall)));
        assert_eq!(m.at(&depth, Some(&labels), w, 2, 4), None);
        // Saturated wall and weapon depth 0; a far floor is not saturated.
        let sat = vec![SATURATED; w * h];
        assert_eq!(m.at(&sat, None, w, 3, 3), None);
        let far_floor: Vec<u8> = (0..w * h).map(|i| 180 + (i / w) as u8).collect();
        assert_eq!(m.at(&far_floor, None, w, 3, 3), Some((m.flat(183), Surface::Flat)));
        let zero = vec![0u8; w * h];
        assert_eq!(m.at(&zero, None, w, 3, 3), None);
    }
}
