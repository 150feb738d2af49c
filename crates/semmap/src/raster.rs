//! Rasterising primitives on a square `n x n` surface in continuous pixel
//! coordinates: pixel (col, row) covers [col, col+1) x [row, row+1), its
//! centre is (col + 0.5, row + 0.5), and a point lands in the pixel of its
//! floor.

use crate::render::Layer;

/// Somewhere to put pixels: a grey or an RGB buffer.
pub(crate) trait Surface {
    /// Side of the square surface, pixels.
    fn size(&self) -> usize;
    /// Sets pixel `i` (row-major index) to the colour of `layer`.
    fn put(&mut self, i: usize, layer: Layer);
}

/// A grey buffer: one byte per pixel, [`Layer::grey`] levels.
pub(crate) struct Gray<'a>(pub &'a mut [u8], pub usize);

impl Surface for Gray<'_> {
    fn size(&self) -> usize {
        self.1
    }
    #[inline]
    fn put(&mut self, i: usize, layer: Layer) {
        self.0[i] = layer.grey();
    }
}

/// An RGB24 buffer, [`Layer::colour`] colours.
pub(crate) struct Rgb<'a>(pub &'a mut [u8], pub usize);

impl Surface for Rgb<'_> {
    fn size(&self) -> usize {
        self.1
    }
    #[inline]
    fn put(&mut self, i: usize, layer: Layer) {
        self.0[3 * i..3 * i + 3].copy_from_slice(&layer.colour());
    }
}

/// The pixel holding continuous point `p`, if it is on the surface.
#[inline]
pub(crate) fn pixel(p: (f64, f64), n: usize) -> Option<(usize, usize)> {
    let (x, y) = (p.0.floor(), p.1.floor());
    (x >= 0.0 && y >= 0.0 && x < n as f64 && y < n as f64).then_some((x as usize, y as usize))
}

/// Sets the pixel holding `p`, if any.
#[inline]
pub(crate) fn dot(s: &mut impl Surface, p: (f64, f64), layer: Layer) {
    let n = s.size();
    if let Some((x, y)) = pixel(p, n) {
        s.put(y * n + x, layer);
    }
}

/// Clips the segment p0-p1 to the surface (Liang-Barsky), keeping it inside
/// [0, n) on both axes.
fn clip(p0: (f64, f64), p1: (f64, f64), n: usize) -> Option<((f64, f64), (f64, f64))> {
    let hi = n as f64 - 1e-9;
    let (dx, dy) = (p1.0 - p0.0, p1.1 - p0.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [(-dx, p0.0), (dx, hi - p0.0), (-dy, p0.1), (dy, hi - p0.1)] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
            if t0 > t1 {
                return None;
            }
        }
    }
    let at = |t: f64| ((p0.0 + t * dx).clamp(0.0, hi), (p0.1 + t * dy).clamp(0.0, hi));
    Some((at(t0), at(t1)))
}

/// A 1-pixel line from p0 to p1 (Bresenham between the end points' pixels),
/// clipped to the surface.
pub(crate) fn line(s: &mut impl Surface, p0: (f64, f64), p1: (f64, f64), layer: Layer) {
    let n = s.size();
    let Some((a, b)) = clip(p0, p1, n) else { return };
    let (mut x, mut y) = (a.0 as i64, a.1 as i64);
    let (x1, y1) = (b.0 as i64, b.1 as i64);
    let (dx, dy) = ((x1 - x).abs(), -(y1 - y).abs());
    let (sx, sy) = (if x < x1 { 1 } else { -1 }, if y < y1 { 1 } else { -1 });
    let mut err = dx + dy;
    loop {
        s.put(y as usize * n + x as usize, layer);
        if x == x1 && y == y1 {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x += sx;
        }
        if e2 <= dx {
            err += dx;
            y += sy;
        }
    }
}

/// A `k x k` square centred on the pixel of `p` (for even `k`, one more
/// pixel before the centre than after), clipped.
pub(crate) fn blob(s: &mut impl Surface, p: (f64, f64), k: usize, layer: Layer) {
    let n = s.size() as i64;
    let (cx, cy) = (p.0.floor(), p.1.floor());
    if !cx.is_finite() || !cy.is_finite() {
        return;
    }
    let (cx, cy) = (cx as i64, cy as i64);
    let lo = (k / 2) as i64;
    let hi = k as i64 - 1 - lo;
    for y in (cy - lo).max(0)..=(cy + hi).min(n - 1) {
        for x in (cx - lo).max(0)..=(cx + hi).min(n - 1) {
            s.put((y * n + x) as usize, layer);
        }
    }
}

/// Fills the pixels whose centres lie inside the triangle (either winding),
/// clipped.
pub(crate) fn triangle(s: &mut impl Surface, t: [(f64, f64); 3], layer: Layer) {
    let n = s.size();
    let cross = |a: (f64, f64), b: (f64, f64), p: (f64, f64)| (b.0 - a.0) * (p.1 - a.1) - (b.1 - a.1) * (p.0 - a.0);
    let area = cross(t[0], t[1], t[2]);
    if area == 0.0 || !area.is_finite() {
        return;
    }
    let lo = |f: fn(f64, f64) -> f64, i: usize| {
        let v = [t[0], t[1], t[2]].map(|p| if i == 0 { p.0 } else { p.1 });
        f(f(v[0], v[1]), v[2])
    };
    let (x0, x1) = (lo(f64::min, 0).floor().max(0.0), lo(f64::max, 0).ceil().min(n as f64));
    let (y0, y1) = (lo(f64::min, 1).floor().max(0.0), lo(f64::max, 1).ceil().min(n as f64));
    let sign = area.signum();
    for y in y0 as usize..y1.max(y0) as usize {
        for x in x0 as usize..x1.max(x0) as usize {
            let c = (x as f64 + 0.5, y as f64 + 0.5);
            if (0..3).all(|i| sign * cross(t[i], t[(i + 1) % 3], c) >= 0.0) {
                s.put(y * n + x, layer);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn on(buf: &[u8], n: usize) -> Vec<(usize, usize)> {
        (0..n * n).filter(|&i| buf[i] != 0).map(|i| (i % n, i / n)).collect()
    }

    #[test]
    fn bresenham_known_lines() {
        let n = 8;
        let mut b = vec![0u8; n * n];
        line(&mut Gray(&mut b, n), (1.5, 1.5), (5.2, 3.9), Layer::Wall);
        // From pixel (1,1) to (5,3): dx 4, dy 2, one pixel per column, each
        // within half a pixel of the ideal line (ties at x = 2, 4 go up).
        assert_eq!(on(&b, n), vec![(1, 1), (2, 2), (3, 2), (4, 3), (5, 3)]);
        let mut b = vec![0u8; n * n];
        line(&mut Gray(&mut b, n), (6.0, 0.5), (6.9, 6.5), Layer::Wall); // vertical
        assert_eq!(on(&b, n), (0..=6).map(|y| (6, y)).collect::<Vec<_>>());
    }

    #[test]
    fn lines_are_clipped_to_the_surface() {
        let n = 8;
        let mut b = vec![0u8; n * n];
        line(&mut Gray(&mut b, n), (-10.0, 2.5), (20.0, 2.5), Layer::Wall);
        assert_eq!(on(&b, n), (0..8).map(|x| (x, 2)).collect::<Vec<_>>());
        let mut b = vec![0u8; n * n];
        line(&mut Gray(&mut b, n), (-10.0, -1.0), (-1.0, 20.0), Layer::Wall);
        line(&mut Gray(&mut b, n), (8.0, 0.0), (8.0, 8.0), Layer::Wall); // on the far edge: outside
        assert!(on(&b, n).is_empty());
    }

    #[test]
    fn blobs_and_triangles() {
        let n = 8;
        let mut b = vec![0u8; n * n];
        blob(&mut Gray(&mut b, n), (0.2, 4.7), 3, Layer::Agent);
        assert_eq!(on(&b, n), vec![(0, 3), (1, 3), (0, 4), (1, 4), (0, 5), (1, 5)]);
        let mut b = vec![0u8; n * n];
        // Right triangle with legs on pixel borders: the 15 pixels whose
        // centres satisfy (x + 0.5) + (y + 0.5) <= 5 (the edge counts).
        triangle(&mut Gray(&mut b, n), [(0.0, 0.0), (5.0, 0.0), (0.0, 5.0)], Layer::Agent);
        let got = on(&b, n);
        assert_eq!(got.len(), 15);
        assert!(got.iter().all(|&(x, y)| x + y <= 4));
        let mut c = vec![0u8; n * n];
        triangle(&mut Gray(&mut c, n), [(0.0, 0.0), (0.0, 5.0), (5.0, 0.0)], Layer::Agent);
        assert_eq!(b, c, "winding does not matter");
        let mut rgb = vec![0u8; n * n * 3];
        dot(&mut Rgb(&mut rgb, n), (7.5, 0.5), Layer::Wall);
        assert_eq!(&rgb[21..24], &Layer::Wall.colour());
    }
}
