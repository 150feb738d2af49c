//! Pictures of detections: frames with ground truth and detected boxes.

use crate::ap::Detection;
use crate::boxes::{BBox, GtBox};

/// The people-view colours of the paper's classes (monsters red, health
/// purple, high-grade weapons violet, high-grade ammo blue, other yellow).
pub const CLASS_COLOURS: [[u8; 3]; 5] = [[230, 30, 30], [200, 60, 255], [140, 0, 200], [40, 90, 255], [255, 220, 0]];

/// Draws a box outline `t` pixels thick into an RGB24 image.
pub fn draw_box(rgb: &mut [u8], w: usize, h: usize, b: &BBox, colour: [u8; 3], t: usize) {
    let x0 = (b.x0.floor().max(0.0) as usize).min(w.saturating_sub(1));
    let y0 = (b.y0.floor().max(0.0) as usize).min(h.saturating_sub(1));
    let x1 = (b.x1.ceil().max(1.0) as usize).clamp(x0 + 1, w);
    let y1 = (b.y1.ceil().max(1.0) as usize).clamp(y0 + 1, h);
    let mut put = |x: usize, y: usize| {
        let i = (y * w + x) * 3;
        rgb[i..i + 3].copy_from_slice(&colour);
    };
    for k in 0..t {
        for x in x0..x1 {
            put(x, (y0 + k).min(y1 - 1));
            put(x, y1.saturating_sub(1 + k).max(y0));
        }
        for y in y0..y1 {
            put((x0 + k).min(x1 - 1), y);
            put(x1.saturating_sub(1 + k).max(x0), y);
        }
    }
}

/// A frame with its ground truth (white, difficult grey, 1 px) and the
/// detections scoring at least `min_score` (class colour, 2 px).
pub fn annotate(rgb: &[u8], w: usize, h: usize, gts: &[GtBox], dets: &[Detection], min_score: f32) -> Vec<u8> {
    let mut out = rgb.to_vec();
    for g in gts {
        let c = if g.difficult { [120, 120, 120] } else { [255, 255, 255] };
        draw_box(&mut out, w, h, &g.bbox, c, 1);
    }
    for d in dets.iter().filter(|d| d.score >= min_score) {
        let grown = BBox { x0: d.bbox.x0 - 1.0, y0: d.bbox.y0 - 1.0, x1: d.bbox.x1 + 1.0, y1: d.bbox.y1 + 1.0 };
        draw_box(&mut out, w, h, &grown, CLASS_COLOURS[d.class % CLASS_COLOURS.len()], 2);
    }
    out
}

/// Tiles equal-sized RGB24 images into a grid `cols` wide.
pub fn grid(images: &[Vec<u8>], w: usize, h: usize, cols: usize) -> (Vec<u8>, usize, usize) {
    let cols = cols.max(1).min(images.len().max(1));
    let rows = images.len().div_ceil(cols);
    let (gw, gh) = (cols * w, rows * h);
    let mut out = vec![0u8; gw * gh * 3];
    for (i, img) in images.iter().enumerate() {
        let (ox, oy) = ((i % cols) * w, (i / cols) * h);
        for y in 0..h {
            let src = &img[y * w * 3..(y + 1) * w * 3];
            let d = ((oy + y) * gw + ox) * 3;
            out[d..d + w * 3].copy_from_slice(src);
        }
    }
    (out, gw, gh)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outline_only() {
        let (w, h) = (10, 8);
        let mut img = vec![0u8; w * h * 3];
        draw_box(&mut img, w, h, &BBox { x0: 2.0, y0: 1.0, x1: 6.0, y1: 5.0 }, [9, 9, 9], 1);
        let lit = |x: usize, y: usize| img[(y * w + x) * 3] == 9;
        assert!(lit(2, 1) && lit(5, 1) && lit(2, 4) && lit(5, 4) && lit(3, 1) && lit(2, 3));
        assert!(!lit(3, 2) && !lit(6, 1) && !lit(1, 1));
        assert_eq!(img.chunks(3).filter(|p| p[0] == 9).count(), 12);
    }

    #[test]
    fn grid_places_tiles() {
        let a = vec![1u8; 2 * 2 * 3];
        let b = vec![2u8; 2 * 2 * 3];
        let (g, gw, gh) = grid(&[a, b.clone(), b], 2, 2, 2);
        assert_eq!((gw, gh), (4, 4));
        assert_eq!(g[0], 1);
        assert_eq!(g[2 * 3], 2);
        assert_eq!(g[(2 * 4) * 3], 2);
        assert_eq!(g[(2 * 4 + 2) * 3], 0);
    }
}
