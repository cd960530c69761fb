//! A procedural indoor scene, ray-cast analytically (never with Gaussians, which would hide
//! rasterizer errors), with exact poses and depth.
//!
//! World frame: metres, `z` up; the room spans `[-3, 3] x [-2.5, 2.5] x [0, 2.6]`. The camera
//! follows a smooth handheld-like orbit (OpenCV camera frame, `x` right, `y` down, `z` forward)
//! with small incommensurate wobbles. Shading is view-independent (fixed directional lights), so
//! a Gaussian map can explain every view. Everything is seeded and deterministic.
//!
//! Two material sets ([`Texture`]): `smooth` (low-frequency patterns; the room of the figures
//! recorded since 2026-12-13) and `detailed` (bricks with mortar, gravel-grain floor, acoustic
//! ceiling tiles and several octaves of noise up to about 100 cycles per metre: what real rooms
//! look like to a 640x480 camera). Photographs can replace the materials of the walls, the
//! floor, the ceiling and the objects ([`SyntheticConfig::photos`], [`SurfacePhotos`]). Colour is the mean of `supersample x supersample`
//! sub-pixel rays (a camera integrates over its pixel; without it fine texture aliases), depth
//! is the centre ray's (as a depth sensor's).
//!
//! [`SyntheticConfig::generate`] serves the frames in memory; [`write_tum_layout`] writes the
//! TUM layout with its `calibration.json`, so that [`crate::TumDataset`] reads it unchanged.

use crate::{
    Calibration, CoreError, DepthImage, Frame, InMemoryDataset, Intrinsics, RgbImage, Se3, So3, Trajectory,
};
use glam::{DMat3, DVec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

mod photos;
pub use photos::{DEFAULT_PHOTO_TEXEL_M, SurfacePhotos};
use photos::{ScenePhotos, Surface};

/// Options of the generator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SyntheticConfig {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Number of frames.
    pub frames: usize,
    /// Frames per second (timestamps).
    pub fps: f64,
    /// Motion speed multiplier: 2 plays the same path twice as fast.
    pub speed: f64,
    /// The camera's path.
    pub path: CameraPath,
    /// Seed of the scene layout, textures and noise.
    pub seed: u64,
    /// Standard deviation of multiplicative depth noise (0 for exact depth).
    pub depth_noise: f64,
    /// Fraction of 10x10-pixel cells holding a disc-shaped depth hole (0 for none).
    pub depth_holes: f64,
    /// Surface materials.
    pub texture: Texture,
    /// Sub-pixel rays per side for colour (1 to [`MAX_SUPERSAMPLE`]; 1 is the pixel centre).
    pub supersample: u32,
    /// Photographs (PNG or JPEG) tiled over the surfaces in place of their materials.
    pub photos: SurfacePhotos,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        Self {
            width: 320,
            height: 240,
            frames: 100,
            fps: 30.0,
            speed: 1.0,
            path: CameraPath::Orbit,
            seed: 7,
            depth_noise: 0.0,
            depth_holes: 0.0,
            texture: Texture::Smooth,
            supersample: 1,
            photos: SurfacePhotos::default(),
        }
    }
}

/// A fixed set of named choices: `ALL` in the order of the names, `name()` (what configuration
/// files and the command line say), `Display` and `FromStr` (an unknown name is an error that
/// lists the known ones).
macro_rules! named_choices {
    ($ty:ident, $what:literal, [$($variant:ident => $name:literal),+ $(,)?]) => {
        impl $ty {
            /// Every choice, in the order of the names.
            pub const ALL: [$ty; [$($name),+].len()] = [$($ty::$variant),+];

            /// The name used in configuration files and on the command line.
            pub fn name(self) -> &'static str {
                match self {
                    $($ty::$variant => $name),+
                }
            }
        }

        impl std::fmt::Display for $ty {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl std::str::FromStr for $ty {
            type Err = CoreError;
            fn from_str(s: &str) -> Result<Self, Self::Err> {
                $ty::ALL.into_iter().find(|t| t.name() == s).ok_or_else(|| {
                    let names: Vec<&str> = $ty::ALL.iter().map(|t| t.name()).collect();
                    CoreError::InvalidInput(format!(concat!("unknown ", $what, " '{}' (expected one of: {})"), s, names.join(", ")))
                })
            }
        }
    };
}

named_choices!(Texture, "texture", [Smooth => "smooth", Detailed => "detailed"]);
named_choices!(CameraPath, "camera path", [Orbit => "orbit", Loop => "loop"]);

/// The material set of the synthetic room.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Texture {
    /// Low-frequency patterns (wallpaper blobs and stripes, plank grain): the room of the
    /// figures recorded since 2026-12-13.
    #[default]
    Smooth,
    /// High-frequency materials: bricks and mortar, gravel grain, ceiling tiles, fine noise.
    Detailed,
}

impl Texture {
    /// Sub-pixel rays per side that keep this texture from aliasing (what `motiongs synth`
    /// uses unless told): 1 for `smooth` (its patterns are many pixels wide), 3 for `detailed`.
    pub fn default_supersample(self) -> u32 {
        match self {
            Texture::Smooth => 1,
            Texture::Detailed => 3,
        }
    }
}

/// The synthetic camera's path around the room.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CameraPath {
    /// A slow handheld-like orbit (0.18 rad/s about the room's centre): the path of every
    /// figure recorded since 2026-12-13.
    #[default]
    Orbit,
    /// The same orbit at [`LOOP_LAP_SECONDS`] a lap (two laps in 600 frames at 30 fps), so the
    /// camera revisits every place once more with the wobbles at other phases: the revisit
    /// sequence of loop closure.
    Loop,
}

/// Seconds a lap of [`CameraPath::Loop`] takes at speed 1.
pub const LOOP_LAP_SECONDS: f64 = 10.0;

impl CameraPath {
    /// Radians per second (at speed 1) about the room's centre.
    pub fn angular_speed(self) -> f64 {
        match self {
            CameraPath::Orbit => 0.18,
            CameraPath::Loop => std::f64::consts::TAU / LOOP_LAP_SECONDS,
        }
    }
}

/// Most sub-pixel rays per side ([`SyntheticConfig::supersample`]).
pub const MAX_SUPERSAMPLE: u32 = 8;

/// Raw depth units per metre in the written PNGs (as TUM).
pub const SYNTHETIC_DEPTH_FACTOR: f64 = 5000.0;

impl SyntheticConfig {
    /// The camera: 525 px focal length at 640 px width, scaled with the width.
    pub fn intrinsics(&self) -> Intrinsics {
        let f = 525.0 * self.width as f64 / 640.0;
        Intrinsics {
            width: self.width,
            height: self.height,
            fx: f,
            fy: f,
            cx: (self.width as f64 - 1.0) / 2.0,
            cy: (self.height as f64 - 1.0) / 2.0,
        }
    }

    /// Timestamp of frame `i`, rounded to microseconds so that it survives the text format.
    pub fn timestamp(&self, i: usize) -> f64 {
        ((1.0 + i as f64 / self.fps) * 1e6).round() / 1e6
    }

    /// Ground-truth `world_from_camera` of frame `i`.
    pub fn pose(&self, i: usize) -> Se3 {
        trajectory_pose(i as f64 / self.fps * self.speed, self.path)
    }

    /// The ground-truth trajectory.
    pub fn ground_truth(&self) -> Trajectory {
        let mut t = Trajectory::default();
        for i in 0..self.frames {
            t.push(self.timestamp(i), self.pose(i));
        }
        t
    }

    /// Renders every frame in memory.
    pub fn generate(&self) -> Result<InMemoryDataset, CoreError> {
        let scene = self.scene()?;
        let k = self.intrinsics();
        let frames = (0..self.frames)
            .map(|i| {
                let pose = self.pose(i);
                let (rgb, depth) = scene.render(&pose, &k, self.supersample, self.noise_seed(i), self.depth_noise, self.depth_holes);
                Frame { index: i, timestamp: self.timestamp(i), rgb, depth: Some(depth), gt_world_from_camera: Some(pose) }
            })
            .collect();
        Ok(InMemoryDataset { name: format!("synthetic-room-seed{}", self.seed), intrinsics: k, frames })
    }

    /// Checks the options and builds the scene (reading the photographs, if any).
    fn scene(&self) -> Result<Scene, CoreError> {
        self.check()?;
        let photos = self.photos.load()?;
        Ok(Scene::new(self.seed, self.texture, photos))
    }

    fn noise_seed(&self, i: usize) -> u64 {
        self.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (i as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9)
    }

    fn check(&self) -> Result<(), CoreError> {
        use crate::io::{MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE};
        let bad = |field: &str, value: String, allowed: String| {
            Err(CoreError::InvalidInput(format!("synthetic sequence: {field} = {value}: must be {allowed}")))
        };
        for (field, side) in [("width", self.width), ("height", self.height)] {
            if !(8..=MAX_IMAGE_SIDE).contains(&side) {
                return bad(field, side.to_string(), format!("8..={MAX_IMAGE_SIDE}"));
            }
        }
        if self.width as u64 * self.height as u64 > MAX_IMAGE_PIXELS {
            return bad("width x height", format!("{}x{}", self.width, self.height), format!("at most {MAX_IMAGE_PIXELS} pixels"));
        }
        if !(self.fps > 0.0 && self.fps.is_finite()) {
            return bad("fps", self.fps.to_string(), "positive and finite".into());
        }
        if !self.speed.is_finite() {
            return bad("speed", self.speed.to_string(), "finite".into());
        }
        if !(self.depth_noise >= 0.0 && self.depth_noise.is_finite()) {
            return bad("depth_noise", self.depth_noise.to_string(), "finite and >= 0".into());
        }
        if !(0.0..1.0).contains(&self.depth_holes) {
            return bad("depth_holes", self.depth_holes.to_string(), "in [0, 1)".into());
        }
        if !(1..=MAX_SUPERSAMPLE).contains(&self.supersample) {
            return bad("supersample", self.supersample.to_string(), format!("1..={MAX_SUPERSAMPLE}"));
        }
        self.photos.check().map_err(|e| CoreError::InvalidInput(format!("synthetic sequence: {e}")))?;
        Ok(())
    }
}

/// Writes a synthetic sequence in the TUM layout (`rgb/`, `depth/`, `rgb.txt`, `depth.txt`,
/// `groundtruth.txt`, `calibration.json`), rendering frames in parallel.
pub fn write_tum_layout(config: &SyntheticConfig, dir: &Path) -> Result<(), CoreError> {
    let scene = config.scene()?;
    let io = |p: &Path, e| CoreError::io(p, e);
    for sub in ["rgb", "depth"] {
        let p = dir.join(sub);
        std::fs::create_dir_all(&p).map_err(|e| io(&p, e))?;
    }
    let k = config.intrinsics();
    (0..config.frames).into_par_iter().try_for_each(|i| {
        let (rgb, depth) = scene.render(
            &config.pose(i),
            &k,
            config.supersample,
            config.noise_seed(i),
            config.depth_noise,
            config.depth_holes,
        );
        let t = config.timestamp(i);
        rgb.write(&dir.join(format!("rgb/{t:.6}.png")))?;
        depth.write_png16(&dir.join(format!("depth/{t:.6}.png")), SYNTHETIC_DEPTH_FACTOR)
    })?;
    let mut rgb_txt = String::from("# color images\n# synthetic room, motiongs synth\n# timestamp filename\n");
    let mut depth_txt = String::from("# depth maps\n# synthetic room, motiongs synth\n# timestamp filename\n");
    for i in 0..config.frames {
        let t = config.timestamp(i);
        rgb_txt += &format!("{t:.6} rgb/{t:.6}.png\n");
        depth_txt += &format!("{t:.6} depth/{t:.6}.png\n");
    }
    let write = |name: &str, text: String| {
        crate::io::write_bytes_atomically(&dir.join(name), text.as_bytes())
    };
    write("rgb.txt", rgb_txt)?;
    write("depth.txt", depth_txt)?;
    write("groundtruth.txt", format!("# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n{}", config.ground_truth().to_tum()))?;
    Calibration::from_intrinsics(&k, SYNTHETIC_DEPTH_FACTOR).write(&dir.join("calibration.json"))
}

/// Camera pose at path parameter `s` (seconds at speed 1).
fn trajectory_pose(s: f64, path: CameraPath) -> Se3 {
    let w = path.angular_speed();
    let a = 0.6 + w * s;
    let position = DVec3::new(
        1.5 * a.cos() + 0.05 * (1.7 * s).sin(),
        1.1 * a.sin() + 0.04 * (2.3 * s + 0.5).sin(),
        1.35 + 0.12 * (0.9 * s).sin() + 0.02 * (3.1 * s).sin(),
    );
    let target = DVec3::new(
        -0.9 * a.cos() + 0.15 * (0.5 * s).sin(),
        -0.7 * a.sin() + 0.1 * (0.7 * s).cos(),
        0.75 + 0.1 * (0.6 * s).sin(),
    );
    let roll = 0.05 * (0.8 * s).sin();
    let forward = (target - position).normalize();
    let up = DVec3::Z;
    let right = forward.cross(up).normalize();
    let down = forward.cross(right);
    let (sr, cr) = roll.sin_cos();
    let x = right * cr + down * sr;
    let y = -right * sr + down * cr;
    let r = DMat3::from_cols(x, y, forward);
    Se3::new(So3::from_matrix(r), position)
}

fn hash(mut x: u64) -> u64 {
    x ^= x >> 30;
    x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x ^= x >> 27;
    x = x.wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

fn hash3(seed: u64, x: i64, y: i64, z: i64) -> f64 {
    let h = hash(seed ^ hash((x as u64).wrapping_mul(73_856_093) ^ (y as u64).wrapping_mul(19_349_663) ^ (z as u64).wrapping_mul(83_492_791)));
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth 3D value noise in `[0, 1]`.
fn value_noise(seed: u64, p: DVec3) -> f64 {
    let f = p.floor();
    let t = p - f;
    let s = t * t * (DVec3::splat(3.0) - 2.0 * t);
    let (ix, iy, iz) = (f.x as i64, f.y as i64, f.z as i64);
    let mut acc = 0.0;
    for dz in 0..2 {
        for dy in 0..2 {
            for dx in 0..2 {
                let wx = if dx == 0 { 1.0 - s.x } else { s.x };
                let wy = if dy == 0 { 1.0 - s.y } else { s.y };
                let wz = if dz == 0 { 1.0 - s.z } else { s.z };
                acc += wx * wy * wz * hash3(seed, ix + dx, iy + dy, iz + dz);
            }
        }
    }
    acc
}

fn fbm(seed: u64, p: DVec3, octaves: u32) -> f64 {
    let (mut sum, mut amp, mut freq, mut norm) = (0.0, 0.5, 1.0, 0.0);
    for o in 0..octaves {
        sum += amp * value_noise(seed.wrapping_add(o as u64), p * freq);
        norm += amp;
        amp *= 0.5;
        freq *= 2.03;
    }
    sum / norm
}

/// Cellular (Worley) noise on a plane: the distances to the nearest and the second nearest of
/// one hashed feature point per unit cell, and the nearest point's cell (for a per-cell tone).
fn worley(seed: u64, x: f64, y: f64) -> (f64, f64, (i64, i64)) {
    let (cx, cy) = (x.floor() as i64, y.floor() as i64);
    let (mut f1, mut f2, mut cell) = (f64::INFINITY, f64::INFINITY, (cx, cy));
    for dy in -1..=1 {
        for dx in -1..=1 {
            let (gx, gy) = (cx + dx, cy + dy);
            let px = gx as f64 + hash3(seed, gx, gy, 1);
            let py = gy as f64 + hash3(seed, gx, gy, 2);
            let d = ((px - x).powi(2) + (py - y).powi(2)).sqrt();
            if d < f1 {
                (f2, f1, cell) = (f1, d, (gx, gy));
            } else if d < f2 {
                f2 = d;
            }
        }
    }
    (f1, f2, cell)
}

/// `0` below `e0`, `1` above `e1`, a smooth step between.
fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Bricks in running bond, metres: 24 x 7.5 cm with 1.2 cm mortar joints.
const BRICK: (f64, f64, f64) = (0.24, 0.075, 0.012);
/// Gravel stones of the detailed floor: about 2.5 cm.
const GRAVEL_CELL_M: f64 = 0.025;
/// Ceiling tiles of the detailed ceiling: 60 cm.
const CEILING_TILE_M: f64 = 0.6;

#[derive(Debug, Clone, Copy)]
enum Material {
    Floor,
    Ceiling,
    Wall,
    /// A box or cylinder (`object` numbers it for its photograph).
    Box { base: DVec3, pattern: u32, object: usize },
    /// A ball.
    Ball { base: DVec3, object: usize },
}

#[derive(Debug, Clone, Copy)]
struct BoxObj {
    centre: DVec3,
    half: DVec3,
    yaw: f64,
    material: Material,
}

#[derive(Debug, Clone, Copy)]
struct Sphere {
    centre: DVec3,
    radius: f64,
    material: Material,
}

#[derive(Debug, Clone, Copy)]
struct Cylinder {
    centre: DVec3, // bottom centre
    radius: f64,
    height: f64,
    material: Material,
}

struct Hit {
    t: f64,
    normal: DVec3,
    material: Material,
}

/// The room and its objects.
struct Scene {
    seed: u64,
    texture: Texture,
    photos: ScenePhotos,
    boxes: Vec<BoxObj>,
    spheres: Vec<Sphere>,
    cylinders: Vec<Cylinder>,
}

const ROOM_MIN: DVec3 = DVec3::new(-3.0, -2.5, 0.0);
const ROOM_MAX: DVec3 = DVec3::new(3.0, 2.5, 2.6);

impl Scene {
    fn new(seed: u64, texture: Texture, photos: ScenePhotos) -> Self {
        let jitter = |k: u64| hash3(seed, k as i64, 17, 3) - 0.5;
        let colour = |k: u64| {
            DVec3::new(0.25 + 0.6 * hash3(seed, k as i64, 1, 9), 0.25 + 0.6 * hash3(seed, k as i64, 2, 9), 0.25 + 0.6 * hash3(seed, k as i64, 3, 9))
        };
        let boxes = vec![
            // table top and a cabinet, a crate, a low bench, a tall shelf
            BoxObj { centre: DVec3::new(0.0 + 0.3 * jitter(1), 0.0, 0.72), half: DVec3::new(0.6, 0.4, 0.03), yaw: 0.3 * jitter(2), material: Material::Box { base: colour(1), pattern: 0, object: 0 } },
            BoxObj { centre: DVec3::new(0.0 + 0.3 * jitter(1), 0.0, 0.35), half: DVec3::new(0.08, 0.08, 0.35), yaw: 0.0, material: Material::Box { base: colour(2), pattern: 1, object: 1 } },
            BoxObj { centre: DVec3::new(-2.4, 1.6 + 0.2 * jitter(3), 0.5), half: DVec3::new(0.45, 0.6, 0.5), yaw: 0.0, material: Material::Box { base: colour(3), pattern: 1, object: 2 } },
            BoxObj { centre: DVec3::new(1.9, -1.5, 0.25), half: DVec3::new(0.25, 0.25, 0.25), yaw: 0.6 + jitter(4), material: Material::Box { base: colour(4), pattern: 2, object: 3 } },
            BoxObj { centre: DVec3::new(-1.2, -2.1, 0.3), half: DVec3::new(0.9, 0.25, 0.3), yaw: 0.0, material: Material::Box { base: colour(5), pattern: 0, object: 4 } },
            BoxObj { centre: DVec3::new(2.6, 1.2, 1.0), half: DVec3::new(0.3, 0.7, 1.0), yaw: 0.0, material: Material::Box { base: colour(6), pattern: 2, object: 5 } },
            BoxObj { centre: DVec3::new(0.2 + 0.2 * jitter(7), 0.1, 0.87), half: DVec3::new(0.12, 0.09, 0.12), yaw: 0.8, material: Material::Box { base: colour(7), pattern: 2, object: 6 } },
        ];
        let spheres = vec![
            Sphere { centre: DVec3::new(-0.35, 0.15, 0.9), radius: 0.15, material: Material::Ball { base: colour(8), object: 7 } },
            Sphere { centre: DVec3::new(1.2, 1.4, 0.35), radius: 0.35, material: Material::Ball { base: colour(9), object: 8 } },
            Sphere { centre: DVec3::new(-1.5, 0.3, 0.25), radius: 0.25, material: Material::Ball { base: colour(10), object: 9 } },
        ];
        let cylinders = vec![
            Cylinder { centre: DVec3::new(-2.3, -1.0, 0.0), radius: 0.2, height: 1.1, material: Material::Box { base: colour(11), pattern: 0, object: 10 } },
            Cylinder { centre: DVec3::new(0.9, -0.9, 0.0), radius: 0.12, height: 0.55, material: Material::Box { base: colour(12), pattern: 1, object: 11 } },
        ];
        Self { seed, texture, photos, boxes, spheres, cylinders }
    }

    fn intersect(&self, o: DVec3, d: DVec3) -> Option<Hit> {
        // Room interior: exit distance along each axis.
        let mut best: Option<Hit> = None;
        let mut t_room = f64::INFINITY;
        let mut n_room = DVec3::ZERO;
        for a in 0..3 {
            if d[a].abs() > 1e-12 {
                let (bound, n) = if d[a] > 0.0 { (ROOM_MAX[a], -1.0) } else { (ROOM_MIN[a], 1.0) };
                let t = (bound - o[a]) / d[a];
                if t > 0.0 && t < t_room {
                    t_room = t;
                    n_room = DVec3::ZERO;
                    n_room[a] = n;
                }
            }
        }
        if t_room.is_finite() {
            let material = if n_room.z > 0.5 {
                Material::Floor
            } else if n_room.z < -0.5 {
                Material::Ceiling
            } else {
                Material::Wall
            };
            best = Some(Hit { t: t_room, normal: n_room, material });
        }
        let mut consider = |t: f64, normal: DVec3, material: Material| {
            if t > 1e-6 && best.as_ref().is_none_or(|b| t < b.t) {
                best = Some(Hit { t, normal, material });
            }
        };
        for b in &self.boxes {
            let (s, c) = b.yaw.sin_cos();
            let to_local = |v: DVec3| DVec3::new(c * v.x + s * v.y, -s * v.x + c * v.y, v.z);
            let lo = to_local(o - b.centre);
            let ld = to_local(d);
            let (mut t0, mut t1, mut axis) = (f64::NEG_INFINITY, f64::INFINITY, 0);
            let mut sign = 1.0;
            let mut hit = true;
            for a in 0..3 {
                if ld[a].abs() < 1e-12 {
                    if lo[a].abs() > b.half[a] {
                        hit = false;
                    }
                    continue;
                }
                let ta = (-b.half[a] - lo[a]) / ld[a];
                let tb = (b.half[a] - lo[a]) / ld[a];
                let (near, far, sg) = if ta < tb { (ta, tb, -1.0) } else { (tb, ta, 1.0) };
                if near > t0 {
                    t0 = near;
                    axis = a;
                    sign = sg;
                }
                t1 = t1.min(far);
            }
            if hit && t0 <= t1 && t0 > 0.0 {
                let mut nl = DVec3::ZERO;
                nl[axis] = sign;
                let n = DVec3::new(c * nl.x - s * nl.y, s * nl.x + c * nl.y, nl.z);
                consider(t0, n, b.material);
            }
        }
        for sp in &self.spheres {
            let oc = o - sp.centre;
            let a = d.length_squared();
            let hb = oc.dot(d);
            let cc = oc.length_squared() - sp.radius * sp.radius;
            let disc = hb * hb - a * cc;
            if disc > 0.0 {
                let t = (-hb - disc.sqrt()) / a;
                consider(t, (oc + d * t) / sp.radius, sp.material);
            }
        }
        for cy in &self.cylinders {
            let oc = o - cy.centre;
            let a = d.x * d.x + d.y * d.y;
            if a > 1e-12 {
                let hb = oc.x * d.x + oc.y * d.y;
                let cc = oc.x * oc.x + oc.y * oc.y - cy.radius * cy.radius;
                let disc = hb * hb - a * cc;
                if disc > 0.0 {
                    let t = (-hb - disc.sqrt()) / a;
                    let z = oc.z + d.z * t;
                    if (0.0..=cy.height).contains(&z) {
                        let p = oc + d * t;
                        consider(t, DVec3::new(p.x, p.y, 0.0) / cy.radius, cy.material);
                    }
                }
            }
            if d.z.abs() > 1e-12 {
                let t = (cy.height - oc.z) / d.z;
                let p = oc + d * t;
                if p.x * p.x + p.y * p.y <= cy.radius * cy.radius {
                    consider(t, DVec3::Z, cy.material);
                }
            }
        }
        best
    }

    fn albedo(&self, p: DVec3, n: DVec3, m: Material) -> DVec3 {
        let surface = match m {
            Material::Floor => Surface::Floor,
            Material::Ceiling => Surface::Ceiling,
            Material::Wall => Surface::wall(n),
            Material::Box { object, .. } | Material::Ball { object, .. } => Surface::Object(object),
        };
        if let Some(albedo) = self.photos.albedo(surface, p, n) {
            return albedo;
        }
        match self.texture {
            Texture::Smooth => self.albedo_smooth(p, n, m),
            Texture::Detailed => self.albedo_detailed(p, n, m),
        }
    }

    /// The `detailed` materials: features of a few millimetres to a few centimetres.
    fn albedo_detailed(&self, p: DVec3, n: DVec3, m: Material) -> DVec3 {
        let seed = self.seed;
        match m {
            Material::Floor => {
                // Gravel: stones of one tone each, dark gaps between them, fine grain on top.
                let (f1, f2, (cx, cy)) = worley(seed + 61, p.x / GRAVEL_CELL_M, p.y / GRAVEL_CELL_M);
                let tone = 0.45 + 0.55 * hash3(seed + 62, cx, cy, 0);
                let tint = DVec3::new(0.55 + 0.2 * hash3(seed + 63, cx, cy, 1), 0.5, 0.42 + 0.15 * hash3(seed + 64, cx, cy, 2));
                let gap = smoothstep(0.02, 0.12, f2 - f1);
                let grain = fbm(seed + 65, p * 90.0, 3);
                let patches = fbm(seed + 66, p * 1.5, 3);
                tint * tone * (0.25 + 0.75 * gap) * (0.75 + 0.5 * grain) * (0.7 + 0.6 * patches)
                    + DVec3::splat(0.05 * f1)
            }
            Material::Ceiling => {
                let (u, v) = ((p.x / CEILING_TILE_M).rem_euclid(1.0), (p.y / CEILING_TILE_M).rem_euclid(1.0));
                let edge = 0.02;
                let joint = smoothstep(0.0, edge, u.min(1.0 - u)) * smoothstep(0.0, edge, v.min(1.0 - v));
                let speckle = fbm(seed + 71, p * 60.0, 3);
                DVec3::splat(0.62 + 0.2 * speckle) * (0.55 + 0.45 * joint)
            }
            Material::Wall => {
                let along = if n.x.abs() > 0.5 { p.y } else { p.x };
                let (bw, bh, mortar) = BRICK;
                let row = (p.z / bh).floor();
                let shifted = along + if (row as i64).rem_euclid(2) == 1 { 0.5 * bw } else { 0.0 };
                let col = (shifted / bw).floor();
                let (lu, lv) = (shifted - col * bw, p.z - row * bh);
                let half = 0.5 * mortar;
                let inside = smoothstep(half, half + 0.002, lu.min(bw - lu)) * smoothstep(half, half + 0.002, lv.min(bh - lv));
                let face = (n.x * 3.0 + n.y * 7.0) as i64;
                let tone = 0.65 + 0.5 * hash3(seed + 81, col as i64, row as i64, face);
                let grain = fbm(seed + 82, p * 45.0, 4);
                let brick = DVec3::new(0.62, 0.3 + 0.05 * n.y, 0.2 + 0.05 * n.x) * tone * (0.7 + 0.6 * grain);
                let mortar_colour = DVec3::splat(0.68 + 0.25 * fbm(seed + 83, p * 70.0, 2));
                let base = mortar_colour * (1.0 - inside) + brick * inside;
                if p.z < 0.12 { DVec3::new(0.25, 0.2, 0.18) * (0.7 + 0.6 * fbm(seed + 84, p * 40.0, 3)) } else { base }
            }
            Material::Box { base, pattern, .. } => {
                let fine = fbm(seed + 91 + pattern as u64, p * 25.0, 5);
                let pat = match pattern {
                    // Wood: rings along one axis, pores.
                    0 => (0.5 + 0.5 * ((p.x * 40.0 + 6.0 * fbm(seed + 92, p * 3.0, 3)) * std::f64::consts::TAU).sin()).powi(3),
                    // Checker of 4 cm cells.
                    1 => (((p.x / 0.04).floor() + (p.y / 0.04).floor() + (p.z / 0.04).floor()) as i64).rem_euclid(2) as f64,
                    _ => fbm(seed + 93, p * 12.0, 4),
                };
                base * (0.45 + 0.4 * pat + 0.35 * fine)
            }
            Material::Ball { base, .. } => {
                let spots = fbm(seed + 95, n * 18.0, 4);
                let (f1, _, _) = worley(seed + 96, n.x * 12.0 + n.z * 5.0, n.y * 12.0 - n.z * 3.0);
                base * (0.45 + 0.55 * spots) + DVec3::splat(0.25 * (1.0 - smoothstep(0.0, 0.35, f1)))
            }
        }
    }

    /// The `smooth` materials (unchanged since 2026-12-13).
    fn albedo_smooth(&self, p: DVec3, n: DVec3, m: Material) -> DVec3 {
        let seed = self.seed;
        let soft_square = |x: f64| {
            // smooth square wave in [0, 1], period 1
            let s = (x * std::f64::consts::TAU).sin();
            0.5 + 0.5 * (s * 4.0).tanh()
        };
        match m {
            Material::Floor => {
                // wooden planks along x with grain noise, and tile joints
                let plank = (p.y / 0.3).floor();
                let tone = 0.75 + 0.25 * hash3(seed, plank as i64, 5, 5);
                let grain = fbm(seed + 11, DVec3::new(p.x * 1.5, p.y * 12.0, plank), 4);
                let joint = 1.0 - 0.35 * (1.0 - soft_square(p.y / 0.3 + 0.25)).powi(6);
                DVec3::new(0.55, 0.38, 0.22) * tone * (0.7 + 0.6 * grain) * joint
            }
            Material::Ceiling => {
                let v = fbm(seed + 21, p * 2.0, 3);
                DVec3::splat(0.8 + 0.15 * v)
            }
            Material::Wall => {
                // wallpaper: coloured blobs, stripes and a darker skirting board
                let tangent = if n.x.abs() > 0.5 { p.y } else { p.x };
                let blobs = fbm(seed + 31, DVec3::new(tangent, p.z, n.x * 3.0 + n.y * 7.0) * 1.7, 4);
                let stripes = soft_square(tangent * 2.5);
                let wall_tint = DVec3::new(0.55 + 0.2 * n.x, 0.6 + 0.15 * n.y, 0.7 - 0.1 * n.x);
                let base = wall_tint * (0.55 + 0.5 * blobs) * (0.85 + 0.15 * stripes);
                if p.z < 0.12 { DVec3::new(0.25, 0.2, 0.18) * (0.8 + 0.4 * blobs) } else { base }
            }
            Material::Box { base, pattern, .. } => {
                let noise = fbm(seed + 41 + pattern as u64, p * 6.0, 3);
                let pat = match pattern {
                    0 => soft_square(p.x * 3.0) * soft_square(p.y * 3.0 + 0.3) * 0.5 + soft_square(p.z * 3.0) * 0.5,
                    1 => soft_square((p.x + p.y + p.z) * 4.0),
                    _ => fbm(seed + 47, p * 3.0, 3),
                };
                base * (0.55 + 0.35 * pat + 0.3 * noise)
            }
            Material::Ball { base, .. } => {
                let lat = n.z.asin();
                let lon = n.y.atan2(n.x);
                let bands = soft_square(lat * 2.5) * 0.6 + soft_square(lon * 1.5) * 0.4;
                base * (0.5 + 0.5 * bands) + DVec3::splat(0.15 * fbm(seed + 51, n * 4.0, 2))
            }
        }
    }

    fn shade(&self, p: DVec3, n: DVec3, m: Material) -> DVec3 {
        let l1 = DVec3::new(0.3, 0.5, 0.8).normalize();
        let l2 = DVec3::new(-0.6, -0.2, 0.4).normalize();
        let light = 0.45 + 0.4 * n.dot(l1).max(0.0) + 0.25 * n.dot(l2).max(0.0);
        (self.albedo(p, n, m) * light).clamp(DVec3::ZERO, DVec3::ONE)
    }

    /// Renders colour (the mean of `supersample x supersample` sub-pixel rays) and z-depth
    /// (the centre ray's) from `world_from_camera`.
    fn render(&self, world_from_camera: &Se3, k: &Intrinsics, supersample: u32, noise_seed: u64, depth_noise: f64, holes: f64) -> (RgbImage, DepthImage) {
        let (w, h) = (k.width as usize, k.height as usize);
        let r = world_from_camera.rotation.matrix();
        let o = world_from_camera.translation;
        let mut rgb = vec![0.0f32; 3 * w * h];
        let mut depth = vec![0.0f32; w * h];
        rgb.par_chunks_mut(3 * w).zip(depth.par_chunks_mut(w)).enumerate().for_each(|(v, (row_rgb, row_d))| {
            // World direction through pixel coordinates `(x, y)`, unnormalised with camera z = 1:
            // the hit distance t is the z-depth.
            let ray = |x: f64, y: f64| r * DVec3::new((x - k.cx) / k.fx, (y - k.cy) / k.fy, 1.0);
            for u in 0..w {
                let d = ray(u as f64, v as f64);
                if let Some(hit) = self.intersect(o, d) {
                    let p = o + d * hit.t;
                    let c = if supersample <= 1 {
                        self.shade(p, hit.normal, hit.material)
                    } else {
                        let n = supersample as f64;
                        let mut sum = DVec3::ZERO;
                        for j in 0..supersample {
                            for i in 0..supersample {
                                let (du, dv) = ((i as f64 + 0.5) / n - 0.5, (j as f64 + 0.5) / n - 0.5);
                                let ds = ray(u as f64 + du, v as f64 + dv);
                                // Every ray meets the closed room.
                                if let Some(sub) = self.intersect(o, ds) {
                                    sum += self.shade(o + ds * sub.t, sub.normal, sub.material);
                                }
                            }
                        }
                        sum / (n * n)
                    };
                    row_rgb[3 * u..3 * u + 3].copy_from_slice(&[c.x as f32, c.y as f32, c.z as f32]);
                    let mut z = hit.t;
                    let px = noise_seed ^ ((v * w + u) as u64).wrapping_mul(0x2545_F491_4F6C_DD1D);
                    if depth_noise > 0.0 {
                        // Box-Muller from two hashed uniforms.
                        let u1 = hash3(px, 1, 0, 0).max(1e-12);
                        let u2 = hash3(px, 2, 0, 0);
                        let g = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                        z *= 1.0 + depth_noise * g;
                    }
                    if holes > 0.0 {
                        // Disc-shaped holes: a fraction `holes` of 10x10-pixel cells holds a
                        // disc of radius 5 without depth (about 0.8 * holes of the pixels).
                        let (cu, cv) = (u / 10, v / 10);
                        let (du, dv) = (u as f64 - (cu * 10) as f64 - 4.5, v as f64 - (cv * 10) as f64 - 4.5);
                        if hash3(noise_seed, cu as i64, cv as i64, 7) < holes && du * du + dv * dv <= 25.0 {
                            z = 0.0;
                        }
                    }
                    row_d[u] = z as f32;
                }
            }
        });
        (
            RgbImage::from_vec(k.width, k.height, rgb).expect("sized"),
            DepthImage::from_vec(k.width, k.height, depth).expect("sized"),
        )
    }
}

/// The rasterizer benchmarks' "SLAM-like" splat scene: `n` Gaussians whose means project
/// uniformly over a `width x height` image (10% margin) at depths uniform in [1, 4] m,
/// anisotropic (axis ratios up to 2), random orientations, opacity in [0.3, 0.95], SH degree 0,
/// sized so that the screen standard deviation is `sqrt(W H / n)` pixels times a log-uniform
/// factor in [0.7, 1.4] (about three layers of 1-sigma discs over every pixel), seen from the
/// identity pose with `f = 525 W / 640`. Deterministic (its own LCG, seed 12345), so that CPU
/// and GPU benchmarks render the same scene.
pub fn benchmark_scene(width: u32, height: u32, n: usize) -> (crate::View, crate::GaussianCloud) {
    struct Lcg(u64);
    impl Lcg {
        fn f(&mut self, lo: f32, hi: f32) -> f32 {
            self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            lo + (hi - lo) * ((self.0 >> 40) as f32 / (1u64 << 24) as f32)
        }
    }
    let (w, h) = (width, height);
    let f = 525.0 * w as f64 / 640.0;
    let k = crate::Intrinsics { width: w, height: h, fx: f, fy: f, cx: (w as f64 - 1.0) / 2.0, cy: (h as f64 - 1.0) / 2.0 };
    let mut rng = Lcg(12345);
    let sigma_px = ((w * h) as f32 / n as f32).sqrt();
    let mut gs = Vec::with_capacity(n);
    for _ in 0..n {
        let z = rng.f(1.0, 4.0);
        let u = rng.f(-0.1, 1.1) * w as f32;
        let v = rng.f(-0.1, 1.1) * h as f32;
        let x = (u - k.cx as f32) / f as f32 * z;
        let y = (v - k.cy as f32) / f as f32 * z;
        let s = sigma_px * rng.f(0.7f32.ln(), 1.4f32.ln()).exp() * z / f as f32;
        let mut g = crate::Gaussian::isotropic([x, y, z], s, rng.f(0.3, 0.95), [rng.f(0.0, 1.0), rng.f(0.0, 1.0), rng.f(0.0, 1.0)]);
        g.log_scale = [s.ln(), (s * rng.f(0.5, 1.0)).ln(), (s * rng.f(0.5, 1.0)).ln()];
        g.rotation = [rng.f(-1.0, 1.0), rng.f(-1.0, 1.0), rng.f(-1.0, 1.0), rng.f(-1.0, 1.0)];
        gs.push(g);
    }
    let cloud = crate::GaussianCloud::from_gaussians(&gs, crate::MaskMode::Unmasked).expect("finite benchmark scene");
    (crate::View::new(crate::Se3::IDENTITY, k), cloud)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Dataset, DatasetOptions, TumDataset};

    fn small() -> SyntheticConfig {
        SyntheticConfig { width: 64, height: 48, frames: 6, ..Default::default() }
    }

    #[test]
    fn deterministic_and_textured() {
        let a = small().generate().unwrap();
        let b = small().generate().unwrap();
        assert_eq!(a.frames[3].rgb, b.frames[3].rgb);
        let f = &a.frames[0];
        let d = f.depth.as_ref().unwrap();
        assert!(d.data().iter().all(|&z| z > 0.05 && z < 10.0), "every ray hits the room");
        // Rich texture: many distinct intensities and a clear spread.
        let gray = f.rgb.to_gray();
        let g = gray.data();
        let mean = g.iter().sum::<f32>() / g.len() as f32;
        let var = g.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / g.len() as f32;
        assert!(var.sqrt() > 0.05, "std {}", var.sqrt());
        let other = SyntheticConfig { seed: 99, ..small() }.generate().unwrap();
        assert_ne!(other.frames[0].rgb, f.rgb);
    }

    #[test]
    fn depth_is_consistent_with_geometry() {
        // Back-project a pixel of frame 0 into the world, project into frame 5: the depth there
        // must agree (same surface) for most pixels not occluded.
        let cfg = small();
        let ds = cfg.generate().unwrap();
        let k = cfg.intrinsics();
        let (f0, f5) = (&ds.frames[0], &ds.frames[5]);
        let (t0, t5) = (f0.gt_world_from_camera.unwrap(), f5.gt_world_from_camera.unwrap());
        let (mut agree, mut total) = (0, 0);
        for v in (4..44).step_by(4) {
            for u in (4..60).step_by(4) {
                let z = f0.depth.as_ref().unwrap().get(u, v) as f64;
                let pw = t0.act(k.unproject(u as f64, v as f64, z));
                let pc = t5.inverse().act(pw);
                let uv = k.project(pc);
                let (uu, vv) = (uv.x.round(), uv.y.round());
                if uu >= 0.0 && vv >= 0.0 && uu < 64.0 && vv < 48.0 {
                    total += 1;
                    let z5 = f5.depth.as_ref().unwrap().get(uu as u32, vv as u32) as f64;
                    if (z5 - pc.z).abs() < 0.05 * pc.z {
                        agree += 1;
                    }
                }
            }
        }
        assert!(total > 50 && agree as f64 > 0.8 * total as f64, "{agree}/{total}");
    }

    #[test]
    fn written_layout_loads_back_with_identical_ground_truth() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = SyntheticConfig { depth_noise: 0.01, depth_holes: 0.1, ..small() };
        write_tum_layout(&cfg, dir.path()).unwrap();
        let ds = TumDataset::open(dir.path(), &DatasetOptions::default()).unwrap();
        assert_eq!(ds.len(), cfg.frames);
        assert_eq!(ds.camera(), cfg.intrinsics());
        let gt = ds.ground_truth().unwrap();
        let truth = cfg.ground_truth();
        assert_eq!(gt.stamps, truth.stamps);
        for (a, b) in gt.poses.iter().zip(&truth.poses) {
            assert!((a.translation - b.translation).abs().max_element() < 1e-15);
            let (qa, qb) = (a.rotation.quat(), b.rotation.quat());
            assert!((qa - qb).length() < 1e-15, "{qa:?} {qb:?}");
        }
        let mem = cfg.generate().unwrap();
        let f = ds.frame(2).unwrap();
        // Colour quantised to 8 bits, depth to 1/5000 m.
        let max_c = f.rgb.data().iter().zip(mem.frames[2].rgb.data()).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(max_c <= 0.5 / 255.0 + 1e-6, "{max_c}");
        let dd = f.depth.unwrap();
        let holes = dd.data().iter().filter(|&&z| z == 0.0).count();
        assert!(holes > 0, "holes were requested");
    }

    /// Mean absolute difference of horizontally and vertically adjacent grey pixels.
    fn gradient_energy(img: &RgbImage) -> f64 {
        let gray = img.to_gray();
        let g = gray.data();
        let (w, h) = (img.width() as usize, img.height() as usize);
        let mut sum = 0.0;
        for v in 0..h - 1 {
            for u in 0..w - 1 {
                let i = v * w + u;
                sum += ((g[i + 1] - g[i]).abs() + (g[i + w] - g[i]).abs()) as f64;
            }
        }
        sum / ((w - 1) * (h - 1)) as f64
    }

    #[test]
    fn detailed_texture_has_fine_structure_on_the_same_geometry() {
        let cfg = SyntheticConfig { width: 160, height: 120, frames: 2, ..Default::default() };
        let smooth = cfg.generate().unwrap();
        let detailed = SyntheticConfig { texture: Texture::Detailed, supersample: 2, ..cfg.clone() }.generate().unwrap();
        let (es, ed) = (gradient_energy(&smooth.frames[1].rgb), gradient_energy(&detailed.frames[1].rgb));
        assert!(ed > 2.5 * es, "detailed {ed} against smooth {es}");
        // The materials change, the geometry does not.
        assert_eq!(smooth.frames[1].depth, detailed.frames[1].depth);
        assert_ne!(smooth.frames[1].rgb, detailed.frames[1].rgb);
        let again = SyntheticConfig { texture: Texture::Detailed, supersample: 2, ..cfg }.generate().unwrap();
        assert_eq!(again.frames[1].rgb, detailed.frames[1].rgb, "deterministic");
    }

    #[test]
    fn supersampling_averages_sub_pixel_rays() {
        let cfg = SyntheticConfig { width: 80, height: 60, frames: 1, texture: Texture::Detailed, ..Default::default() };
        let one = cfg.generate().unwrap();
        let four = SyntheticConfig { supersample: 4, ..cfg.clone() }.generate().unwrap();
        // The same scene: close on average, but smoother (averaging removes aliasing energy).
        let (a, b) = (one.frames[0].rgb.data(), four.frames[0].rgb.data());
        let mean_diff = a.iter().zip(b).map(|(x, y)| (x - y).abs() as f64).sum::<f64>() / a.len() as f64;
        assert!(mean_diff > 1e-3 && mean_diff < 0.12, "mean difference {mean_diff}");
        assert!(gradient_energy(&four.frames[0].rgb) < gradient_energy(&one.frames[0].rgb));
        assert_eq!(one.frames[0].depth, four.frames[0].depth, "depth is the centre ray's");
        for bad in [0, MAX_SUPERSAMPLE + 1] {
            assert!(SyntheticConfig { supersample: bad, ..cfg.clone() }.generate().is_err(), "supersample {bad}");
        }
    }

    #[test]
    fn wall_image_is_tiled_over_the_walls() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("wall.png");
        // Vertical stripes, red and blue, 8 pixels each.
        let mut img = RgbImage::new(32, 16);
        for v in 0..16 {
            for u in 0..32 {
                img.set(u, v, if (u / 8) % 2 == 0 { [1.0, 0.0, 0.0] } else { [0.0, 0.0, 1.0] });
            }
        }
        img.write(&path).unwrap();
        let photos = SurfacePhotos { walls: vec![path], wall_width_m: Some(0.5), ..Default::default() };
        let cfg = SyntheticConfig { width: 96, height: 72, frames: 1, photos, ..Default::default() };
        let ds = cfg.generate().unwrap();
        let plain = SyntheticConfig { photos: SurfacePhotos::default(), ..cfg.clone() }.generate().unwrap();
        // Pixels where red or blue dominate strongly: the image's colours, shaded.
        let pure = |rgb: &RgbImage| rgb.data().chunks_exact(3).filter(|p| p[1] < 0.05 && (p[0] > 0.3 || p[2] > 0.3)).count();
        let n = ds.frames[0].rgb.width() as usize * ds.frames[0].rgb.height() as usize;
        assert!(pure(&ds.frames[0].rgb) > n / 10, "{} of {n} pixels show the image", pure(&ds.frames[0].rgb));
        assert!(pure(&plain.frames[0].rgb) < n / 100);
        assert_eq!(ds.frames[0].depth, plain.frames[0].depth);
        // A missing image is an error naming the file.
        let missing = SyntheticConfig { photos: SurfacePhotos { walls: vec![dir.path().join("nope.png")], ..Default::default() }, ..cfg };
        let err = missing.generate().unwrap_err().to_string();
        assert!(err.contains("nope.png"), "{err}");
    }

    #[test]
    fn photos_cover_every_surface_class() {
        let dir = tempfile::tempdir().unwrap();
        let solid = |name: &str, rgb: [f32; 3]| {
            let mut img = RgbImage::new(8, 8);
            for v in 0..8 {
                for u in 0..8 {
                    img.set(u, v, rgb);
                }
            }
            let path = dir.path().join(name);
            img.write(&path).unwrap();
            path
        };
        let (red, green, blue, grey) = ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.6, 0.6, 0.6]);
        let photos = SurfacePhotos {
            walls: vec![solid("w0.png", red), solid("w1.png", grey)],
            floor: Some(solid("f.png", green)),
            ceiling: Some(solid("c.png", blue)),
            objects: vec![solid("o0.png", grey), solid("o1.png", red)],
            ..Default::default()
        };
        let scene = Scene::new(7, Texture::Smooth, photos.load().unwrap());
        let p = DVec3::new(0.3, 0.2, 1.0);
        let albedo = |n: DVec3, m: Material| scene.albedo(p, n, m).to_array().map(|c| c as f32);
        let object = |object: usize| Material::Box { base: DVec3::splat(0.5), pattern: 0, object };
        assert_eq!(albedo(DVec3::Z, Material::Floor), green);
        assert_eq!(albedo(-DVec3::Z, Material::Ceiling), blue);
        // Walls and objects take their images in turn.
        assert_eq!(albedo(DVec3::X, Material::Wall), red);
        assert_eq!(albedo(-DVec3::X, Material::Wall), grey);
        assert_eq!(albedo(DVec3::Y, Material::Wall), red);
        assert_eq!(albedo(DVec3::X, object(0)), grey);
        assert_eq!(albedo(DVec3::X, object(11)), red);
        assert_eq!(albedo(DVec3::X, Material::Ball { base: DVec3::splat(0.5), object: 8 }), grey);
        // Without photographs the materials come back.
        let plain = Scene::new(7, Texture::Smooth, ScenePhotos::default());
        assert_ne!(plain.albedo(p, DVec3::Z, Material::Floor).to_array().map(|c| c as f32), green);

        // Rendered: the floor's and the objects' images show where the plain room differs, on
        // the same depth.
        let cfg = SyntheticConfig { width: 96, height: 72, frames: 1, photos, ..Default::default() };
        let (with, without) = (cfg.generate().unwrap(), SyntheticConfig { photos: SurfacePhotos::default(), ..cfg.clone() }.generate().unwrap());
        assert_eq!(with.frames[0].depth, without.frames[0].depth);
        let green_pixels = with.frames[0].rgb.data().chunks_exact(3).filter(|c| c[1] > 0.3 && c[0] < 0.01 && c[2] < 0.01).count();
        assert!(green_pixels > 96 * 72 / 10, "{green_pixels} floor pixels show the green photo");
    }

    #[test]
    fn texture_names_round_trip() {
        for t in Texture::ALL {
            assert_eq!(t.name().parse::<Texture>().unwrap(), t);
        }
        assert!("glossy".parse::<Texture>().unwrap_err().to_string().contains("smooth, detailed"));
    }

    #[test]
    fn the_loop_path_revisits_its_places() {
        let cfg = SyntheticConfig { path: CameraPath::Loop, frames: 600, ..small() };
        let lap = (LOOP_LAP_SECONDS * cfg.fps).round() as usize;
        // One lap later the camera is back within the wobbles (centimetres, a few degrees),
        // half a lap later across the room.
        for i in [0, 37, 150, 299] {
            let (a, b, c) = (cfg.pose(i), cfg.pose(i + lap), cfg.pose(i + lap / 2));
            assert!((a.translation - b.translation).length() < 0.25, "frame {i}");
            assert!((a.rotation.inverse() * b.rotation).log().length() < 0.2, "frame {i}");
            assert!((a.translation - c.translation).length() > 1.5, "frame {i}");
        }
        // The orbit does not close within the same frames.
        let orbit = SyntheticConfig { frames: 600, ..small() };
        assert!((orbit.pose(0).translation - orbit.pose(lap).translation).length() > 1.0);
        for p in CameraPath::ALL {
            assert_eq!(p.name().parse::<CameraPath>().unwrap(), p);
        }
        assert!("spiral".parse::<CameraPath>().unwrap_err().to_string().contains("orbit, loop"));
    }

    #[test]
    fn speed_scales_the_path() {
        let slow = small();
        let fast = SyntheticConfig { speed: 2.0, ..small() };
        let a = slow.pose(4);
        let b = fast.pose(2);
        assert!((a.translation - b.translation).length() < 1e-12);
    }
}
