//! Boxes, and ground-truth boxes read off the engine's labels buffer.
//!
//! Coordinates are continuous pixel edges: a mask covering columns 3..=5
//! has `x0 = 3, x1 = 6`, so width = `x1 - x0` and areas add up.

use serde::{Deserialize, Serialize};
use slamdoom_core::{ObjectClass, Observation};

/// An axis-aligned box in pixel-edge coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BBox {
    /// Left edge.
    pub x0: f32,
    /// Top edge.
    pub y0: f32,
    /// Right edge (exclusive).
    pub x1: f32,
    /// Bottom edge (exclusive).
    pub y1: f32,
}

impl BBox {
    /// Width (0 for an empty box).
    pub fn width(&self) -> f32 {
        (self.x1 - self.x0).max(0.0)
    }

    /// Height (0 for an empty box).
    pub fn height(&self) -> f32 {
        (self.y1 - self.y0).max(0.0)
    }

    /// Centre (x, y).
    pub fn centre(&self) -> (f32, f32) {
        ((self.x0 + self.x1) / 2.0, (self.y0 + self.y1) / 2.0)
    }

    /// The box of width and height `size` centred at `centre`, every
    /// coordinate times `scale` (output cells to frame pixels, say).
    pub fn around(centre: (f32, f32), size: (f32, f32), scale: f32) -> BBox {
        let ((cx, cy), (w, h)) = (centre, size);
        BBox {
            x0: (cx - w / 2.0) * scale,
            y0: (cy - h / 2.0) * scale,
            x1: (cx + w / 2.0) * scale,
            y1: (cy + h / 2.0) * scale,
        }
    }

    /// Area.
    pub fn area(&self) -> f32 {
        self.width() * self.height()
    }

    /// Intersection over union (0 when both are empty).
    pub fn iou(&self, o: &BBox) -> f32 {
        let iw = (self.x1.min(o.x1) - self.x0.max(o.x0)).max(0.0);
        let ih = (self.y1.min(o.y1) - self.y0.max(o.y0)).max(0.0);
        let inter = iw * ih;
        let union = self.area() + o.area() - inter;
        if union <= 0.0 { 0.0 } else { inter / union }
    }

    /// The box scaled by `s` (both axes).
    pub fn scaled(&self, s: f32) -> BBox {
        BBox { x0: self.x0 * s, y0: self.y0 * s, x1: self.x1 * s, y1: self.y1 * s }
    }

    /// The box mirrored left-right in an image `width` wide.
    pub fn flipped(&self, width: f32) -> BBox {
        BBox { x0: width - self.x1, y0: self.y0, x1: width - self.x0, y1: self.y1 }
    }
}

/// One ground-truth object in a frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GtBox {
    /// Class index into [`ObjectClass::ALL`].
    pub class: usize,
    /// Tight box of the object's visible pixels.
    pub bbox: BBox,
    /// Visible pixels (the labels-buffer mask).
    pub pixels: u32,
    /// Too small or too occluded to ask of a detector: ignored by the AP
    /// (neither a miss nor, when detected, a false positive) and by the
    /// training loss, like PASCAL VOC's "difficult" flag.
    pub difficult: bool,
}

/// The documented rule deciding which objects a detector must find. Measured
/// in the frame's own pixels (320x240 by default).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LabelRule {
    /// Fewer visible pixels than this: difficult.
    pub min_pixels: u32,
    /// A box narrower or lower than this: difficult.
    pub min_side: u32,
    /// Visible pixels / the engine's full (unoccluded) sprite box below
    /// this: difficult (heavily occluded).
    pub min_visible: f32,
}

impl Default for LabelRule {
    /// Objects of fewer than 40 visible pixels (about 6x6), under 4 pixels
    /// on a side, or with less than 10% of their sprite box visible are
    /// difficult at 320x240. At the detector's 160x120 input such an object
    /// is at most ~3x3 pixels: below what a box can be regressed on to IoU
    /// 0.5 with any reliability. The paper's hand labels skipped them too.
    fn default() -> Self {
        Self { min_pixels: 40, min_side: 4, min_visible: 0.10 }
    }
}

/// Reads the ground-truth boxes of the paper's five classes off a frame's
/// labels buffer: for each label of a classified object, the tight box of
/// the pixels holding its value. Labels of unclassified things (players,
/// armour, blood, projectiles) and labels whose value never reaches the
/// buffer (fully occluded: the engine lists those too) give no box.
/// Returns nothing when the frame has no labels buffer.
pub fn boxes_from_labels(obs: &Observation, rule: &LabelRule) -> Vec<GtBox> {
    let Some(buf) = obs.labels_buffer.as_deref() else { return Vec::new() };
    let w = obs.width;
    // One pass: per label value, pixel count and bounds.
    let mut acc = [(0u32, u32::MAX, u32::MAX, 0u32, 0u32); 256];
    for (y, row) in buf.chunks_exact(w).enumerate() {
        for (x, &v) in row.iter().enumerate() {
            if v == 0 {
                continue;
            }
            let a = &mut acc[v as usize];
            a.0 += 1;
            a.1 = a.1.min(x as u32);
            a.2 = a.2.min(y as u32);
            a.3 = a.3.max(x as u32);
            a.4 = a.4.max(y as u32);
        }
    }
    let mut out = Vec::new();
    for l in &obs.labels {
        let Some(class) = l.class else { continue };
        let (n, x0, y0, x1, y1) = acc[l.value as usize];
        if n == 0 {
            continue;
        }
        let bbox = BBox { x0: x0 as f32, y0: y0 as f32, x1: (x1 + 1) as f32, y1: (y1 + 1) as f32 };
        let full = (l.bbox[2] as f32 * l.bbox[3] as f32).max(1.0);
        let difficult = n < rule.min_pixels
            || bbox.width() < rule.min_side as f32
            || bbox.height() < rule.min_side as f32
            || (n as f32 / full) < rule.min_visible;
        out.push(GtBox { class: class.index(), bbox, pixels: n, difficult });
    }
    out
}

/// The per-pixel class mask of a frame: 0 background, `1 + class index`
/// where a classified object is visible. Empty without a labels buffer.
pub fn class_mask(obs: &Observation) -> Vec<u8> {
    let Some(buf) = obs.labels_buffer.as_deref() else { return Vec::new() };
    let mut lut = [0u8; 256];
    for l in &obs.labels {
        if let Some(c) = l.class {
            lut[l.value as usize] = 1 + c.index() as u8;
        }
    }
    buf.iter().map(|&v| lut[v as usize]).collect()
}

/// Short names of the classes, in index order (JSON keys).
pub fn class_names() -> Vec<&'static str> {
    ObjectClass::ALL.iter().map(|c| c.name()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use slamdoom_core::Label;
    use std::sync::Arc;

    fn label(value: u8, name: &str, bbox: [u16; 4]) -> Label {
        Label {
            value,
            object_id: value as u32,
            name: Arc::from(name),
            class: ObjectClass::classify(name),
            bbox,
            position: [0.0; 3],
        }
    }

    /// A 20x10 frame with three painted objects and one listed but hidden.
    fn frame() -> Observation {
        let (w, h) = (20, 10);
        let mut buf = vec![0u8; w * h];
        // Medikit, value 3: columns 2..=9, rows 1..=6 (8x6 = 48 pixels).
        for y in 1..=6 {
            for x in 2..=9 {
                buf[y * w + x] = 3;
            }
        }
        // Zombieman, value 7: an L shape, columns 12..=15, rows 2..=8.
        for y in 2..=8 {
            buf[y * w + 12] = 7;
        }
        for x in 12..=15 {
            buf[8 * w + x] = 7;
        }
        // A player (not a class), value 9: 2 pixels.
        buf[0] = 9;
        buf[1] = 9;
        Observation {
            width: w,
            height: h,
            labels_buffer: Some(buf),
            labels: vec![
                label(3, "Medikit", [2, 1, 8, 6]),
                label(7, "Zombieman", [12, 2, 4, 7]),
                label(9, "DoomPlayer", [0, 0, 2, 1]),
                // Listed, never drawn (occluded).
                label(11, "Stimpack", [0, 0, 5, 5]),
            ],
            ..Observation::default()
        }
    }

    #[test]
    fn boxes_are_the_tight_bounds_of_each_labels_pixels() {
        let rule = LabelRule { min_pixels: 20, min_side: 3, min_visible: 0.1 };
        let b = boxes_from_labels(&frame(), &rule);
        assert_eq!(b.len(), 2, "{b:?}");
        assert_eq!(b[0].class, ObjectClass::HealthPack.index());
        assert_eq!(b[0].bbox, BBox { x0: 2.0, y0: 1.0, x1: 10.0, y1: 7.0 });
        assert_eq!(b[0].pixels, 48);
        assert!(!b[0].difficult);
        assert_eq!(b[1].class, ObjectClass::Monster.index());
        assert_eq!(b[1].bbox, BBox { x0: 12.0, y0: 2.0, x1: 16.0, y1: 9.0 });
        assert_eq!(b[1].pixels, 10);
        // 10 visible pixels < 20: difficult.
        assert!(b[1].difficult);
    }

    #[test]
    fn a_box_around_a_centre_has_that_centre_and_size() {
        // Centre (3, 2) cells, 4 x 2 cells, 5 pixels a cell.
        let b = BBox::around((3.0, 2.0), (4.0, 2.0), 5.0);
        assert_eq!(b, BBox { x0: 5.0, y0: 5.0, x1: 25.0, y1: 15.0 });
        assert_eq!(b.centre(), (15.0, 10.0));
        assert_eq!((b.width(), b.height()), (20.0, 10.0));
    }

    #[test]
    fn heavily_occluded_objects_are_difficult() {
        let mut f = frame();
        // The engine says the medikit's sprite is 40x30: 48 of 1200 visible.
        f.labels[0].bbox = [0, 0, 40, 30];
        let rule = LabelRule { min_pixels: 1, min_side: 1, min_visible: 0.1 };
        let b = boxes_from_labels(&f, &rule);
        assert!(b[0].difficult);
        assert!(!b[1].difficult);
    }

    #[test]
    fn class_mask_marks_only_classified_objects() {
        let m = class_mask(&frame());
        assert_eq!(m[20 + 2], 1 + ObjectClass::HealthPack.index() as u8);
        assert_eq!(m[8 * 20 + 15], 1 + ObjectClass::Monster.index() as u8);
        assert_eq!(m[0], 0, "players are not a class");
        assert_eq!(m.iter().filter(|&&v| v != 0).count(), 48 + 10);
    }

    #[test]
    fn iou_known_values() {
        let a = BBox { x0: 0.0, y0: 0.0, x1: 10.0, y1: 10.0 };
        let b = BBox { x0: 5.0, y0: 0.0, x1: 15.0, y1: 10.0 };
        assert!((a.iou(&b) - 50.0 / 150.0).abs() < 1e-6);
        assert_eq!(a.iou(&a), 1.0);
        let far = BBox { x0: 20.0, y0: 20.0, x1: 30.0, y1: 30.0 };
        assert_eq!(a.iou(&far), 0.0);
        assert_eq!(b.flipped(20.0), BBox { x0: 5.0, y0: 0.0, x1: 15.0, y1: 10.0 });
        assert_eq!(a.flipped(20.0), BBox { x0: 10.0, y0: 0.0, x1: 20.0, y1: 10.0 });
    }
}
