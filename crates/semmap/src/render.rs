//! Drawing a [`SemanticMap`]: a grey 84x84 image for the agent and an RGB
//! image in the paper's colours for people, from one rasteriser.

use std::path::Path;

use serde::{Deserialize, Serialize};
use slamdoom_core::ObjectClass;

use crate::map::{Extent, SemanticMap};
use crate::raster::{self, Gray, Rgb, Surface};
use crate::{Error, Result};

/// What a map pixel shows. Later layers are drawn over earlier ones, in the
/// order walls, objects (other weapons/ammo, high-grade ammo, high-grade
/// weapons, health, monsters), agent; grey levels rise in the same order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Layer {
    /// Nothing.
    Background,
    /// A wall.
    Wall,
    /// An object of a class.
    Object(ObjectClass),
    /// The agent's arrow.
    Agent,
}

impl Layer {
    /// Every layer, in drawing order.
    pub const ALL: [Layer; 8] = [
        Layer::Background,
        Layer::Wall,
        Layer::Object(ObjectClass::OtherWeaponAmmo),
        Layer::Object(ObjectClass::HighGradeAmmo),
        Layer::Object(ObjectClass::HighGradeWeapon),
        Layer::Object(ObjectClass::HealthPack),
        Layer::Object(ObjectClass::Monster),
        Layer::Agent,
    ];

    /// Grey level in the agent's map: background 0, walls 100, other
    /// weapons/ammo 130, high-grade ammo 155, high-grade weapons 180, health
    /// 205, monsters 230, agent 255 (25 levels apart, so they survive
    /// normalisation and stay distinct).
    pub const fn grey(self) -> u8 {
        match self {
            Layer::Background => 0,
            Layer::Wall => 100,
            Layer::Object(ObjectClass::OtherWeaponAmmo) => 130,
            Layer::Object(ObjectClass::HighGradeAmmo) => 155,
            Layer::Object(ObjectClass::HighGradeWeapon) => 180,
            Layer::Object(ObjectClass::HealthPack) => 205,
            Layer::Object(ObjectClass::Monster) => 230,
            Layer::Agent => 255,
        }
    }

    /// Colour in the people's map (the paper's): black background, walls
    /// white, agent green, monsters red, health purple, high-grade weapons
    /// violet, high-grade ammo blue, other weapons/ammo yellow.
    pub const fn colour(self) -> [u8; 3] {
        match self {
            Layer::Background => [0, 0, 0],
            Layer::Wall => [255, 255, 255],
            Layer::Object(ObjectClass::OtherWeaponAmmo) => [241, 196, 15],
            Layer::Object(ObjectClass::HighGradeAmmo) => [52, 120, 255],
            Layer::Object(ObjectClass::HighGradeWeapon) => [238, 130, 238],
            Layer::Object(ObjectClass::HealthPack) => [142, 40, 190],
            Layer::Object(ObjectClass::Monster) => [231, 40, 30],
            Layer::Agent => [46, 220, 90],
        }
    }

    /// The layer whose grey level is `v`, if any.
    pub fn from_grey(v: u8) -> Option<Layer> {
        Layer::ALL.into_iter().find(|l| l.grey() == v)
    }
}

fn default_size() -> usize {
    84
}
fn default_radius() -> f64 {
    512.0
}
fn default_margin() -> f64 {
    32.0
}
fn default_arrow() -> f64 {
    9.0
}
fn default_blob() -> usize {
    3
}

/// How a map is drawn.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderConfig {
    /// Side of the square image, pixels (default 84, the paper's).
    pub size: usize,
    /// Egocentric view: centred on the agent and rotated so that it faces
    /// up, showing `ego_radius` map units each way. Default false: the whole
    /// level, north up, in a window fixed for the episode.
    pub egocentric: bool,
    /// Half the side of the egocentric window, map units (default 512).
    pub ego_radius: f64,
    /// Border around the level's extent in the fixed view, map units
    /// (default 32, two player radii).
    pub margin: f64,
    /// Length of the agent's arrow, pixels (default 9: its heading reads at
    /// 84x84).
    pub arrow_px: f64,
    /// Side of an object's square blob, pixels (default 3).
    pub blob_px: usize,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            size: default_size(),
            egocentric: false,
            ego_radius: default_radius(),
            margin: default_margin(),
            arrow_px: default_arrow(),
            blob_px: default_blob(),
        }
    }
}

impl RenderConfig {
    /// The agent's input: 84x84, fixed view (the default).
    pub fn agent() -> Self {
        Self::default()
    }

    /// For people: 256x256 with a larger arrow and blobs.
    pub fn people() -> Self {
        Self { size: 256, arrow_px: 22.0, blob_px: 7, ..Self::default() }
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        if !(8..=4096).contains(&self.size) {
            return Err(Error::Config(format!("map size must be 8..=4096 pixels, got {}", self.size)));
        }
        if !(self.ego_radius.is_finite() && self.ego_radius > 0.0) {
            return Err(Error::Config(format!("ego_radius must be positive, got {}", self.ego_radius)));
        }
        if !(self.margin.is_finite() && self.margin >= 0.0) {
            return Err(Error::Config(format!("margin must be >= 0, got {}", self.margin)));
        }
        if !(self.arrow_px.is_finite() && self.arrow_px >= 2.0) {
            return Err(Error::Config(format!("arrow_px must be >= 2, got {}", self.arrow_px)));
        }
        if self.blob_px == 0 || self.blob_px > self.size {
            return Err(Error::Config(format!("blob_px must be 1..=size, got {}", self.blob_px)));
        }
        Ok(())
    }
}

/// The affine map from world (x, y) to continuous pixel coordinates
/// (column, row): `col = a x + b y + c`, `row = d x + e y + f`. A point
/// lands in the pixel of its floor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transform {
    /// d col / d x.
    pub a: f64,
    /// d col / d y.
    pub b: f64,
    /// Column of the world origin.
    pub c: f64,
    /// d row / d x.
    pub d: f64,
    /// d row / d y.
    pub e: f64,
    /// Row of the world origin.
    pub f: f64,
}

impl Transform {
    /// The fixed, north-up view of `extent` on an `n x n` image: the longer
    /// side plus `margin` on each end fills the image, the shorter side is
    /// centred (aspect kept).
    pub fn fixed(extent: &Extent, margin: f64, n: usize) -> Self {
        let side = (extent.width().max(extent.height()) + 2.0 * margin).max(1e-6);
        let s = n as f64 / side;
        let [cx, cy] = extent.centre();
        let (x0, y_top) = (cx - side / 2.0, cy + side / 2.0);
        Self { a: s, b: 0.0, c: -s * x0, d: 0.0, e: -s, f: s * y_top }
    }

    /// The egocentric view: the agent at (x, y) with heading `yaw` in the
    /// middle pixel of an `n x n` image, (n/2, n/2), facing up, about
    /// `radius` map units to each edge.
    pub fn egocentric(x: f64, y: f64, yaw: f64, radius: f64, n: usize) -> Self {
        let s = n as f64 / (2.0 * radius);
        let (cos, sin) = (yaw.cos(), yaw.sin());
        // The centre of the middle pixel (of the one right of and below the
        // middle for even sizes): rounding never moves the agent off it.
        let h = (n / 2) as f64 + 0.5;
        // col = h - s * left, row = h - s * forward, with forward/left the
        // agent-frame coordinates of (x, y) - agent.
        let (a, b, d, e) = (s * sin, -s * cos, -s * cos, -s * sin);
        Self { a, b, c: h - a * x - b * y, d, e, f: h - d * x - e * y }
    }

    /// Continuous pixel coordinates of a world point.
    #[inline]
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        (self.a * x + self.b * y + self.c, self.d * x + self.e * y + self.f)
    }

    /// A world direction in pixel coordinates (no translation).
    #[inline]
    pub fn direction(&self, dx: f64, dy: f64) -> (f64, f64) {
        (self.a * dx + self.b * dy, self.d * dx + self.e * dy)
    }
}

/// An RGB24 image (row-major, 3 bytes per pixel).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// `width * height * 3` bytes.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// The colour of pixel (col, row).
    pub fn pixel(&self, col: usize, row: usize) -> [u8; 3] {
        let i = (row * self.width + col) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Writes the image as a PNG file.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        let err = |source| Error::Image { path: path.to_path_buf(), source };
        let (w, h) = (u32::try_from(self.width), u32::try_from(self.height));
        let (Ok(w), Ok(h)) = (w, h) else {
            return Err(Error::Config(format!("image {}x{} too large for PNG", self.width, self.height)));
        };
        image::save_buffer_with_format(path, &self.data, w, h, image::ExtendedColorType::Rgb8, image::ImageFormat::Png)
            .map_err(err)
    }
}

/// Draws semantic maps. Holds the world-to-pixel transform of the fixed
/// view, computed once per level extent (so once per episode); the
/// egocentric view's transform follows the agent and is computed per map.
#[derive(Clone, Debug)]
pub struct Renderer {
    cfg: RenderConfig,
    fixed: Option<(Extent, Transform)>,
}

/// Draw order of the object classes (most important last, on top).
const CLASS_ORDER: [ObjectClass; 5] = [
    ObjectClass::OtherWeaponAmmo,
    ObjectClass::HighGradeAmmo,
    ObjectClass::HighGradeWeapon,
    ObjectClass::HealthPack,
    ObjectClass::Monster,
];

impl Renderer {
    /// A renderer for a checked configuration.
    pub fn new(cfg: RenderConfig) -> Result<Self> {
        cfg.validate()?;
        Ok(Self { cfg, fixed: None })
    }

    /// The configuration.
    pub fn config(&self) -> &RenderConfig {
        &self.cfg
    }

    /// Side of the images, pixels.
    pub fn size(&self) -> usize {
        self.cfg.size
    }

    /// The world-to-pixel transform for this map.
    pub fn transform(&mut self, map: &SemanticMap) -> Transform {
        let n = self.cfg.size;
        if self.cfg.egocentric {
            let p = &map.agent;
            return Transform::egocentric(p.x, p.y, p.yaw, self.cfg.ego_radius, n);
        }
        match self.fixed {
            Some((e, t)) if e == map.extent => t,
            _ => {
                let t = Transform::fixed(&map.extent, self.cfg.margin, n);
                self.fixed = Some((map.extent, t));
                t
            }
        }
    }

    /// The pixel (col, row) where world point (x, y) lands, if on the image.
    pub fn pixel_of(&mut self, map: &SemanticMap, x: f64, y: f64) -> Option<(usize, usize)> {
        let t = self.transform(map);
        raster::pixel(t.apply(x, y), self.cfg.size)
    }

    /// Draws the agent's grey map into `out` (`size * size` bytes; grey
    /// levels of [`Layer::grey`]).
    ///
    /// # Panics
    /// When `out` has the wrong length.
    pub fn render_gray_into(&mut self, map: &SemanticMap, out: &mut [u8]) {
        let n = self.cfg.size;
        assert_eq!(out.len(), n * n, "grey map buffer must be {n}x{n}");
        out.fill(Layer::Background.grey());
        let t = self.transform(map);
        self.draw(map, &t, &mut Gray(out, n));
    }

    /// The agent's grey map, `size * size` bytes.
    pub fn render_gray(&mut self, map: &SemanticMap) -> Vec<u8> {
        let mut out = vec![0; self.cfg.size * self.cfg.size];
        self.render_gray_into(map, &mut out);
        out
    }

    /// Draws the people's colour map into `out` (`size * size * 3` bytes,
    /// RGB24; colours of [`Layer::colour`]).
    ///
    /// # Panics
    /// When `out` has the wrong length.
    pub fn render_rgb_into(&mut self, map: &SemanticMap, out: &mut [u8]) {
        let n = self.cfg.size;
        assert_eq!(out.len(), n * n * 3, "colour map buffer must be {n}x{n}x3");
        out.fill(0);
        let t = self.transform(map);
        self.draw(map, &t, &mut Rgb(out, n));
    }

    /// The people's colour map.
    pub fn render_rgb(&mut self, map: &SemanticMap) -> RgbImage {
        let n = self.cfg.size;
        let mut data = vec![0; n * n * 3];
        self.render_rgb_into(map, &mut data);
        RgbImage { width: n, height: n, data }
    }

    fn draw(&self, map: &SemanticMap, t: &Transform, s: &mut impl Surface) {
        for w in &map.walls {
            raster::line(s, t.apply(w.a[0], w.a[1]), t.apply(w.b[0], w.b[1]), Layer::Wall);
        }
        for class in CLASS_ORDER {
            for o in map.objects.iter().filter(|o| o.class == class) {
                raster::blob(s, t.apply(o.x, o.y), self.cfg.blob_px, Layer::Object(class));
            }
        }
        self.arrow(map, t, s);
    }

    /// The agent as an arrow through its position along its heading: a
    /// shaft behind and a filled triangular head in front.
    fn arrow(&self, map: &SemanticMap, t: &Transform, s: &mut impl Surface) {
        // Anchored at the centre of the agent's pixel, so that the arrow is
        // symmetric about its axis on the pixel grid.
        let p = t.apply(map.agent.x, map.agent.y);
        let p = (p.0.floor() + 0.5, p.1.floor() + 0.5);
        let (hx, hy) = map.agent.heading();
        let (dx, dy) = t.direction(hx, hy);
        let norm = dx.hypot(dy);
        if !(norm > 0.0 && norm.is_finite()) {
            raster::dot(s, p, Layer::Agent);
            return;
        }
        let h = (dx / norm, dy / norm);
        let q = (-h.1, h.0);
        let len = self.cfg.arrow_px;
        let at = |f: f64, side: f64| (p.0 + f * len * h.0 + side * len * q.0, p.1 + f * len * h.1 + side * len * q.1);
        let (tail, base, tip) = (at(-0.45, 0.0), at(0.1, 0.0), at(0.55, 0.0));
        let (wing_l, wing_r) = (at(0.1, 0.3), at(0.1, -0.3));
        raster::line(s, tail, base, Layer::Agent);
        raster::triangle(s, [tip, wing_l, wing_r], Layer::Agent);
        // The outline keeps a thin head whole at small sizes.
        raster::line(s, tip, wing_l, Layer::Agent);
        raster::line(s, tip, wing_r, Layer::Agent);
        raster::line(s, base, tip, Layer::Agent);
        raster::dot(s, p, Layer::Agent);
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    use slamdoom_core::Pose;

    use super::*;
    use crate::map::{MapObject, Segment};

    /// A square room of side 80 at the origin: with margin 2 the window is
    /// 84 units on an 84-pixel image, one unit per pixel, x in [-2, 82),
    /// y in (-2, 82].
    fn square_room() -> SemanticMap {
        let c = [[0.0, 0.0], [80.0, 0.0], [80.0, 80.0], [0.0, 80.0]];
        SemanticMap {
            extent: Extent { min_x: 0.0, min_y: 0.0, max_x: 80.0, max_y: 80.0 },
            walls: (0..4).map(|i| Segment::new(c[i], c[(i + 1) % 4])).collect(),
            agent: Pose { x: 40.0, y: 40.0, z: 0.0, yaw: 0.0 },
            objects: Vec::new(),
        }
    }

    fn cfg(margin: f64) -> RenderConfig {
        RenderConfig { margin, ..RenderConfig::agent() }
    }

    fn pixels_of(img: &[u8], n: usize, level: u8) -> BTreeSet<(usize, usize)> {
        (0..n * n).filter(|&i| img[i] == level).map(|i| (i % n, i / n)).collect()
    }

    /// The agent's pixels' mean offset from the centre of its pixel, as a
    /// world angle (the head holds more pixels than the shaft).
    fn arrow_angle(img: &[u8], n: usize, p: (f64, f64)) -> f64 {
        let centre = (p.0.floor() + 0.5, p.1.floor() + 0.5);
        let (mut sx, mut sy) = (0.0, 0.0);
        for (x, y) in pixels_of(img, n, Layer::Agent.grey()) {
            sx += x as f64 + 0.5 - centre.0;
            sy += y as f64 + 0.5 - centre.1;
        }
        (-sy).atan2(sx) // rows grow southward
    }

    fn angle_diff(a: f64, b: f64) -> f64 {
        slamdoom_core::pose::wrap_angle(a - b).abs()
    }

    #[test]
    fn square_room_walls_are_exactly_the_border() {
        let mut map = square_room();
        map.agent.x = -1000.0; // off the image: walls only
        let mut r = Renderer::new(cfg(2.0)).expect("valid");
        let img = r.render_gray(&map);
        // x -> col x + 2, y -> row 82 - y: corners at cols/rows 2 and 82.
        let mut want = BTreeSet::new();
        for i in 2..=82 {
            want.extend([(i, 2), (i, 82), (2, i), (82, i)]);
        }
        assert_eq!(pixels_of(&img, 84, Layer::Wall.grey()), want);
        assert_eq!(img.iter().filter(|&&v| v != 0).count(), want.len(), "nothing else drawn");
        assert_eq!(r.pixel_of(&map, 0.0, 0.0), Some((2, 82)));
        assert_eq!(r.pixel_of(&map, 80.0, 80.0), Some((82, 2)));
    }

    #[test]
    fn aspect_is_kept_and_the_short_side_centred() {
        // 160 x 80 room, margin 4: side 168 units on 84 px (2 units per px),
        // y window [-44, 124].
        let c = [[0.0, 0.0], [160.0, 0.0], [160.0, 80.0], [0.0, 80.0]];
        let map = SemanticMap {
            extent: Extent { min_x: 0.0, min_y: 0.0, max_x: 160.0, max_y: 80.0 },
            walls: (0..4).map(|i| Segment::new(c[i], c[(i + 1) % 4])).collect(),
            agent: Pose { x: 1e6, ..Pose::default() },
            objects: Vec::new(),
        };
        let img = Renderer::new(cfg(4.0)).expect("valid").render_gray(&map);
        let mut want = BTreeSet::new();
        for x in 2..=82 {
            want.extend([(x, 22), (x, 62)]);
        }
        for y in 22..=62 {
            want.extend([(2, y), (82, y)]);
        }
        assert_eq!(pixels_of(&img, 84, Layer::Wall.grey()), want);
    }

    #[test]
    fn objects_are_3x3_blobs_of_their_grey_and_the_agent_is_brightest() {
        let mut map = square_room();
        map.objects = vec![
            MapObject { class: ObjectClass::HealthPack, x: 10.5, y: 70.5 },
            MapObject { class: ObjectClass::Monster, x: 60.5, y: 20.5 },
        ];
        let img = Renderer::new(cfg(2.0)).expect("valid").render_gray(&map);
        // (10.5, 70.5) -> col 12, row 11.
        let want: BTreeSet<_> = (11..=13).flat_map(|x| (10..=12).map(move |y| (x, y))).collect();
        assert_eq!(pixels_of(&img, 84, Layer::Object(ObjectClass::HealthPack).grey()), want);
        assert_eq!(pixels_of(&img, 84, Layer::Object(ObjectClass::Monster).grey()).len(), 9);
        assert_eq!(img[42 * 84 + 42], Layer::Agent.grey());
        assert_eq!(*img.iter().max().expect("pixels"), 255);
        let levels: BTreeSet<u8> = Layer::ALL.iter().map(|l| l.grey()).collect();
        assert_eq!(levels.len(), 8, "grey levels are distinct");
        assert!(Layer::ALL.windows(2).all(|w| w[0].grey() < w[1].grey()), "grey rises with draw order");
        assert!(img.iter().all(|v| levels.contains(v)));
        assert_eq!(Layer::from_grey(205), Some(Layer::Object(ObjectClass::HealthPack)));
        assert_eq!(Layer::from_grey(1), None);
    }

    #[test]
    fn monsters_are_drawn_over_pickups() {
        let mut map = square_room();
        map.objects = vec![
            MapObject { class: ObjectClass::Monster, x: 20.5, y: 20.5 },
            MapObject { class: ObjectClass::OtherWeaponAmmo, x: 20.5, y: 20.5 },
        ];
        let img = Renderer::new(cfg(2.0)).expect("valid").render_gray(&map);
        // (20.5, 20.5) -> col 22, row 61.
        assert_eq!(img[61 * 84 + 22], Layer::Object(ObjectClass::Monster).grey());
    }

    #[test]
    fn arrow_tip_lies_along_the_heading_for_every_direction() {
        let mut r = Renderer::new(cfg(2.0)).expect("valid");
        for deg in (0..360).step_by(5) {
            let mut map = square_room();
            map.walls.clear();
            map.agent.yaw = (deg as f64).to_radians();
            let img = r.render_gray(&map);
            let t = r.transform(&map);
            let c = t.apply(map.agent.x, map.agent.y);
            let c = (c.0.floor() + 0.5, c.1.floor() + 0.5);
            let (h, v) = (map.agent.yaw.cos(), -map.agent.yaw.sin());
            // Pixels ahead of the centre are arrow, the same distance behind
            // along the heading are the thin shaft or nothing: ahead there
            // is a head as wide as 2 px either side.
            let ahead = |f: f64| raster::pixel((c.0 + f * h, c.1 + f * v), 84).map(|(x, y)| img[y * 84 + x]);
            assert_eq!(ahead(3.5), Some(255), "{deg} deg: tip pixel");
            let (qx, qy) = (-v, h);
            let wing =
                raster::pixel((c.0 + 1.3 * h + 1.6 * qx, c.1 + 1.3 * v + 1.6 * qy), 84).map(|(x, y)| img[y * 84 + x]);
            assert_eq!(wing, Some(255), "{deg} deg: head is wide");
            let back =
                raster::pixel((c.0 - 1.3 * h + 1.6 * qx, c.1 - 1.3 * v + 1.6 * qy), 84).map(|(x, y)| img[y * 84 + x]);
            assert_eq!(back, Some(0), "{deg} deg: the shaft is thin");
            let got = arrow_angle(&img, 84, c);
            // One engine turn (14.06 deg) always changes the picture.
            let mut turned = map.clone();
            turned.agent.yaw += 14.06f64.to_radians();
            assert_ne!(r.render_gray(&turned), img, "{deg} deg: a turn step is visible");
            assert!(angle_diff(got, map.agent.yaw).to_degrees() < 12.0, "{deg} deg: arrow reads {}", got.to_degrees());
        }
    }

    #[test]
    fn transform_is_computed_once_per_extent() {
        let mut r = Renderer::new(cfg(2.0)).expect("valid");
        let mut map = square_room();
        let t1 = r.transform(&map);
        map.agent = Pose { x: 5.0, y: 5.0, z: 0.0, yaw: 1.0 };
        assert_eq!(r.transform(&map), t1, "the fixed view does not follow the agent");
        map.extent.max_x = 160.0;
        assert_ne!(r.transform(&map), t1, "a new level gets a new window");
    }

    #[test]
    fn egocentric_view_centres_the_agent_facing_up() {
        let ego = RenderConfig { egocentric: true, ego_radius: 42.0, ..RenderConfig::agent() };
        let mut r = Renderer::new(ego).expect("valid");
        let mut map = square_room();
        map.agent = Pose { x: 30.0, y: 50.0, z: 0.0, yaw: 0.7 };
        // 1 px per unit; a point 20 units ahead is 20 rows above the centre,
        // one 10 units to the left is 10 columns left.
        let (fwd, left) = (map.agent.to_world(20.0, 0.0), map.agent.to_world(0.0, 10.0));
        assert_eq!(r.pixel_of(&map, map.agent.x, map.agent.y), Some((42, 42)));
        let t = r.transform(&map);
        let (f, l) = (t.apply(fwd.0, fwd.1), t.apply(left.0, left.1));
        assert!((f.0 - 42.5).abs() < 1e-9 && (f.1 - 22.5).abs() < 1e-9, "{f:?}");
        assert!((l.0 - 32.5).abs() < 1e-9 && (l.1 - 42.5).abs() < 1e-9, "{l:?}");
        let img = r.render_gray(&map);
        let a = arrow_angle(&img, 84, (42.0, 42.0));
        assert!(angle_diff(a, std::f64::consts::FRAC_PI_2).to_degrees() < 5.0, "arrow up, got {}", a.to_degrees());
        // A wall across the agent's path 20 units ahead, from 15 units right
        // to 15 left, is the row 22 from column 57 to 27.
        let (p, q) = (map.agent.to_world(20.0, -15.0), map.agent.to_world(20.0, 15.0));
        map.walls = vec![Segment::new([p.0, p.1], [q.0, q.1])];
        let img = r.render_gray(&map);
        let want: BTreeSet<_> = (27..=57).map(|x| (x, 22)).collect();
        assert_eq!(pixels_of(&img, 84, Layer::Wall.grey()), want);
        // Heading changes rotate the world, not the arrow.
        map.agent.yaw += 1.0;
        let img = r.render_gray(&map);
        assert!(angle_diff(arrow_angle(&img, 84, (42.0, 42.0)), std::f64::consts::FRAC_PI_2) < 0.1);
    }

    #[test]
    fn colour_map_uses_the_papers_colours_and_writes_a_png() {
        let mut map = square_room();
        map.objects = ObjectClass::ALL
            .iter()
            .enumerate()
            .map(|(i, &class)| MapObject { class, x: 10.0 + 12.0 * i as f64, y: 20.0 })
            .collect();
        let mut r = Renderer::new(RenderConfig::people()).expect("valid");
        let img = r.render_rgb(&map);
        assert_eq!((img.width, img.height, img.data.len()), (256, 256, 256 * 256 * 3));
        let (c, row) = r.pixel_of(&map, 0.0, 40.0).expect("on the map");
        assert_eq!(img.pixel(c, row), [255, 255, 255], "walls white");
        for o in &map.objects {
            let (x, y) = r.pixel_of(&map, o.x, o.y).expect("on the map");
            assert_eq!(img.pixel(x, y), Layer::Object(o.class).colour(), "{:?}", o.class);
        }
        let (ax, ay) = r.pixel_of(&map, 40.0, 40.0).expect("agent");
        assert_eq!(img.pixel(ax, ay), Layer::Agent.colour());
        let g = Layer::Agent.colour();
        assert!(g[1] > g[0] && g[1] > g[2], "agent green");
        let red = Layer::Object(ObjectClass::Monster).colour();
        assert!(red[0] > 200 && red[1] < 100, "monsters red");
        assert_eq!(img.pixel(0, 0), [0, 0, 0], "black background");
        let colours: BTreeSet<[u8; 3]> = Layer::ALL.iter().map(|l| l.colour()).collect();
        assert_eq!(colours.len(), 8);

        let dir = std::env::temp_dir().join(format!("semmap-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("map.png");
        img.write_png(&path).expect("png written");
        let back = image::open(&path).expect("png reads back").to_rgb8();
        assert_eq!((back.width(), back.height()), (256, 256));
        assert_eq!(back.into_raw(), img.data);
        let bad = img.write_png(&dir.join("no/such/dir/map.png"));
        assert!(matches!(bad, Err(Error::Image { .. })));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bad_configs_are_rejected() {
        for bad in [
            RenderConfig { size: 4, ..RenderConfig::agent() },
            RenderConfig { ego_radius: 0.0, ..RenderConfig::agent() },
            RenderConfig { margin: -1.0, ..RenderConfig::agent() },
            RenderConfig { arrow_px: f64::NAN, ..RenderConfig::agent() },
            RenderConfig { blob_px: 0, ..RenderConfig::agent() },
        ] {
            assert!(matches!(Renderer::new(bad), Err(Error::Config(_))));
        }
        let c: RenderConfig = toml::from_str("egocentric = true\nego_radius = 300.0").expect("parses");
        assert!(c.egocentric && c.size == 84 && c.ego_radius == 300.0);
        assert!(toml::from_str::<RenderConfig>("egocentrik = true").is_err());
    }
}
