//! The pyramid's image operations: the bilinear resize between levels and
//! the Gaussian blur BRIEF reads.

/// Bilinear resize (fixed point, pixel-centre aligned, as OpenCV's
/// INTER_LINEAR). Separable: each output row first blends its two source
/// rows over the whole width (contiguous, so vectorised), then picks and
/// blends two columns of that per output pixel; the same integer sums as
/// blending the four pixels at once, so the same bytes (the extraction
/// 2.46 -> 2.31 ms a frame).
#[multiversion::multiversion(targets("x86_64+avx2"))]
pub fn resize_bilinear(src: &[u8], sw: usize, sh: usize, dw: usize, dh: usize, out: &mut Vec<u8>) {
    out.clear();
    out.resize(dw * dh, 0);
    let (fx, fy) = (sw as f32 / dw as f32, sh as f32 / dh as f32);
    let map = |i: usize, f: f32, n: usize| -> (usize, usize, u32) {
        let p = ((i as f32 + 0.5) * f - 0.5).max(0.0);
        let i0 = (p as usize).min(n - 1);
        let i1 = (i0 + 1).min(n - 1);
        let w1 = ((p - i0 as f32) * 256.0).round() as u32;
        (i0, i1, w1.min(256))
    };
    let xs: Vec<(usize, usize, u32)> = (0..dw).map(|i| map(i, fx, sw)).collect();
    // 255 * 256 fits a u16: the vertical blend before its rounding.
    let mut col = vec![0u16; sw];
    for y in 0..dh {
        let (y0, y1, wy) = map(y, fy, sh);
        let (r0, r1) = (&src[y0 * sw..(y0 + 1) * sw], &src[y1 * sw..(y1 + 1) * sw]);
        let (w0, w1) = (256 - wy as u16, wy as u16);
        for ((c, &a), &b) in col.iter_mut().zip(r0).zip(r1) {
            *c = u16::from(a) * w0 + u16::from(b) * w1;
        }
        let row = &mut out[y * dw..(y + 1) * dw];
        for (o, &(x0, x1, wx)) in row.iter_mut().zip(&xs) {
            let v = u32::from(col[x0]) * (256 - wx) + u32::from(col[x1]) * wx;
            *o = ((v + (1 << 15)) >> 16) as u8;
        }
    }
}

/// 7x7 Gaussian blur, sigma 2 (ORB-SLAM2 blurs each level before BRIEF),
/// separable, integer weights summing to 256, borders replicated.
#[multiversion::multiversion(targets("x86_64+avx2"))]
pub(super) fn gaussian7(src: &[u8], w: usize, h: usize, tmp: &mut Vec<u16>, out: &mut Vec<u8>) {
    const K: [u32; 7] = [18, 34, 49, 54, 49, 34, 18];
    tmp.clear();
    tmp.resize(w * h, 0);
    out.clear();
    out.resize(w * h, 0);
    let clampi = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
    let tap = |r: &[u8], x: usize| -> u16 {
        K.iter().enumerate().map(|(k, &kw)| kw * r[clampi(x as isize + k as isize - 3, r.len())] as u32).sum::<u32>()
            as u16
    };
    for (r, t) in src.chunks_exact(w).zip(tmp.chunks_exact_mut(w)) {
        for (tv, win) in t[3..w - 3].iter_mut().zip(r.windows(7)) {
            let a = |k: usize| win[k] as u32;
            *tv = (18 * (a(0) + a(6)) + 34 * (a(1) + a(5)) + 49 * (a(2) + a(4)) + 54 * a(3)) as u16;
        }
        for x in (0..3).chain(w - 3..w) {
            t[x] = tap(r, x);
        }
    }
    for y in 0..h {
        let rows: [&[u16]; 7] = std::array::from_fn(|k| {
            let r = clampi(y as isize + k as isize - 3, h);
            &tmp[r * w..(r + 1) * w]
        });
        let o = &mut out[y * w..(y + 1) * w];
        for (x, ov) in o.iter_mut().enumerate() {
            let a = |k: usize| rows[k][x] as u32;
            let acc = K[0] * (a(0) + a(6)) + K[1] * (a(1) + a(5)) + K[2] * (a(2) + a(4)) + K[3] * a(3);
            *ov = ((acc + (1 << 15)) >> 16) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::orb::tests::blobs;

    #[test]
    fn resize_equals_the_four_pixel_blend() {
        let (sw, sh) = (77, 53);
        let src = blobs(sw, sh, 3);
        for (dw, dh) in [(64, 44), (31, 20), (77, 53)] {
            let mut out = Vec::new();
            resize_bilinear(&src, sw, sh, dw, dh, &mut out);
            let map = |i: usize, src_n: usize, dst_n: usize| {
                let p = ((i as f32 + 0.5) * (src_n as f32 / dst_n as f32) - 0.5).max(0.0);
                let i0 = (p as usize).min(src_n - 1);
                (i0, (i0 + 1).min(src_n - 1), (((p - i0 as f32) * 256.0).round() as u32).min(256))
            };
            for y in 0..dh {
                let (y0, y1, wy) = map(y, sh, dh);
                for x in 0..dw {
                    let (x0, x1, wx) = map(x, sw, dw);
                    let px = |yy: usize, xx: usize| u32::from(src[yy * sw + xx]);
                    let top = px(y0, x0) * (256 - wx) + px(y0, x1) * wx;
                    let bot = px(y1, x0) * (256 - wx) + px(y1, x1) * wx;
                    let want = ((top * (256 - wy) + bot * wy + (1 << 15)) >> 16) as u8;
                    assert_eq!(out[y * dw + x], want, "pixel ({x}, {y}) of {dw}x{dh}");
                }
            }
        }
    }
}
