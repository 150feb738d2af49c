//! Writing episodes as GIFs: panels side by side, a fixed colour cube.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result};

/// An RGB image being composed.
pub struct Canvas {
    /// Width in pixels.
    pub w: usize,
    /// Height in pixels.
    pub h: usize,
    /// RGB24 pixels.
    pub px: Vec<u8>,
}

impl Canvas {
    /// A black canvas.
    pub fn new(w: usize, h: usize) -> Self {
        Self { w, h, px: vec![0; w * h * 3] }
    }

    /// Pastes an RGB image at (x0, y0), scaled by nearest neighbour to
    /// `dw x dh`.
    #[allow(clippy::too_many_arguments)]
    pub fn paste_rgb(&mut self, src: &[u8], sw: usize, sh: usize, x0: usize, y0: usize, dw: usize, dh: usize) {
        for y in 0..dh.min(self.h.saturating_sub(y0)) {
            let sy = y * sh / dh;
            for x in 0..dw.min(self.w.saturating_sub(x0)) {
                let sx = x * sw / dw;
                let s = (sy * sw + sx) * 3;
                let d = ((y0 + y) * self.w + x0 + x) * 3;
                self.px[d..d + 3].copy_from_slice(&src[s..s + 3]);
            }
        }
    }

    /// Pastes a one-channel image through a colour map.
    #[allow(clippy::too_many_arguments)]
    pub fn paste_map(
        &mut self,
        src: &[u8],
        sw: usize,
        sh: usize,
        x0: usize,
        y0: usize,
        dw: usize,
        dh: usize,
        cmap: impl Fn(u8) -> [u8; 3],
    ) {
        for y in 0..dh.min(self.h.saturating_sub(y0)) {
            let sy = y * sh / dh;
            for x in 0..dw.min(self.w.saturating_sub(x0)) {
                let sx = x * sw / dw;
                let d = ((y0 + y) * self.w + x0 + x) * 3;
                self.px[d..d + 3].copy_from_slice(&cmap(src[sy * sw + sx]));
            }
        }
    }
}

/// Depth byte to a grey level (near is bright).
pub fn depth_colour(d: u8) -> [u8; 3] {
    let v = 255u8.saturating_sub(d.saturating_mul(2));
    [v, v, v]
}

/// Label value to a stable bright colour (0 = black background).
pub fn label_colour(v: u8) -> [u8; 3] {
    if v == 0 {
        return [0, 0, 0];
    }
    let h = (v as u32).wrapping_mul(2_654_435_761);
    [(h >> 24) as u8 | 0x40, (h >> 16) as u8 | 0x40, (h >> 8) as u8 | 0x40]
}

/// A GIF file being written, frame by frame, with a fixed 8x8x4 colour cube
/// (fast and good enough for Doom's palette; no per-frame quantiser).
pub struct GifWriter {
    enc: gif::Encoder<BufWriter<File>>,
    w: u16,
    h: u16,
    delay_cs: u16,
    idx: Vec<u8>,
}

fn cube_palette() -> Vec<u8> {
    let mut p = Vec::with_capacity(768);
    for i in 0..256u32 {
        let (r, g, b) = (i >> 5, (i >> 2) & 7, i & 3);
        p.extend([(r * 255 / 7) as u8, (g * 255 / 7) as u8, (b * 255 / 3) as u8]);
    }
    p
}

impl GifWriter {
    /// Creates `path` for frames of `w x h`, shown `delay_cs` centiseconds each.
    pub fn create(path: &Path, w: usize, h: usize, delay_cs: u16) -> Result<Self> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let f = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let (w, h) = (u16::try_from(w)?, u16::try_from(h)?);
        let mut enc = gif::Encoder::new(BufWriter::new(f), w, h, &cube_palette())?;
        enc.set_repeat(gif::Repeat::Infinite)?;
        Ok(Self { enc, w, h, delay_cs, idx: Vec::new() })
    }

    /// Appends one frame (RGB24, `w x h`).
    pub fn push(&mut self, c: &Canvas) -> Result<()> {
        anyhow::ensure!(c.w == self.w as usize && c.h == self.h as usize, "frame size changed");
        self.idx.clear();
        self.idx.extend(c.px.chunks_exact(3).map(|p| {
            // Round to the nearest level of each axis.
            let r = (p[0] as u16 * 7 + 127) / 255;
            let g = (p[1] as u16 * 7 + 127) / 255;
            let b = (p[2] as u16 * 3 + 127) / 255;
            (r << 5 | g << 2 | b) as u8
        }));
        let mut frame = gif::Frame::from_indexed_pixels(self.w, self.h, std::mem::take(&mut self.idx), None);
        frame.delay = self.delay_cs;
        self.enc.write_frame(&frame)?;
        self.idx = frame.buffer.into_owned();
        Ok(())
    }
}
