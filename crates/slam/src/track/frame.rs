//! Frame preparation (ORB-SLAM2's `Frame`): the engine buffers checked, the
//! grey image, the blocking points
//! for the physics, and the ORB keypoints with a depth each (step 1 of the
//! module documentation).

use slamdoom_core::Observation;

use super::Tracker;
use crate::depth::{KeypointDepth, Surface, flat_plane_depth, wall_plane_depth};
use crate::free_path::blocking_points;
use crate::orb::{Descriptor, Features};
use crate::reloc::QueryPoint;
use crate::solve::camera_to_body;
use crate::{Error, Result};

#[cfg(doc)]
use super::TrackerConfig;
#[cfg(doc)]
use crate::depth::DepthModel;

/// One frame as the tracker reads it: borrowed engine buffers.
#[derive(Clone, Copy, Debug)]
pub struct Frame<'a> {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// RGB24, row-major.
    pub rgb: &'a [u8],
    /// Depth buffer (u8, see [`DepthModel`]).
    pub depth: &'a [u8],
    /// Labels buffer (0 = background); pixels on objects get no depth.
    pub labels: Option<&'a [u8]>,
}

impl<'a> Frame<'a> {
    /// The frame of an observation; the depth buffer is required, the
    /// labels buffer is used when present.
    pub fn from_observation(obs: &'a Observation) -> Result<Self> {
        let depth = obs.depth.as_deref().ok_or(Error::MissingBuffer("depth"))?;
        let f =
            Self { width: obs.width, height: obs.height, rgb: &obs.rgb, depth, labels: obs.labels_buffer.as_deref() };
        f.check()?;
        Ok(f)
    }

    /// The buffers' sizes agree and the frame is not empty.
    pub(super) fn check(&self) -> Result<()> {
        let n = self.width * self.height;
        let ok = self.rgb.len() == 3 * n && self.depth.len() == n && self.labels.is_none_or(|l| l.len() == n);
        if ok && n > 0 { Ok(()) } else { Err(Error::BadFrame { width: self.width, height: self.height }) }
    }
}

/// A keypoint of the current frame with a 3-D point.
#[derive(Clone, Copy, Debug)]
pub(super) struct Cur {
    /// The point in the body frame ([`camera_to_body`]), map units.
    pub(super) body: [f64; 3],
    /// The keypoint, pixels.
    pub(super) pixel: [f64; 2],
    /// Its pyramid level.
    pub(super) level: u8,
    /// Its descriptor.
    pub(super) desc: Descriptor,
}

impl Tracker {
    /// The frame is whole and of the size the tracker was made for.
    pub(super) fn check_frame(&self, frame: &Frame<'_>) -> Result<()> {
        frame.check()?;
        if (frame.width, frame.height) != (self.k.width, self.k.height) {
            return Err(Error::BadFrame { width: frame.width, height: frame.height });
        }
        Ok(())
    }

    /// This frame's blocking points for the next step's physics
    /// ([`TrackerConfig::collide`]; needs the labels buffer) take the place
    /// of the last frame's, which are returned for this one.
    pub(super) fn swap_blockers(&mut self, frame: &Frame<'_>) -> Vec<[f64; 2]> {
        match (self.cfg.collide, frame.labels) {
            (Some(c), Some(labels)) => std::mem::replace(
                &mut self.blockers,
                blocking_points(frame.depth, labels, &self.k, &self.depth, c.reach),
            ),
            _ => std::mem::take(&mut self.blockers),
        }
    }

    /// Makes the frame's grey image (`self.gray`).
    pub(super) fn grey(&mut self, frame: &Frame<'_>) {
        slamdoom_core::image::rgb_to_gray(frame.rgb, &mut self.gray);
    }

    /// The keypoints of `feats` with a usable depth, as 3-D points in the
    /// body frame: a wall keypoint's depth from the line fitted along its
    /// row ([`TrackerConfig::plane_depth`]) or its own byte, a floor or
    /// ceiling keypoint's from the line fitted along its column
    /// ([`TrackerConfig::floor_depth`]), none on objects.
    pub(super) fn keypoints_with_depth(&self, frame: &Frame<'_>, feats: &Features) -> Vec<Cur> {
        let mut cur = Vec::with_capacity(feats.keypoints.len());
        for (kp, d) in feats.keypoints.iter().zip(&feats.descriptors) {
            let (u, v) = (kp.x.round() as usize, kp.y.round() as usize);
            let z = match self.depth.at(frame.depth, frame.labels, frame.width, u, v) {
                Some((z, Surface::Wall)) if self.cfg.plane_depth => Some(
                    wall_plane_depth(&self.depth, frame.depth, frame.labels, frame.width, kp.x as f64, v).unwrap_or(z),
                ),
                Some((z, _)) => Some(z),
                None if self.cfg.floor_depth => frame.labels.and_then(|labels| {
                    flat_plane_depth(&self.depth, frame.depth, labels, frame.width, u, kp.y as f64, self.k.cy)
                }),
                None => None,
            };
            if let Some(z) = z {
                let body = camera_to_body(self.k.back_project(kp.x as f64, kp.y as f64, z));
                cur.push(Cur { body, pixel: [kp.x as f64, kp.y as f64], level: kp.level, desc: *d });
            }
        }
        cur
    }

    /// The current keypoints as the database's queries take them.
    pub(super) fn query_points(&self, cur: &[Cur]) -> Vec<QueryPoint> {
        let s = self.cfg.orb.scale_factor as f64;
        cur.iter()
            .map(|c| QueryPoint { body: c.body, pixel: c.pixel, sigma_px: s.powi(c.level as i32), desc: c.desc })
            .collect()
    }
}
