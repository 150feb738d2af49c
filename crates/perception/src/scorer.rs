//! [`EpisodeScorer`]: one episode of a [`ReconstructedSource`] scored
//! against the ground truth its observations carry. Evaluation and the
//! trainer both use it; the source itself never sees what it reads.

use serde::Serialize;
use slamdoom_core::{Observation, Pose};
use slamdoom_detect::LabelRule;
use slamdoom_detect::boxes::boxes_from_labels;
use slamdoom_semmap::{MapObject, MapSource, Segment, visible_objects, walls_from_sectors};

use crate::ReconstructedSource;
use crate::score::{OBJECT_RADIUS, ObjectMatches, TrueObject, anchor, ate_rmse, match_objects, segments_to_map_frame};

/// An episode's scores (see `slamdoom perception eval`).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct EpisodeScores {
    /// Frames scored.
    pub frames: usize,
    /// Planar RMSE of the tracked pose, aligned by the first pose (by the
    /// pose where the tracker last restarted, after a restart), units.
    pub ate_rmse: f64,
    /// Frames the tracker called tracked.
    pub tracked_fraction: f64,
    /// Frames whose depth was fused (the others: not tracked, or the view
    /// height was settling).
    pub fused_fraction: f64,
    /// Times the tracker lost its map and the source started a new one.
    pub restarts: usize,
    /// Walls against the oracle's (`fusion eval`'s scores, 1-cell
    /// tolerance), in the map's frame.
    pub wall_iou: f64,
    /// Reconstructed wall cells near an oracle wall.
    pub wall_precision: f64,
    /// Oracle wall cells in the explored area near a reconstructed one.
    pub wall_recall: f64,
    /// Mean symmetric chamfer distance, units.
    pub chamfer: f64,
    /// Reconstructed wall cells (the map's size: a shorter range scores
    /// higher on fewer cells).
    pub wall_cells: usize,
    /// Oracle wall cells in the explored area (what recall counts).
    pub oracle_wall_cells: usize,
    /// Cells the fusion observed (the explored area).
    pub explored_cells: usize,
    /// Reconstructed objects matched to a visible true one of their class
    /// within 32 units (`None`: no frame carried the labels buffer that
    /// tells which objects are visible).
    pub object_precision: Option<f64>,
    /// Visible true objects (not difficult) matched.
    pub object_recall: Option<f64>,
    /// Mean distance of the matches, units.
    pub object_error: Option<f64>,
    /// Reconstructed objects, over the frames with labels.
    pub objects_reconstructed: usize,
    /// Visible true objects asked for, over the frames with labels.
    pub objects_required: usize,
}

/// Accumulates one episode's scores, frame by frame.
#[derive(Clone, Debug)]
pub struct EpisodeScorer {
    oracle_walls: Vec<Segment>,
    anchor: Pose,
    pairs: Vec<(Pose, Pose)>,
    objects: ObjectMatches,
    labelled_frames: usize,
    tracked: usize,
    fused: usize,
    restarts: usize,
}

impl EpisodeScorer {
    /// A scorer for the episode whose first observation is `first`: its
    /// pose anchors the map's frame; its sectors give the oracle's walls
    /// (`None` without sectors).
    pub fn new(first: &Observation) -> Option<Self> {
        let sectors = first.sectors.as_ref()?;
        Some(Self {
            oracle_walls: walls_from_sectors(sectors),
            anchor: first.pose,
            pairs: Vec::new(),
            objects: ObjectMatches::default(),
            labelled_frames: 0,
            tracked: 0,
            fused: 0,
            restarts: 0,
        })
    }

    /// The world pose of the map's origin (the first pose, or the pose at
    /// the last restart).
    pub fn anchor(&self) -> Pose {
        self.anchor
    }

    /// The oracle's walls, world frame.
    pub fn oracle_walls(&self) -> &[Segment] {
        &self.oracle_walls
    }

    /// Frames observed so far.
    pub fn frames(&self) -> usize {
        self.pairs.len()
    }

    /// Scores the frame `src` has just been updated with (`obs`).
    pub fn observe(&mut self, src: &ReconstructedSource, obs: &Observation) {
        let rep = src.report();
        if rep.restarted {
            // A new map starts where the tracker gave up: align it there.
            self.restarts += 1;
            self.anchor = obs.pose;
        }
        self.tracked += usize::from(rep.tracked);
        self.fused += usize::from(rep.fused);
        self.pairs.push((anchor(&self.anchor, &src.pose()), obs.pose));
        if obs.labels_buffer.is_some() {
            self.labelled_frames += 1;
            let world: Vec<MapObject> = src.map().objects.iter().map(|o| self.to_world(o)).collect();
            self.objects.add(&match_objects(&world, &true_objects(obs), OBJECT_RADIUS));
        }
    }

    /// A map object (map frame) in the world.
    pub fn to_world(&self, o: &MapObject) -> MapObject {
        let p = anchor(&self.anchor, &Pose { x: o.x, y: o.y, z: 0.0, yaw: 0.0 });
        MapObject { class: o.class, x: p.x, y: p.y }
    }

    /// The scores so far; the walls are those of `src`'s map now.
    pub fn finish(&self, src: &ReconstructedSource) -> EpisodeScores {
        let n = self.pairs.len().max(1) as f64;
        let walls = slamdoom_fusion::score::score(
            &src.wall_grid(),
            &segments_to_map_frame(&self.anchor, &self.oracle_walls),
            1,
        );
        let labelled = self.labelled_frames > 0;
        EpisodeScores {
            frames: self.pairs.len(),
            ate_rmse: ate_rmse(&self.pairs),
            tracked_fraction: self.tracked as f64 / n,
            fused_fraction: self.fused as f64 / n,
            restarts: self.restarts,
            wall_iou: walls.wall_iou,
            wall_precision: walls.wall_precision,
            wall_recall: walls.wall_recall,
            chamfer: walls.chamfer,
            wall_cells: walls.reconstructed_cells,
            oracle_wall_cells: walls.oracle_cells,
            explored_cells: walls.explored_cells,
            object_precision: labelled.then(|| self.objects.precision()),
            object_recall: labelled.then(|| self.objects.recall()),
            object_error: self.objects.mean_error(),
            objects_reconstructed: self.objects.reconstructed,
            objects_required: self.objects.required,
        }
    }
}

/// The visible true objects of a frame with their difficult flags (the
/// detector evaluation's rule).
pub fn true_objects(obs: &Observation) -> Vec<TrueObject> {
    let mut vis = Vec::new();
    visible_objects(obs, &mut vis);
    let boxes = boxes_from_labels(obs, &LabelRule::default());
    // Both walk the label list in order, keeping the classified labels that
    // reach the buffer: the same objects in the same order.
    if boxes.len() != vis.len() {
        return vis.into_iter().map(|object| TrueObject { object, difficult: false }).collect();
    }
    vis.into_iter().zip(boxes).map(|(object, b)| TrueObject { object, difficult: b.difficult }).collect()
}
