//! Walls from the level's sectors: which lines a player cannot cross.

use std::collections::HashMap;

use slamdoom_core::{Line, Sectors};

use crate::map::{Extent, Segment};

/// The highest floor step a Doom player climbs, map units
/// ([`slamdoom_core::doom::STEP_HEIGHT`]).
pub const MAX_STEP: f32 = slamdoom_core::doom::STEP_HEIGHT as f32;

/// The player's height: an opening lower than this blocks, map units
/// ([`slamdoom_core::doom::PLAYER_HEIGHT`]).
pub const PLAYER_HEIGHT: f32 = slamdoom_core::doom::PLAYER_HEIGHT as f32;

/// Canonical key of a line: its end points as bit patterns, in a fixed
/// order, so both sides of a two-sided line (listed once per sector, in
/// either direction) meet under one key. `-0.0` is folded onto `0.0`.
fn line_key(l: &Line) -> [u32; 4] {
    let b = |v: f32| (v + 0.0).to_bits();
    let (p, q) = ((b(l.x1), b(l.y1)), (b(l.x2), b(l.y2)));
    let ((a, c), (d, e)) = if p <= q { (p, q) } else { (q, p) };
    [a, c, d, e]
}

/// Does a two-sided line between sectors with these (floor, ceiling)
/// heights block the player? It does when the floor step exceeds
/// [`MAX_STEP`] (either way: what cannot be climbed is a wall on a map) or
/// the opening, lowest ceiling minus highest floor, is under
/// [`PLAYER_HEIGHT`] (closed doors included).
pub fn step_blocks(a: (f32, f32), b: (f32, f32)) -> bool {
    let step = (a.0 - b.0).abs();
    let opening = a.1.min(b.1) - a.0.max(b.0);
    step > MAX_STEP || opening < PLAYER_HEIGHT
}

/// The walls of a level, each once, in the order of their first listing.
///
/// A line is a wall when the engine flags it as blocking, or when it is
/// two-sided (listed in two sectors with identical end points, in either
/// order) and [`step_blocks`] says the height change between its two
/// sectors stops the player. A non-blocking line listed once is not a wall:
/// in deathmatch the only such line, (0,160)-(0,256), has sector 11 on both
/// sides (a passable decoration line), and the engine lists a line once per
/// sector that owns it.
pub fn walls_from_sectors(sectors: &Sectors) -> Vec<Segment> {
    // For each distinct line: first listing, sectors that list it, blocking.
    struct Entry {
        line: Line,
        sectors: Vec<usize>,
        blocking: bool,
    }
    let mut order: Vec<[u32; 4]> = Vec::new();
    let mut lines: HashMap<[u32; 4], Entry> = HashMap::new();
    for (si, sector) in sectors.iter().enumerate() {
        for l in &sector.lines {
            let key = line_key(l);
            let e = lines.entry(key).or_insert_with(|| {
                order.push(key);
                Entry { line: *l, sectors: Vec::new(), blocking: false }
            });
            e.blocking |= l.blocking;
            if !e.sectors.contains(&si) {
                e.sectors.push(si);
            }
        }
    }
    let heights = |i: usize| (sectors[i].floor, sectors[i].ceiling);
    order
        .iter()
        .filter_map(|k| lines.get(k))
        .filter(|e| {
            e.blocking
                || match e.sectors.as_slice() {
                    [a, rest @ ..] => rest.iter().any(|&b| step_blocks(heights(*a), heights(b))),
                    [] => false,
                }
        })
        .map(|e| Segment::new([e.line.x1 as f64, e.line.y1 as f64], [e.line.x2 as f64, e.line.y2 as f64]))
        .collect()
}

/// The extent of every line of the level (walls or not); `None` when the
/// level has no lines.
pub fn level_extent(sectors: &Sectors) -> Option<Extent> {
    Extent::of_points(
        sectors
            .iter()
            .flat_map(|s| s.lines.iter())
            .flat_map(|l| [[l.x1 as f64, l.y1 as f64], [l.x2 as f64, l.y2 as f64]]),
    )
}

#[cfg(test)]
mod tests {
    use slamdoom_core::Sector;

    use super::*;

    fn line(x1: f32, y1: f32, x2: f32, y2: f32, blocking: bool) -> Line {
        Line { x1, y1, x2, y2, blocking }
    }

    /// Two rooms side by side, sharing the line x = 100 (listed in B reversed).
    fn two_rooms(b_floor: f32, b_ceiling: f32, shared_blocking: bool) -> Sectors {
        let a = Sector {
            floor: 0.0,
            ceiling: 128.0,
            lines: vec![
                line(0.0, 0.0, 100.0, 0.0, true),
                line(100.0, 0.0, 100.0, 100.0, shared_blocking),
                line(100.0, 100.0, 0.0, 100.0, true),
                line(0.0, 100.0, 0.0, 0.0, true),
            ],
        };
        let b = Sector {
            floor: b_floor,
            ceiling: b_ceiling,
            lines: vec![
                line(100.0, 0.0, 200.0, 0.0, true),
                line(200.0, 0.0, 200.0, 100.0, true),
                line(200.0, 100.0, 100.0, 100.0, true),
                line(100.0, 100.0, 100.0, 0.0, shared_blocking),
            ],
        };
        vec![a, b]
    }

    fn has_shared_wall(walls: &[Segment]) -> bool {
        let shared = walls.iter().filter(|s| s.a[0] == 100.0 && s.b[0] == 100.0).count();
        assert!(shared <= 1, "the shared line is listed twice but drawn once");
        shared == 1
    }

    #[test]
    fn two_sided_line_is_a_wall_only_when_the_step_blocks() {
        // (B floor, B ceiling, expected wall): A is floor 0, ceiling 128.
        let cases = [
            (0.0, 128.0, false),  // same heights
            (24.0, 128.0, false), // a 24-unit step is climbable
            (24.5, 128.0, true),  // just over Doom's max step
            (-24.0, 128.0, false),
            (-40.0, 128.0, true), // a drop that cannot be climbed back
            (0.0, 56.0, false),   // opening exactly the player's height
            (0.0, 55.0, true),    // too low to pass
            (0.0, 0.0, true),     // a closed door
            (20.0, 70.0, true),   // climbable step but opening 50 < 56
        ];
        for (floor, ceiling, wall) in cases {
            let walls = walls_from_sectors(&two_rooms(floor, ceiling, false));
            assert_eq!(has_shared_wall(&walls), wall, "B floor {floor} ceiling {ceiling}");
            // The six outer lines are always there, each once.
            assert_eq!(walls.len(), 6 + usize::from(wall));
        }
    }

    #[test]
    fn blocking_flag_wins_and_each_line_appears_once() {
        let walls = walls_from_sectors(&two_rooms(0.0, 128.0, true));
        assert!(has_shared_wall(&walls));
        assert_eq!(walls.len(), 7);
        // Exact segments, in the order of first listing.
        assert_eq!(walls[0], Segment::new([0.0, 0.0], [100.0, 0.0]));
        assert_eq!(walls[1], Segment::new([100.0, 0.0], [100.0, 100.0]));
    }

    #[test]
    fn lone_non_blocking_line_is_not_a_wall_and_extent_covers_all_lines() {
        let mut s = two_rooms(0.0, 128.0, false);
        s[0].lines.push(line(50.0, 20.0, 50.0, -30.0, false));
        let walls = walls_from_sectors(&s);
        assert!(!walls.iter().any(|w| w.a[0] == 50.0));
        let e = level_extent(&s).expect("lines");
        assert_eq!((e.min_x, e.min_y, e.max_x, e.max_y), (0.0, -30.0, 200.0, 100.0));
        assert_eq!(level_extent(&Vec::new()), None);
        assert!(walls_from_sectors(&Vec::new()).is_empty());
    }

    #[test]
    fn step_rule_known_answers() {
        assert!(!step_blocks((0.0, 300.0), (-24.0, 300.0)));
        assert!(step_blocks((0.0, 300.0), (-64.0, 300.0)));
        assert!(step_blocks((0.0, 70.0), (16.0, 70.0))); // opening 54
        assert!(!step_blocks((0.0, 70.0), (-4.0, 300.0))); // opening 70
    }
}
