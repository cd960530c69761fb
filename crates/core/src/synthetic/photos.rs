//! Photographs on the synthetic room's surfaces: the walls, the floor, the ceiling and the
//! objects can each carry images in place of their procedural material.
//!
//! Each image is tiled at a physical size: one image pixel covers [`SurfacePhotos::texel_m`]
//! metres of the surface (4 mm by default, about what one pixel of a 640x480 camera with a
//! 525 px focal length sees at 2 m), so a 512-pixel photograph spans about 2 m of wall. Texture
//! coordinates are planar along the axis the surface normal is closest to (the walls', floor's
//! and boxes' faces exactly; balls and cylinders by the same rule, with seams where it switches),
//! in metres of world coordinates.

use crate::{CoreError, RgbImage};
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Default size of one photograph pixel on a surface, metres.
pub const DEFAULT_PHOTO_TEXEL_M: f64 = 0.004;

/// Images for the room's surfaces ([`super::SyntheticConfig::photos`]); a surface class with
/// none keeps its material.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SurfacePhotos {
    /// Images for the four walls, in turn (wall `k` gets image `k mod n`; the walls are ordered
    /// `x = -3`, `x = 3`, `y = -2.5`, `y = 2.5`).
    pub walls: Vec<PathBuf>,
    /// An image for the floor.
    pub floor: Option<PathBuf>,
    /// An image for the ceiling.
    pub ceiling: Option<PathBuf>,
    /// Images for the objects (seven boxes, three balls, two cylinders), in turn.
    pub objects: Vec<PathBuf>,
    /// Metres of surface one image pixel covers (positive).
    pub texel_m: f64,
    /// Width in metres of one tile of each wall image, in place of its pixels times
    /// [`Self::texel_m`] (the `--wall-image-width` option).
    pub wall_width_m: Option<f64>,
}

impl Default for SurfacePhotos {
    fn default() -> Self {
        Self { walls: Vec::new(), floor: None, ceiling: None, objects: Vec::new(), texel_m: DEFAULT_PHOTO_TEXEL_M, wall_width_m: None }
    }
}

/// The surface classes, with the file-name prefixes [`SurfacePhotos::from_dir`] reads.
const PREFIXES: [&str; 4] = ["wall", "floor", "ceiling", "object"];

impl SurfacePhotos {
    /// The images of a folder, by file-name prefix: `wall*`, `floor*`, `ceiling*` and
    /// `object*` (PNG or JPEG, taken in name order; the floor and the ceiling take the first
    /// of theirs). Other files are ignored; a folder with no such image is an error.
    pub fn from_dir(dir: &Path) -> Result<Self, CoreError> {
        let entries = std::fs::read_dir(dir).map_err(|e| CoreError::io(dir, e))?;
        let mut names = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|e| CoreError::io(dir, e))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            let lower = name.to_ascii_lowercase();
            let class = PREFIXES.iter().position(|p| lower.starts_with(p));
            if let Some(k) = class
                && [".png", ".jpg", ".jpeg"].iter().any(|ext| lower.ends_with(ext))
            {
                names.push((name, k));
            }
        }
        names.sort();
        let mut classes: [Vec<PathBuf>; 4] = Default::default();
        for (name, k) in names {
            classes[k].push(dir.join(name));
        }
        if classes.iter().all(Vec::is_empty) {
            return Err(CoreError::InvalidInput(format!(
                "photo folder {}: no image named wall*, floor*, ceiling* or object* (.png, .jpg)",
                dir.display()
            )));
        }
        let [walls, floor, ceiling, objects] = classes;
        Ok(Self { walls, floor: floor.into_iter().next(), ceiling: ceiling.into_iter().next(), objects, ..Default::default() })
    }

    /// Whether no surface carries an image.
    pub fn is_empty(&self) -> bool {
        self.walls.is_empty() && self.floor.is_none() && self.ceiling.is_none() && self.objects.is_empty()
    }

    /// Checks the sizes (the images are read by [`Self::load`]).
    pub(super) fn check(&self) -> Result<(), String> {
        if !(self.texel_m > 0.0 && self.texel_m.is_finite()) {
            return Err(format!("photo texel = {} m: must be positive and finite", self.texel_m));
        }
        if let Some(w) = self.wall_width_m
            && !(w > 0.0 && w.is_finite())
        {
            return Err(format!("wall_image_width = {w}: must be positive and finite (metres)"));
        }
        Ok(())
    }

    /// Reads every image.
    pub(super) fn load(&self) -> Result<ScenePhotos, CoreError> {
        let read = |path: &PathBuf, width_m: Option<f64>| Photo::read(path, width_m, self.texel_m);
        Ok(ScenePhotos {
            walls: self.walls.iter().map(|p| read(p, self.wall_width_m)).collect::<Result<_, _>>()?,
            floor: self.floor.as_ref().map(|p| read(p, None)).transpose()?,
            ceiling: self.ceiling.as_ref().map(|p| read(p, None)).transpose()?,
            objects: self.objects.iter().map(|p| read(p, None)).collect::<Result<_, _>>()?,
        })
    }
}

/// Which surface a ray hit, for the choice of its photograph.
#[derive(Debug, Clone, Copy)]
pub(super) enum Surface {
    Floor,
    Ceiling,
    /// Wall `0..4` ([`SurfacePhotos::walls`]' order).
    Wall(usize),
    /// Object `0..12`.
    Object(usize),
}

impl Surface {
    /// The wall a room hit lies on, from its inward normal.
    pub(super) fn wall(normal: DVec3) -> Self {
        Surface::Wall(if normal.x > 0.5 {
            0
        } else if normal.x < -0.5 {
            1
        } else if normal.y > 0.5 {
            2
        } else {
            3
        })
    }
}

/// The loaded images of a scene.
#[derive(Debug, Clone, Default)]
pub(super) struct ScenePhotos {
    walls: Vec<Photo>,
    floor: Option<Photo>,
    ceiling: Option<Photo>,
    objects: Vec<Photo>,
}

impl ScenePhotos {
    /// The albedo the photograph of `surface` gives at `p` (normal `n`), or `None` where that
    /// surface has no photograph.
    pub(super) fn albedo(&self, surface: Surface, p: DVec3, n: DVec3) -> Option<DVec3> {
        // Image `k mod n` of a class, none of an empty one.
        fn pick(list: &[Photo], k: usize) -> Option<&Photo> {
            list.get(k % list.len().max(1))
        }
        let (photo, offset) = match surface {
            Surface::Floor => (self.floor.as_ref()?, 0.0),
            Surface::Ceiling => (self.ceiling.as_ref()?, 0.0),
            Surface::Wall(k) => (pick(&self.walls, k)?, 0.0),
            // Objects sharing an image start at different places of it.
            Surface::Object(k) => (pick(&self.objects, k)?, OBJECT_OFFSET * k as f64),
        };
        let (s, t) = surface_coordinates(p, n);
        Some(photo.sample(s + offset * photo.width_m, t + offset * photo.height_m))
    }
}

/// Shift of object `k`'s texture coordinates, in tiles per object index (irrational, so no two
/// objects start at the same place of an image).
const OBJECT_OFFSET: f64 = 0.381_966;

/// Planar texture coordinates in metres: along the two world axes other than the one the
/// normal is closest to, oriented so that an image reads upright and unmirrored from the
/// room's inside on the walls (`(along, z)`) and from above on horizontal faces (`(x, y)`).
pub(super) fn surface_coordinates(p: DVec3, n: DVec3) -> (f64, f64) {
    let a = n.abs();
    if a.z >= a.x && a.z >= a.y {
        (p.x, p.y)
    } else if a.x >= a.y {
        (p.y * n.x.signum(), p.z)
    } else {
        (-p.x * n.y.signum(), p.z)
    }
}

/// One image tiled over a surface.
#[derive(Debug, Clone)]
struct Photo {
    image: Arc<RgbImage>,
    width_m: f64,
    height_m: f64,
}

impl Photo {
    fn read(path: &Path, width_m: Option<f64>, texel_m: f64) -> Result<Self, CoreError> {
        let image = RgbImage::read(path)?;
        if image.width() < 2 || image.height() < 2 {
            return Err(CoreError::InvalidInput(format!(
                "photo {} is {}x{}: at least 2x2 pixels are needed",
                path.display(),
                image.width(),
                image.height()
            )));
        }
        let width_m = width_m.unwrap_or(image.width() as f64 * texel_m);
        let height_m = width_m * image.height() as f64 / image.width() as f64;
        Ok(Self { image: Arc::new(image), width_m, height_m })
    }

    /// Bilinear ([`RgbImage::sample_bilinear`], clamped within a tile, so a tile's border
    /// pixels meet the next tile's without blending); `(s, t)` in metres, `t` up the image.
    fn sample(&self, s: f64, t: f64) -> DVec3 {
        let (w, h) = (self.image.width() as f64, self.image.height() as f64);
        let x = (s / self.width_m).rem_euclid(1.0) * w - 0.5;
        // Image rows go down, the surface's t up.
        let y = (1.0 - (t / self.height_m).rem_euclid(1.0)) * h - 0.5;
        let [r, g, b] = self.image.sample_bilinear(x as f32, y as f32);
        DVec3::new(r as f64, g as f64, b as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coordinates_follow_the_face() {
        // The wall at x = -3 (inward normal +x): along = y.
        assert_eq!(surface_coordinates(DVec3::new(-3.0, 0.7, 1.2), DVec3::X), (0.7, 1.2));
        // The opposite wall reads mirrored in y so the image is not mirrored from inside.
        assert_eq!(surface_coordinates(DVec3::new(3.0, 0.7, 1.2), -DVec3::X), (-0.7, 1.2));
        assert_eq!(surface_coordinates(DVec3::new(0.4, -2.5, 1.2), DVec3::Y), (-0.4, 1.2));
        assert_eq!(surface_coordinates(DVec3::new(0.4, 0.3, 0.0), DVec3::Z), (0.4, 0.3));
        // A tilted normal picks its largest component.
        assert_eq!(surface_coordinates(DVec3::new(0.4, 0.3, 0.2), DVec3::new(0.6, 0.3, 0.5)), (0.3, 0.2));
    }

    #[test]
    fn walls_are_numbered_by_their_normal() {
        let k = |n: DVec3| match Surface::wall(n) {
            Surface::Wall(k) => k,
            _ => usize::MAX,
        };
        assert_eq!([k(DVec3::X), k(-DVec3::X), k(DVec3::Y), k(-DVec3::Y)], [0, 1, 2, 3]);
    }

    #[test]
    fn a_folder_is_read_by_prefix() {
        let dir = tempfile::tempdir().unwrap();
        let img = RgbImage::new(4, 4);
        for name in ["wall-b.png", "wall-a.png", "floor.png", "object-1.png", "notes.png"] {
            img.write(&dir.path().join(name)).unwrap();
        }
        std::fs::write(dir.path().join("wall.txt"), "not an image").unwrap();
        let photos = SurfacePhotos::from_dir(dir.path()).unwrap();
        assert_eq!(photos.walls, vec![dir.path().join("wall-a.png"), dir.path().join("wall-b.png")]);
        assert_eq!(photos.floor, Some(dir.path().join("floor.png")));
        assert_eq!(photos.ceiling, None);
        assert_eq!(photos.objects, vec![dir.path().join("object-1.png")]);
        let empty = tempfile::tempdir().unwrap();
        let err = SurfacePhotos::from_dir(empty.path()).unwrap_err().to_string();
        assert!(err.contains("wall*"), "{err}");
    }

    #[test]
    fn the_tile_size_follows_the_texel() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.png");
        RgbImage::new(100, 50).write(&path).unwrap();
        let p = Photo::read(&path, None, 0.004).unwrap();
        assert!((p.width_m - 0.4).abs() < 1e-12 && (p.height_m - 0.2).abs() < 1e-12);
        let p = Photo::read(&path, Some(1.5), 0.004).unwrap();
        assert!((p.width_m - 1.5).abs() < 1e-12 && (p.height_m - 0.75).abs() < 1e-12);
    }
}
