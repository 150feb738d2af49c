//! Back-projection, fusion and projection against synthetic frames of known
//! geometry: a wall facing the camera between a floor and a ceiling.

use slamdoom_core::Pose;
use slamdoom_fusion::{BackProjectConfig, DepthFrame, Fusion, FusionConfig, Mask, Surface, SurfacePoint, back_project};

const W: usize = 320;
const H: usize = 240;
const EYE: f64 = 41.0;
/// The z-depth of wall byte 40 (`DepthModel::wall`): the synthetic room's wall.
const Z40: f64 = 7.1431 * 40.0 + 8.741;

/// The byte the engine would write for a floor or ceiling at z-depth `z`.
fn flat_byte(z: f64) -> u8 {
    ((z - 14.794) / 7.1431).round().clamp(1.0, 255.0) as u8
}

/// A room seen from a camera whose feet are at height 0: a wall at
/// the z-depth of wall byte `wall_d`, floor at 0, ceiling at `ceiling`.
fn room(wall_d: u8, ceiling: f64) -> Vec<u8> {
    let zw = slamdoom_fusion::DepthModel::for_rows(H).wall(wall_d);
    let cy = 119.5;
    let mut depth = vec![0u8; W * H];
    for v in 0..H {
        let dv = v as f64 - cy;
        // Horizontal planes at height y below/above the eye: z = |y| fy / |v - cy|.
        let plane = if dv > 0.0 { EYE * 192.0 / dv } else { (ceiling - EYE) * 192.0 / -dv };
        let d = if plane < zw { flat_byte(plane) } else { wall_d };
        depth[v * W..(v + 1) * W].iter_mut().for_each(|p| *p = d);
    }
    depth
}

fn project(depth: &[u8], pose: Pose, mask: Mask) -> Vec<SurfacePoint> {
    let frame = DepthFrame { depth, width: W, height: H, pose };
    let cfg = BackProjectConfig { ceilings: true, ..BackProjectConfig::default() };
    back_project(&frame, mask, &cfg).expect("valid frame").0
}

#[test]
fn flat_wall_lands_on_its_plane_and_floor_and_ceiling_at_their_heights() {
    // Facing north (+y) from (100, 50): the wall plane is y = 50 + Z40.
    let pose = Pose { x: 100.0, y: 50.0, z: 0.0, yaw: std::f64::consts::FRAC_PI_2 };
    let depth = room(40, 128.0);
    let pts = project(&depth, pose, Mask::None);
    let walls: Vec<_> = pts.iter().filter(|p| p.surface == Surface::Wall).collect();
    // The wall fills about 83 rows; the surface rule compares rows 4 above
    // and below (`classify_gap`), so the 4 at each end, whose neighbour
    // lies on the floor or the ceiling, are not called walls.
    assert!(walls.len() >= 74 * W, "{} wall points", walls.len());
    for p in &walls {
        let y = p.p[1] as f64;
        // Wall pixels near the floor and ceiling edges may be their plane's
        // (their byte is constant over two rows too): check by height.
        if (10.0..118.0).contains(&(p.p[2] as f64)) {
            assert!((y - (50.0 + Z40)).abs() < 1e-3, "wall point {p:?}");
        }
    }
    // Lateral extent: the 90-degree FOV spans +-z at the wall, x = 100 -+ Z40
    // (left is -x when facing north); non-square pixels: the wall's height
    // span is z * 119.5 / 192 either way of the eye.
    let xs = walls.iter().map(|p| p.p[0]).fold((f32::MAX, f32::MIN), |(a, b), x| (a.min(x), b.max(x)));
    assert!((xs.0 as f64 - (100.0 - Z40 * 159.5 / 160.0)).abs() < 0.1, "{xs:?}");
    assert!((xs.1 as f64 - (100.0 + Z40 * 159.5 / 160.0)).abs() < 0.1, "{xs:?}");
    // Floor pixels (bytes from the flat formula, rounded): height 0 within
    // the quantisation, and at least 90% of the floor rows called floor.
    let floor: Vec<_> = pts.iter().filter(|p| p.v > 150).collect();
    let as_floor = floor.iter().filter(|p| p.surface == Surface::Floor).count();
    assert!(as_floor * 10 >= floor.len() * 9, "{as_floor} of {} floor pixels", floor.len());
    for p in &floor {
        assert!(p.p[2].abs() < 4.0, "floor point {p:?}");
    }
    // Ceiling pixels: height 128 within quantisation and the formula gap.
    for p in pts.iter().filter(|p| p.v < 55) {
        assert!((p.p[2] - 128.0).abs() < 6.0, "ceiling point {p:?}");
    }
}

#[test]
fn masks_weapon_saturation_and_range() {
    let pose = Pose::default();
    let mut depth = room(40, 128.0);
    let mut labels = vec![0u8; W * H];
    // An object (label 7) at rows 100-109, columns 10-19; the weapon (255,
    // depth 0) at the bottom centre; floor/ceiling label 1 elsewhere below.
    for v in 100..110 {
        labels[v * W + 10..v * W + 20].iter_mut().for_each(|l| *l = 7);
    }
    for v in 200..H {
        for u in 140..180 {
            labels[v * W + u] = 255;
            depth[v * W + u] = 0;
        }
        for u in (0..140).chain(180..W) {
            labels[v * W + u] = 1;
        }
    }
    let all = project(&depth, pose, Mask::None);
    let masked = project(&depth, pose, Mask::Labels(&labels));
    let in_box = |p: &&SurfacePoint| (100..110).contains(&p.v) && (10..20).contains(&p.u);
    assert_eq!(all.iter().filter(in_box).count(), 100);
    assert_eq!(masked.iter().filter(in_box).count(), 0);
    // Label 1 (floors) is kept; the weapon's pixels (depth 0) are gone either way.
    assert_eq!(all.len() - masked.len(), 100);
    assert!(!all.iter().any(|p| p.v >= 200 && (140..180).contains(&p.u)));
    let boxes = [[10u16, 100, 10, 10], [300, 230, 50, 50]];
    let boxed = project(&depth, pose, Mask::Boxes(&boxes));
    assert_eq!(boxed.iter().filter(in_box).count(), 0);
    // The second box, clipped to the frame, covers columns 300-319 of rows
    // 230-239; the last 4 rows lie within the surface rule's gap of the
    // border and give no points anyway.
    let in_corner = |p: &&SurfacePoint| p.u >= 300 && p.v >= 230;
    assert_eq!(all.iter().filter(in_corner).count(), 20 * 6);
    assert_eq!(boxed.iter().filter(in_corner).count(), 0);
    assert_eq!(all.len() - boxed.len(), 100 + 20 * 6);
    // A saturated wall (byte 127) gives no points at all.
    let far = room(127, 128.0);
    let pts = project(&far, pose, Mask::None);
    assert!(far.contains(&127) && !pts.iter().any(|p| far[p.v as usize * W + p.u as usize] == 127));
    // Nothing beyond the range.
    assert!(pts.iter().all(|p| (p.p[0] as f64) < 921.0));
}

#[test]
fn fused_room_projects_the_wall_not_the_floor_or_ceiling() {
    // The same room seen from four headings: the wall line y = 50 + Z40 (or its
    // rotations) is a wall, the floor between is not.
    let mut fusion = Fusion::new(FusionConfig::default()).expect("valid");
    let depth = room(40, 128.0);
    for k in 0..4 {
        let yaw = k as f64 * std::f64::consts::FRAC_PI_2;
        for _ in 0..3 {
            let frame = DepthFrame { depth: &depth, width: W, height: H, pose: Pose { x: 0.0, y: 0.0, z: 0.0, yaw } };
            let st = fusion.integrate(&frame, Mask::None).expect("valid");
            assert!(!st.skipped && st.pixels.walls > 0 && st.pixels.floors > 0);
        }
    }
    let g = fusion.project().expect("valid");
    let at = |x: f64, y: f64| g.cell_of(x, y).is_some_and(|(c, r)| g.wall(c, r));
    // The wall Z40 ahead in each direction, within its cell.
    assert!(at(Z40, 0.0) && at(0.0, Z40) && at(-Z40, 100.0) && at(-150.0, -Z40));
    // Floor in between: not a wall.
    for r in [0.0, 60.0, 150.0, 250.0] {
        assert!(!at(r, 10.0) && !at(-r, -10.0), "false wall at {r}");
    }
    // The walls are thin: at most 3 cells wide across the line x = Z40.
    let across = (-10..=10).filter(|&i| at(Z40 + 4.0 * i as f64, 40.0)).count();
    assert!((1..=3).contains(&across), "{across} cells across");
    let segs = g.to_segments();
    assert!(segs.iter().any(|s| s.length() > 200.0), "a long merged segment");
}
