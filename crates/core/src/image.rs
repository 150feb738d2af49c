//! Small image operations on row-major u8 buffers.

/// Converts RGB24 to grey with the ITU-R 601 luma weights (integer maths).
pub fn rgb_to_gray(rgb: &[u8], out: &mut Vec<u8>) {
    out.clear();
    out.extend(
        rgb.chunks_exact(3).map(|p| ((77 * p[0] as u32 + 150 * p[1] as u32 + 29 * p[2] as u32 + 128) >> 8) as u8),
    );
}

/// Area-resampling taps for `n` source pixels onto `m` destination
/// pixels: for each destination pixel, the source pixels under it and the
/// share of it each covers (fractional borders weighted; summing to 1).
pub fn area_taps(n: usize, m: usize) -> Vec<Vec<(usize, f32)>> {
    let s = n as f64 / m as f64;
    (0..m)
        .map(|o| {
            let (a, b) = (o as f64 * s, (o + 1) as f64 * s);
            let mut taps = Vec::new();
            let mut i = a.floor() as usize;
            while (i as f64) < b && i < n {
                let cover = (b.min(i as f64 + 1.0) - a.max(i as f64)).max(0.0);
                if cover > 1e-9 {
                    taps.push((i, (cover / s) as f32));
                }
                i += 1;
            }
            taps
        })
        .collect()
}

/// Resizes a single-channel image by averaging the source area under each
/// destination pixel (fractional borders weighted), as a downscaler should:
/// no aliasing from skipped pixels.
pub fn resize_area(src: &[u8], w: usize, h: usize, ow: usize, oh: usize) -> Vec<u8> {
    assert_eq!(src.len(), w * h, "buffer size does not match {w}x{h}");
    let xs = area_taps(w, ow);
    let ys = area_taps(h, oh);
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

/// Parses an image size `WIDTHxHEIGHT` (e.g. `320x240`; `X` also
/// separates), the one parser every command's size arguments use.
pub fn parse_wxh(s: &str) -> Result<(usize, usize), String> {
    let bad = || format!("'{s}': expected WIDTHxHEIGHT, e.g. 320x240");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    Ok((w.trim().parse().map_err(|_| bad())?, h.trim().parse().map_err(|_| bad())?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_and_bad_ones_say_what_is_expected() {
        assert_eq!(parse_wxh("320x240"), Ok((320, 240)));
        assert_eq!(parse_wxh(" 192 X 144 "), Ok((192, 144)));
        for bad in ["320", "x240", "320x", "axb", "320x240x3"] {
            assert!(parse_wxh(bad).expect_err(bad).contains("WIDTHxHEIGHT"), "{bad}");
        }
    }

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
        // Taps: 5 -> 3 pixels, each weight a covered share of 5/3.
        let t = area_taps(5, 3);
        assert_eq!(t[1].iter().map(|p| p.0).collect::<Vec<_>>(), vec![1, 2, 3]);
        for taps in &t {
            assert!((taps.iter().map(|p| p.1).sum::<f32>() - 1.0).abs() < 1e-6);
        }
        assert!((t[0][1].1 - 0.4).abs() < 1e-6, "pixel 1 covers 2/3 of the first 5/3-pixel span");
        // Constant images stay constant at non-integer ratios.
        let flat = vec![42u8; 320 * 240];
        assert!(resize_area(&flat, 320, 240, 84, 84).iter().all(|&v| v == 42));
    }
}
