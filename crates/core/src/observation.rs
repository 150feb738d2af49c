//! What one game step returns.

use std::sync::Arc;

use crate::{ObjectClass, Pose};

/// The engine's game variables that every run reads.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GameVars {
    /// KILLCOUNT: monsters killed this episode.
    pub kills: f64,
    /// HEALTH.
    pub health: f64,
    /// ARMOR.
    pub armor: f64,
    /// SELECTED_WEAPON (slot number).
    pub weapon: f64,
    /// SELECTED_WEAPON_AMMO.
    pub ammo: f64,
    /// DEAD (non-zero once the player died).
    pub dead: bool,
    /// The scenario's own extra variables, in the order the env reports
    /// their names.
    pub extra: Vec<f64>,
}

/// One entry of the engine's label list: an object visible in this frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Label {
    /// Its value in the labels buffer.
    pub value: u8,
    /// Engine object id (not stable across steps for some pickups).
    pub object_id: u32,
    /// Engine object name.
    pub name: Arc<str>,
    /// The paper's class, if it is drawn at all.
    pub class: Option<ObjectClass>,
    /// Bounding box in pixels: left column, top row, width, height.
    pub bbox: [u16; 4],
    /// World position of the object (x, y, z).
    pub position: [f32; 3],
}

/// An object anywhere on the level (engine ground truth).
#[derive(Clone, Debug, PartialEq)]
pub struct WorldObject {
    /// Engine object id.
    pub id: u32,
    /// Engine object name.
    pub name: Arc<str>,
    /// The paper's class, if it is drawn.
    pub class: Option<ObjectClass>,
    /// World position (x, y, z).
    pub position: [f32; 3],
    /// Facing, degrees.
    pub angle: f32,
}

/// A line of a sector (a wall segment, or a two-sided step).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Line {
    /// First end point x.
    pub x1: f32,
    /// First end point y.
    pub y1: f32,
    /// Second end point x.
    pub x2: f32,
    /// Second end point y.
    pub y2: f32,
    /// The engine's "blocking" flag (one-sided walls and impassable lines).
    pub blocking: bool,
}

/// A sector: a floor and ceiling height and the lines around it.
#[derive(Clone, Debug, PartialEq)]
pub struct Sector {
    /// Floor height.
    pub floor: f32,
    /// Ceiling height.
    pub ceiling: f32,
    /// Its boundary lines (two-sided lines appear in both sectors).
    pub lines: Vec<Line>,
}

/// The level's geometry, sent once per episode.
pub type Sectors = Vec<Sector>;

/// Everything one step of the game returns. Buffers that the consumer did not
/// ask for are `None` (every one costs engine time).
#[derive(Clone, Debug, Default)]
pub struct Observation {
    /// Frame width in pixels.
    pub width: usize,
    /// Frame height in pixels.
    pub height: usize,
    /// RGB24, row-major, `width * height * 3` bytes. At a terminal step the
    /// engine renders nothing: the last frame is kept.
    pub rgb: Vec<u8>,
    /// Depth buffer, one byte per pixel (see `docs/vizdoom-facts.md` for the
    /// surface-dependent conversion to map units).
    pub depth: Option<Vec<u8>>,
    /// Labels buffer, one byte per pixel (0 = background).
    pub labels_buffer: Option<Vec<u8>>,
    /// The visible objects behind the labels buffer.
    pub labels: Vec<Label>,
    /// All objects on the level (when object info is enabled).
    pub objects: Vec<WorldObject>,
    /// Game variables.
    pub vars: GameVars,
    /// Player pose from the engine.
    pub pose: Pose,
    /// Episode time in tics.
    pub tic: u32,
    /// Level geometry: `Some` on the first observation of an episode (when
    /// sectors are enabled), `None` on later steps.
    pub sectors: Option<Arc<Sectors>>,
    /// True when this observation ends the episode (death or time-out).
    pub terminal: bool,
}
