//! Small image operations on row-major u8 buffers.

/// Converts RGB24 to grey with the ITU-R 601 luma weights (integer maths).
pub fn rgb_to_gray(rgb: &[u8], out: &mut Vec<u8>) {
    out.clear();
    out.extend(
        rgb.chunks_exact(3).map(|p| ((77 * p[0] as u32 + 150 * p[1] as u32 + 29 * p[2] as u32 + 128) >> 8) as u8),
    );
}

/// Resizes a single-channel image by averaging the source area under each
/// destination pixel (fractional borders weighted), as a downscaler should:
/// no aliasing from skipped pixels.
pub fn resize_area(src: &[u8], w: usize, h: usize, ow: usize, oh: usize) -> Vec<u8> {
    assert_eq!(src.len(), w * h, "buffer size does not match {w}x{h}");
    let sx = w as f32 / ow as f32;
    let sy = h as f32 / oh as f32;
    let spans = |n: usize, s: f32, lim: usize| -> Vec<Vec<(usize, f32)>> {
        (0..n)
            .map(|i| {
                let (a, b) = (i as f32 * s, (i + 1) as f32 * s);
                let mut v = Vec::new();
                let mut k = a.floor() as usize;
                while (k as f32) < b && k < lim {
                    let wgt = (b.min(k as f32 + 1.0) - a.max(k as f32)).max(0.0);
                    if wgt > 0.0 {
                        v.push((k, wgt));
                    }
                    k += 1;
                }
                v
            })
            .collect()
    };
    let xs = spans(ow, sx, w);
    let ys = spans(oh, sy, h);
    let mut out = vec![0u8; ow * oh];
    let mut row = vec![0f32; ow];
    for (oy, yspan) in ys.iter().enumerate() {
        row.iter_mut().for_each(|r| *r = 0.0);
        let mut wy_sum = 0.0;
        for &(y, wy) in yspan {
            wy_sum += wy;
            let line = &src[y * w..(y + 1) * w];
            for (ox, xspan) in xs.iter().enumerate() {
                let mut acc = 0.0;
                for &(x, wx) in xspan {
                    acc += line[x] as f32 * wx;
                }
                row[ox] += acc * wy;
            }
        }
        for (ox, xspan) in xs.iter().enumerate() {
            let wx_sum: f32 = xspan.iter().map(|s| s.1).sum();
            out[oy * ow + ox] = (row[ox] / (wx_sum * wy_sum)).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gray_of_primaries() {
        let mut g = Vec::new();
        rgb_to_gray(&[255, 255, 255, 0, 0, 0, 255, 0, 0], &mut g);
        assert_eq!(g, vec![255, 0, 77]);
    }

    #[test]
    fn area_resize_averages_blocks() {
        // 4x2 -> 2x1: each output pixel is the mean of a 2x2 block.
        let src = [0, 10, 100, 200, 20, 30, 100, 0];
        assert_eq!(resize_area(&src, 4, 2, 2, 1), vec![15, 100]);
        // Constant images stay constant at non-integer ratios.
        let flat = vec![42u8; 320 * 240];
        assert!(resize_area(&flat, 320, 240, 84, 84).iter().all(|&v| v == 42));
    }
}
