//! Place recognition on keyframes (loop closure's first stage): a global descriptor pooled from
//! the feature map the motion filter already computes, and an index that proposes revisits.
//!
//! The descriptor has two halves of equal weight, each zero-mean and of unit norm, so that
//! [`PlaceDescriptor::similarity`] is a cosine: the mean magnitude of each feature channel over
//! the cells of a coarse grid of regions ([`PLACE_GRID`]: where in the view which kind of local
//! structure lies; magnitudes, because the weight-free features are zero-mean per cell and
//! their signed means over a region cancel), and the image's mean colour over a finer grid
//! ([`PLACE_COLOUR_GRID`], a "tiny image" as SeqSLAM's; the features alone confused a view with
//! the one across the room on the synthetic loop). Candidates are only proposed: a loop is a
//! loop once geometry verifies it.

use crate::FeatureMap;
use motiongs_core::RgbImage;

/// Regions across and down the feature map.
pub const PLACE_GRID: (usize, usize) = (4, 3);
/// Regions across and down the image for the colour half.
pub const PLACE_COLOUR_GRID: (usize, usize) = (8, 6);

/// A keyframe's global descriptor.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaceDescriptor {
    values: Vec<f32>,
}

impl PlaceDescriptor {
    /// The descriptor of a keyframe: its feature map (as the motion filter computed it) and its
    /// image. Grids larger than the map or the image pool what they have (a region with no
    /// cell or pixel contributes zeros).
    pub fn new(map: &FeatureMap, image: &RgbImage) -> Self {
        let mut values = pooled_features(map);
        let colour = pooled_colour(image);
        normalise(&mut values);
        let mut colour = colour;
        normalise(&mut colour);
        values.extend(colour);
        values.iter_mut().for_each(|v| *v *= std::f32::consts::FRAC_1_SQRT_2);
        Self { values }
    }

    /// Cosine similarity in `[-1, 1]` (0 against a descriptor of another length).
    pub fn similarity(&self, other: &PlaceDescriptor) -> f32 {
        if self.values.len() != other.values.len() {
            return 0.0;
        }
        self.values.iter().zip(&other.values).map(|(a, b)| a * b).sum()
    }
}

/// Zero mean, unit norm (a constant vector becomes zeros).
fn normalise(values: &mut [f32]) {
    let mean = values.iter().sum::<f32>() / values.len().max(1) as f32;
    values.iter_mut().for_each(|v| *v -= mean);
    let norm = values.iter().map(|v| v * v).sum::<f32>().sqrt();
    if norm > 0.0 {
        values.iter_mut().for_each(|v| *v /= norm);
    }
}

/// Mean RGB over [`PLACE_COLOUR_GRID`] regions of the image.
fn pooled_colour(image: &RgbImage) -> Vec<f32> {
    let (gx, gy) = PLACE_COLOUR_GRID;
    let (w, h) = (image.width() as usize, image.height() as usize);
    let mut values = vec![0.0f32; gx * gy * 3];
    for ry in 0..gy {
        let (y0, y1) = (ry * h / gy, (ry + 1) * h / gy);
        for rx in 0..gx {
            let (x0, x1) = (rx * w / gx, (rx + 1) * w / gx);
            let region = &mut values[(ry * gx + rx) * 3..(ry * gx + rx + 1) * 3];
            for y in y0..y1 {
                for x in x0..x1 {
                    let p = image.get(x as u32, y as u32);
                    for (acc, v) in region.iter_mut().zip(p) {
                        *acc += v;
                    }
                }
            }
            let n = (y1 - y0) * (x1 - x0);
            if n > 0 {
                region.iter_mut().for_each(|v| *v /= n as f32);
            }
        }
    }
    values
}

/// Mean magnitude of each channel over [`PLACE_GRID`] regions of the feature map.
fn pooled_features(map: &FeatureMap) -> Vec<f32> {
    let (gx, gy) = PLACE_GRID;
    let d = map.dim;
    let mut values = vec![0.0f32; gx * gy * d];
    for ry in 0..gy {
        let (y0, y1) = (ry * map.height / gy, (ry + 1) * map.height / gy);
        for rx in 0..gx {
            let (x0, x1) = (rx * map.width / gx, (rx + 1) * map.width / gx);
            let region = &mut values[(ry * gx + rx) * d..(ry * gx + rx + 1) * d];
            let cells = (y1 - y0) * (x1 - x0);
            for y in y0..y1 {
                for x in x0..x1 {
                    let cell = &map.data[(y * map.width + x) * d..(y * map.width + x + 1) * d];
                    for (acc, v) in region.iter_mut().zip(cell) {
                        *acc += v.abs();
                    }
                }
            }
            if cells > 0 {
                region.iter_mut().for_each(|v| *v /= cells as f32);
            }
        }
    }
    values
}

/// A proposed revisit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaceCandidate {
    /// The earlier keyframe's id (as given to [`PlaceIndex::add`]).
    pub keyframe: usize,
    /// Its frame index.
    pub frame: usize,
    /// Cosine similarity of the descriptors.
    pub similarity: f32,
}

/// Options of [`PlaceIndex::candidates`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaceQuery {
    /// Only keyframes at least this many frames before the query (recent keyframes are
    /// neighbours, not revisits).
    pub min_frame_gap: usize,
    /// Only candidates at least this similar.
    pub min_similarity: f32,
    /// At most this many, the most similar first.
    pub max_candidates: usize,
}

/// The descriptors of the keyframes so far.
#[derive(Debug, Clone, Default)]
pub struct PlaceIndex {
    entries: Vec<(usize, usize, PlaceDescriptor)>,
}

impl PlaceIndex {
    /// An empty index.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds keyframe `keyframe` of frame `frame`.
    pub fn add(&mut self, keyframe: usize, frame: usize, descriptor: PlaceDescriptor) {
        self.entries.push((keyframe, frame, descriptor));
    }

    /// Keyframes in the index.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether the index is empty.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The revisit candidates of a query descriptor from frame `frame`, most similar first (ties
    /// by the earlier keyframe).
    pub fn candidates(&self, query: &PlaceDescriptor, frame: usize, q: &PlaceQuery) -> Vec<PlaceCandidate> {
        let mut found: Vec<PlaceCandidate> = self
            .entries
            .iter()
            .filter(|(_, f, _)| frame >= f + q.min_frame_gap)
            .map(|(k, f, d)| PlaceCandidate { keyframe: *k, frame: *f, similarity: query.similarity(d) })
            .filter(|c| c.similarity >= q.min_similarity)
            .collect();
        found.sort_by(|a, b| b.similarity.total_cmp(&a.similarity).then(a.keyframe.cmp(&b.keyframe)));
        found.truncate(q.max_candidates);
        found
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{FeatureNet, GradientFeatures};
    use motiongs_core::{CameraPath, LOOP_LAP_SECONDS, SyntheticConfig};

    #[test]
    fn a_revisit_is_more_similar_than_other_places() {
        let cfg = SyntheticConfig { width: 160, height: 120, frames: 460, path: CameraPath::Loop, ..Default::default() };
        let lap = (LOOP_LAP_SECONDS * cfg.fps).round() as usize;
        let seq = cfg.generate().unwrap();
        let mut net = GradientFeatures::default();
        let mut map = FeatureMap::default();
        let descriptors: Vec<PlaceDescriptor> = seq
            .frames
            .iter()
            .map(|f| {
                net.extract(&f.rgb, &mut map).unwrap();
                PlaceDescriptor::new(&map, &f.rgb)
            })
            .collect();
        let mut failures = Vec::new();
        for i in (0..160).step_by(20) {
            let revisit = descriptors[i + lap].similarity(&descriptors[i]);
            for other in [i + lap / 4, i + lap / 2, i + 3 * lap / 4] {
                let s = descriptors[i + lap].similarity(&descriptors[other]);
                if !(revisit > s) {
                    failures.push(format!("frame {}: revisit of {i} {revisit:.3}, frame {other} {s:.3}", i + lap));
                }
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");

        // The index: keyframes every 10 frames of the first lap; a query from the second lap
        // finds its own place first, and nothing within the gap.
        let mut index = PlaceIndex::new();
        for (k, f) in (0..lap).step_by(10).enumerate() {
            index.add(k, f, descriptors[f].clone());
        }
        let q = PlaceQuery { min_frame_gap: 100, min_similarity: -1.0, max_candidates: 3 };
        for i in [lap + 40, lap + 150] {
            let found = index.candidates(&descriptors[i], i, &q);
            let best = found.first().expect("a candidate");
            assert!((best.frame as isize - (i - lap) as isize).abs() <= 10, "frame {i}: best {best:?}");
        }
        let early = index.candidates(&descriptors[50], 50, &q);
        assert!(early.is_empty(), "{early:?}");
    }

    #[test]
    fn the_descriptor_is_a_cosine() {
        let map = FeatureMap { width: 8, height: 6, dim: 4, data: (0..8 * 6 * 4).map(|i| ((i * 37) % 11) as f32 - 5.0).collect() };
        let mut image = RgbImage::new(64, 48);
        for y in 0..48 {
            for x in 0..64 {
                image.set(x, y, [x as f32 / 64.0, y as f32 / 48.0, 0.5]);
            }
        }
        let d = PlaceDescriptor::new(&map, &image);
        assert!((d.similarity(&d) - 1.0).abs() < 1e-5);
        // Scaling the features and brightening the image do not change it.
        let scaled = FeatureMap { data: map.data.iter().map(|v| 3.0 * v).collect(), ..map.clone() };
        let mut brighter = image.clone();
        brighter.data_mut().iter_mut().for_each(|v| *v += 0.1);
        assert!((PlaceDescriptor::new(&scaled, &brighter).similarity(&d) - 1.0).abs() < 1e-5);
        // Moving structure between regions does; so does another colour layout.
        let mut moved = map.clone();
        moved.data.rotate_left(4 * 8 * 3);
        assert!(PlaceDescriptor::new(&moved, &image).similarity(&d) < 0.99);
        let mut flipped = image.clone();
        for y in 0..48 {
            for x in 0..64 {
                flipped.set(x, y, [1.0 - x as f32 / 64.0, y as f32 / 48.0, 0.5]);
            }
        }
        assert!(PlaceDescriptor::new(&map, &flipped).similarity(&d) < 0.9);
    }
}
