//! The semantic map itself: what a [`crate::MapSource`] produces each step.

use slamdoom_core::{ObjectClass, Pose};

/// A wall segment in the world frame (Doom map units).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    /// First end point (x, y).
    pub a: [f64; 2],
    /// Second end point (x, y).
    pub b: [f64; 2],
}

impl Segment {
    /// A segment between two points.
    pub fn new(a: [f64; 2], b: [f64; 2]) -> Self {
        Self { a, b }
    }

    /// Euclidean distance from point `p` to the closest point of the segment.
    pub fn distance_to(&self, p: [f64; 2]) -> f64 {
        let (dx, dy) = (self.b[0] - self.a[0], self.b[1] - self.a[1]);
        let len2 = dx * dx + dy * dy;
        let t =
            if len2 > 0.0 { (((p[0] - self.a[0]) * dx + (p[1] - self.a[1]) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
        (p[0] - (self.a[0] + t * dx)).hypot(p[1] - (self.a[1] + t * dy))
    }

    /// Length of the segment.
    pub fn length(&self) -> f64 {
        (self.b[0] - self.a[0]).hypot(self.b[1] - self.a[1])
    }
}

/// An object drawn on the map: its class and world position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapObject {
    /// The paper's class.
    pub class: ObjectClass,
    /// East coordinate.
    pub x: f64,
    /// North coordinate.
    pub y: f64,
}

/// An axis-aligned rectangle of the world: the extent of a level's lines.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Extent {
    /// Smallest x.
    pub min_x: f64,
    /// Smallest y.
    pub min_y: f64,
    /// Largest x.
    pub max_x: f64,
    /// Largest y.
    pub max_y: f64,
}

impl Extent {
    /// The smallest rectangle holding every point; `None` for no points.
    pub fn of_points(points: impl IntoIterator<Item = [f64; 2]>) -> Option<Self> {
        let mut it = points.into_iter();
        let first = it.next()?;
        let mut e = Self { min_x: first[0], min_y: first[1], max_x: first[0], max_y: first[1] };
        for p in it {
            e.min_x = e.min_x.min(p[0]);
            e.min_y = e.min_y.min(p[1]);
            e.max_x = e.max_x.max(p[0]);
            e.max_y = e.max_y.max(p[1]);
        }
        Some(e)
    }

    /// Width (along x).
    pub fn width(&self) -> f64 {
        self.max_x - self.min_x
    }

    /// Height (along y).
    pub fn height(&self) -> f64 {
        self.max_y - self.min_y
    }

    /// Centre point.
    pub fn centre(&self) -> [f64; 2] {
        [(self.min_x + self.max_x) / 2.0, (self.min_y + self.max_y) / 2.0]
    }
}

impl Default for Extent {
    /// A 1x1 square at the origin (a map before its first episode).
    fn default() -> Self {
        Self { min_x: 0.0, min_y: 0.0, max_x: 1.0, max_y: 1.0 }
    }
}

/// A top-down semantic map in the world frame: walls, the agent's pose and
/// the objects it sees, plus the fixed extent of the level (which renderers
/// use to place the map in a fixed window for the whole episode).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SemanticMap {
    /// The level's extent (from its lines; fixed for an episode).
    pub extent: Extent,
    /// Wall segments.
    pub walls: Vec<Segment>,
    /// The agent's pose (position and heading).
    pub agent: Pose,
    /// Objects to draw (for the oracle: those visible in the current frame).
    pub objects: Vec<MapObject>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_to_segment_known_answers() {
        let s = Segment::new([0.0, 0.0], [10.0, 0.0]);
        assert_eq!(s.distance_to([5.0, 3.0]), 3.0); // above the middle
        assert_eq!(s.distance_to([-3.0, 4.0]), 5.0); // past the first end
        assert_eq!(s.distance_to([13.0, -4.0]), 5.0); // past the second end
        let dot = Segment::new([1.0, 1.0], [1.0, 1.0]);
        assert_eq!(dot.distance_to([4.0, 5.0]), 5.0);
        assert_eq!(s.length(), 10.0);
    }

    #[test]
    fn extent_of_points() {
        assert_eq!(Extent::of_points([]), None);
        let e = Extent::of_points([[1.0, 5.0], [-2.0, 3.0], [4.0, -1.0]]).expect("points");
        assert_eq!((e.min_x, e.min_y, e.max_x, e.max_y), (-2.0, -1.0, 4.0, 5.0));
        assert_eq!((e.width(), e.height(), e.centre()), (6.0, 6.0, [1.0, 2.0]));
    }
}
