//! The ViZDoom camera model.

/// Pinhole intrinsics of the engine's camera.
///
/// ViZDoom renders with a 90 degree horizontal field of view and Doom's
/// non-square pixels: at 320x240, K = [[160, 0, 159.5], [0, 192, 119.5],
/// [0, 0, 1]] (`fy = 1.2 fx`, measured; see `docs/vizdoom-facts.md`). Other
/// 4:3 resolutions scale with the image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// Focal length along image columns, pixels.
    pub fx: f64,
    /// Focal length along image rows, pixels.
    pub fy: f64,
    /// Principal point column.
    pub cx: f64,
    /// Principal point row.
    pub cy: f64,
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
}

impl Intrinsics {
    /// The engine's camera at a given 4:3 resolution.
    pub fn vizdoom(width: usize, height: usize) -> Self {
        let fx = width as f64 / 2.0;
        Self {
            fx,
            fy: fx * 1.2 * (height as f64 * 4.0 / 3.0) / width as f64,
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
            width,
            height,
        }
    }

    /// Back-projects pixel (u, v) at z-depth `z` into the camera frame as
    /// (forward, left, up) relative to the eye.
    pub fn back_project(&self, u: f64, v: f64, z: f64) -> (f64, f64, f64) {
        (z, (self.cx - u) * z / self.fx, -(v - self.cy) * z / self.fy)
    }

    /// Projects a point (forward, left, up) in the camera frame to pixel
    /// coordinates; `None` behind the camera.
    pub fn project(&self, forward: f64, left: f64, up: f64) -> Option<(f64, f64)> {
        (forward > 1e-9).then(|| (self.cx - left * self.fx / forward, self.cy - up * self.fy / forward))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn k_at_320x240_matches_measurement() {
        let k = Intrinsics::vizdoom(320, 240);
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (160.0, 192.0, 159.5, 119.5));
        let k = Intrinsics::vizdoom(640, 480);
        assert_eq!((k.fx, k.fy), (320.0, 384.0));
    }

    #[test]
    fn projection_round_trip() {
        let k = Intrinsics::vizdoom(320, 240);
        let (f, l, u) = k.back_project(10.0, 200.0, 50.0);
        let (pu, pv) = k.project(f, l, u).expect("in front");
        assert!((pu - 10.0).abs() < 1e-9 && (pv - 200.0).abs() < 1e-9);
        // The principal point looks straight ahead.
        assert_eq!(k.back_project(159.5, 119.5, 7.0), (7.0, 0.0, 0.0));
        assert!(k.project(-1.0, 0.0, 0.0).is_none());
    }
}
