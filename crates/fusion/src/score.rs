//! Scores of a projected wall grid against oracle wall segments (pure: no
//! engine). `slamdoom_eval::fusion` drives a game, fuses it and scores the
//! result with [`score`]; `slamdoom_perception` scores its reconstructed
//! map with it.
//!
//! Definitions (the numbers in [`WallScores`] mean exactly this):
//! - Grid: the projection's own grid (cells = voxel columns, 4 units by
//!   default). Oracle walls are `slamdoom_semmap::walls_from_sectors`,
//!   rasterised by sampling each segment every quarter cell.
//! - Explored area: cells where the map holds any occupied voxel (floor or
//!   wall points, out to the 920-unit range where wall depth saturates),
//!   dilated by one cell, so that a wall line bordering seen floor counts
//!   as explored. Every score is restricted to it.
//! - Precision: reconstructed wall cells within `tolerance_cells`
//!   (Chebyshev) of an oracle wall cell, over all reconstructed cells;
//!   recall: explored oracle cells within the tolerance of a reconstructed
//!   cell, over explored oracle cells; `wall_iou` = P R / (P + R - P R),
//!   the IoU these two imply. `wall_iou_strict` is the plain cell IoU with
//!   no tolerance.
//! - Chamfer: the mean of (a) the mean distance from each reconstructed
//!   wall cell's centre to the nearest oracle segment and (b) the mean
//!   distance from oracle wall points (sampled every map unit, in explored
//!   cells) to the nearest reconstructed cell centre.

use serde::{Deserialize, Serialize};
use slamdoom_semmap::Segment;

use crate::project::WallGrid;

/// Wall scores of a grid against oracle segments.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WallScores {
    /// IoU implied by precision and recall at the tolerance.
    pub wall_iou: f64,
    /// Precision at the tolerance.
    pub wall_precision: f64,
    /// Recall at the tolerance.
    pub wall_recall: f64,
    /// Cell IoU without tolerance.
    pub wall_iou_strict: f64,
    /// Symmetric mean nearest distance, map units.
    pub chamfer: f64,
    /// Reconstructed to oracle part of the chamfer distance.
    pub chamfer_rec_to_oracle: f64,
    /// Oracle to reconstructed part of the chamfer distance.
    pub chamfer_oracle_to_rec: f64,
    /// Reconstructed wall cells.
    pub reconstructed_cells: usize,
    /// Oracle wall cells in the explored area.
    pub oracle_cells: usize,
    /// Explored cells.
    pub explored_cells: usize,
}

/// Oracle segments rasterised on the grid (cells any segment passes
/// through, sampled every quarter cell).
pub fn rasterise(grid: &WallGrid, segments: &[Segment]) -> Vec<bool> {
    let mut out = vec![false; grid.width * grid.height];
    for s in segments {
        let n = (s.length() / (grid.cell / 4.0)).ceil().max(1.0) as usize;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            let (x, y) = (s.a[0] + t * (s.b[0] - s.a[0]), s.a[1] + t * (s.b[1] - s.a[1]));
            if let Some((c, r)) = grid.cell_of(x, y) {
                out[r * grid.width + c] = true;
            }
        }
    }
    out
}

/// Chebyshev dilation by `r` cells of a `w` x `h` row-major mask.
pub fn dilate(m: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    if r == 0 {
        return m.to_vec();
    }
    let mut tmp = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            tmp[y * w + x] = (x.saturating_sub(r)..(x + r + 1).min(w)).any(|xx| m[y * w + xx]);
        }
    }
    let mut out = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            out[y * w + x] = (y.saturating_sub(r)..(y + r + 1).min(h)).any(|yy| tmp[yy * w + x]);
        }
    }
    out
}

/// Scores a wall grid against oracle segments (see the module docs).
pub fn score(grid: &WallGrid, oracle: &[Segment], tolerance_cells: usize) -> WallScores {
    let (w, h) = (grid.width, grid.height);
    let explored = dilate(&grid.observed, w, h, 1);
    let orc = rasterise(grid, oracle);
    let rec: Vec<bool> = grid.walls.iter().zip(&explored).map(|(&a, &e)| a && e).collect();
    let orc_e: Vec<bool> = orc.iter().zip(&explored).map(|(&a, &e)| a && e).collect();
    let count = |m: &[bool]| m.iter().filter(|&&b| b).count();
    let (n_rec, n_orc) = (count(&rec), count(&orc_e));
    let orc_d = dilate(&orc, w, h, tolerance_cells);
    let rec_d = dilate(&rec, w, h, tolerance_cells);
    let tp_rec = rec.iter().zip(&orc_d).filter(|&(&a, &b)| a && b).count();
    let tp_orc = orc_e.iter().zip(&rec_d).filter(|&(&a, &b)| a && b).count();
    let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    let (p, r) = (ratio(tp_rec, n_rec), ratio(tp_orc, n_orc));
    let iou = if p + r - p * r > 0.0 { p * r / (p + r - p * r) } else { 0.0 };
    let inter = rec.iter().zip(&orc_e).filter(|&(&a, &b)| a && b).count();
    let union = rec.iter().zip(&orc_e).filter(|&(&a, &b)| a || b).count();
    // Chamfer, reconstructed -> oracle: exact distance to the segments.
    let mut rec_cells = Vec::with_capacity(n_rec);
    for row in 0..h {
        for col in 0..w {
            if rec[row * w + col] {
                rec_cells.push((col, row));
            }
        }
    }
    let a: f64 = rec_cells
        .iter()
        .map(|&(c, r)| oracle.iter().map(|s| s.distance_to(grid.centre(c, r))).fold(f64::INFINITY, f64::min))
        .sum::<f64>()
        / rec_cells.len().max(1) as f64;
    // Oracle -> reconstructed: samples every unit in explored cells, nearest
    // reconstructed centre by a ring search on the grid (capped at 256 units).
    let cap = 256.0;
    let (mut sum, mut n) = (0.0, 0usize);
    for s in oracle {
        let k = s.length().ceil().max(1.0) as usize;
        for i in 0..=k {
            let t = i as f64 / k as f64;
            let p = [s.a[0] + t * (s.b[0] - s.a[0]), s.a[1] + t * (s.b[1] - s.a[1])];
            let Some((c, r)) = grid.cell_of(p[0], p[1]) else { continue };
            if !explored[r * w + c] {
                continue;
            }
            sum += nearest(grid, &rec, p, (c, r), cap);
            n += 1;
        }
    }
    let b = if n == 0 { 0.0 } else { sum / n as f64 };
    WallScores {
        wall_iou: iou,
        wall_precision: p,
        wall_recall: r,
        wall_iou_strict: ratio(inter, union),
        chamfer: (a + b) / 2.0,
        chamfer_rec_to_oracle: a,
        chamfer_oracle_to_rec: b,
        reconstructed_cells: n_rec,
        oracle_cells: n_orc,
        explored_cells: count(&explored),
    }
}

/// Distance from `p` (in cell `at`) to the nearest set cell's centre of
/// `m`, searching rings outward; `cap` when none is that close.
fn nearest(grid: &WallGrid, m: &[bool], p: [f64; 2], at: (usize, usize), cap: f64) -> f64 {
    let (w, h) = (grid.width as i64, grid.height as i64);
    let (c0, r0) = (at.0 as i64, at.1 as i64);
    let mut best = cap;
    let max_ring = (cap / grid.cell).ceil() as i64 + 1;
    for ring in 0..=max_ring {
        // Every cell of this ring is at least (ring - 1) cells from p.
        if (ring - 1) as f64 * grid.cell >= best {
            break;
        }
        for dr in -ring..=ring {
            for dc in -ring..=ring {
                if dr.abs() != ring && dc.abs() != ring {
                    continue;
                }
                let (c, r) = (c0 + dc, r0 + dr);
                if c < 0 || r < 0 || c >= w || r >= h || !m[(r * w + c) as usize] {
                    continue;
                }
                let q = grid.centre(c as usize, r as usize);
                best = best.min((q[0] - p[0]).hypot(q[1] - p[1]));
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_with(walls: &[(usize, usize)], observed_all: bool) -> WallGrid {
        let mut g = WallGrid::empty([0.0, 0.0], 4.0, 10, 10);
        for &(c, r) in walls {
            g.walls[r * 10 + c] = true;
        }
        g.observed.iter_mut().for_each(|o| *o = observed_all);
        g
    }

    #[test]
    fn perfect_and_shifted_walls_score_as_defined() {
        // Oracle: the vertical line x = 18 (column 4), y from 2 to 38.
        let oracle = [Segment::new([18.0, 2.0], [18.0, 38.0])];
        let exact: Vec<(usize, usize)> = (0..10).map(|r| (4, r)).collect();
        let s = score(&grid_with(&exact, true), &oracle, 1);
        assert_eq!((s.wall_precision, s.wall_recall, s.wall_iou, s.wall_iou_strict), (1.0, 1.0, 1.0, 1.0));
        assert_eq!(s.oracle_cells, 10);
        // Centres at x = 18: the reconstructed side is exact; the oracle side
        // measures from its samples to the nearest centre (at most 2 along y).
        assert!(s.chamfer_rec_to_oracle < 1e-9 && s.chamfer_oracle_to_rec <= 1.0, "{s:?}");
        // One column off: within the tolerance, but no strict overlap.
        let shifted: Vec<(usize, usize)> = (0..10).map(|r| (5, r)).collect();
        let s = score(&grid_with(&shifted, true), &oracle, 1);
        assert_eq!((s.wall_iou, s.wall_iou_strict), (1.0, 0.0));
        assert!((s.chamfer - 4.0).abs() < 0.5, "{}", s.chamfer);
        // Half the wall missing, plus two false cells far away.
        let mut half: Vec<(usize, usize)> = (0..5).map(|r| (4, r)).collect();
        half.extend([(9, 9), (0, 9)]);
        let s = score(&grid_with(&half, true), &oracle, 1);
        assert!((s.wall_precision - 5.0 / 7.0).abs() < 1e-9, "{s:?}");
        // Oracle cells 0-5 are within one cell of a reconstructed one.
        assert!((s.wall_recall - 0.6).abs() < 1e-9, "{s:?}");
        let (p, r) = (s.wall_precision, s.wall_recall);
        assert!((s.wall_iou - p * r / (p + r - p * r)).abs() < 1e-12);
        // Nothing observed: nothing to score.
        let s = score(&grid_with(&exact, false), &oracle, 1);
        assert_eq!((s.oracle_cells, s.reconstructed_cells, s.explored_cells), (0, 0, 0));
    }
}
