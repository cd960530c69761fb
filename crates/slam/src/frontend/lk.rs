//! Pyramidal Lucas-Kanade corner tracking with a forward-backward check, and Shi-Tomasi corners
//! on a grid: the image motion the monocular bootstrap and the initial phase's check follow.

use motiongs_core::GrayImage;
use glam::DVec2;

/// Pyramid levels of the Lucas-Kanade tracker.
const LK_LEVELS: usize = 3;

/// Half-size of its window (pixels of each level).
const LK_RADIUS: i32 = 5;
const LK_SIDE: usize = 2 * LK_RADIUS as usize + 1;
/// Gauss-Newton iterations per level, and the step (pixels) that ends them.
const LK_ITERATIONS: usize = 12;
const LK_MIN_STEP: f32 = 0.01;
/// A track survives when the backward track returns within this many pixels.
pub(super) const FORWARD_BACKWARD_PX: f32 = 0.5;
/// Corner grid: about this many cells along the longer image side.
const CORNER_CELLS: usize = 40;
/// A corner's score must reach this fraction of the image's best.
const CORNER_QUALITY: f32 = 0.01;

/// A luminance pyramid of 2x2 means (Lucas-Kanade takes its gradients per window).
pub(super) struct Pyramid {
    /// Finest first.
    pub(super) levels: Vec<GrayImage>,
}

impl Pyramid {
    /// Levels down to 32 pixels, at most `LK_LEVELS`.
    pub(super) fn new(gray: GrayImage) -> Self {
        let mut levels = vec![gray];
        while levels.len() < LK_LEVELS && levels.last().is_some_and(|l| l.width() >= 32 && l.height() >= 32) {
            let next = levels.last().expect("non-empty").half();
            levels.push(next);
        }
        Self { levels }
    }
}

/// Tracks `p` (level-0 pixels) from `from` to `to`, starting at `guess`.
pub(super) fn lk_track(from: &Pyramid, to: &Pyramid, p: DVec2, guess: DVec2) -> Option<DVec2> {
    let top = from.levels.len().min(to.levels.len());
    let mut d = (guess - p).as_vec2() / (1 << (top - 1)) as f32;
    let side = LK_SIDE;
    let mut template = [0.0f32; LK_SIDE * LK_SIDE];
    let mut gx = [0.0f32; LK_SIDE * LK_SIDE];
    let mut gy = [0.0f32; LK_SIDE * LK_SIDE];
    for level in (0..top).rev() {
        let (a, b) = (&from.levels[level], &to.levels[level]);
        // The coarse levels sample at u / 2^level, not at the 2x2-mean pyramid's pixel centres
        // (u + 0.5) / 2^level - 0.5: the displacement found is the same in principle (template
        // and target shift alike), and the centred form measured worse on all three monocular
        // sequences it was tried on (BENCHMARKS.md, "Monocular").
        let scale = (1 << level) as f32;
        let c = p.as_vec2() / scale;
        // Template and its gradient (inverse compositional: the Hessian is fixed).
        let (mut h00, mut h01, mut h11) = (0.0f32, 0.0f32, 0.0f32);
        for dy in -LK_RADIUS..=LK_RADIUS {
            for dx in -LK_RADIUS..=LK_RADIUS {
                let (x, y) = (c.x + dx as f32, c.y + dy as f32);
                let k = ((dy + LK_RADIUS) as usize) * side + (dx + LK_RADIUS) as usize;
                let (v, l, r, u, dn) = (a.sample(x, y)?, a.sample(x - 1.0, y)?, a.sample(x + 1.0, y)?, a.sample(x, y - 1.0)?, a.sample(x, y + 1.0)?);
                template[k] = v;
                gx[k] = 0.5 * (r - l);
                gy[k] = 0.5 * (dn - u);
                h00 += gx[k] * gx[k];
                h01 += gx[k] * gy[k];
                h11 += gy[k] * gy[k];
            }
        }
        let det = h00 * h11 - h01 * h01;
        if !(det > 1e-9) {
            return None;
        }
        for _ in 0..LK_ITERATIONS {
            let (mut b0, mut b1) = (0.0f32, 0.0f32);
            for dy in -LK_RADIUS..=LK_RADIUS {
                for dx in -LK_RADIUS..=LK_RADIUS {
                    let k = ((dy + LK_RADIUS) as usize) * side + (dx + LK_RADIUS) as usize;
                    let e = b.sample(c.x + d.x + dx as f32, c.y + d.y + dy as f32)? - template[k];
                    b0 += gx[k] * e;
                    b1 += gy[k] * e;
                }
            }
            let step = glam::Vec2::new(h11 * b0 - h01 * b1, h00 * b1 - h01 * b0) / det;
            d -= step;
            if !(step.length() >= LK_MIN_STEP) {
                break;
            }
        }
        if level > 0 {
            d *= 2.0;
        }
    }
    let q = p + d.as_dvec2();
    q.is_finite().then_some(q)
}

/// Shi-Tomasi corners, the best one per grid cell.
pub(super) fn corners(gray: &GrayImage) -> Vec<DVec2> {
    let (w, h) = (gray.width() as usize, gray.height() as usize);
    let border = (LK_RADIUS as usize + 2) << (LK_LEVELS - 1);
    if w <= 2 * border || h <= 2 * border {
        return Vec::new();
    }
    let cell = (w.max(h) / CORNER_CELLS).max(4);
    let score = |x: usize, y: usize| -> f32 {
        let (mut a, mut b, mut c) = (0.0f32, 0.0f32, 0.0f32);
        for yy in y - 2..=y + 2 {
            for xx in x - 2..=x + 2 {
                let ix = 0.5 * (gray.at(xx + 1, yy) - gray.at(xx - 1, yy));
                let iy = 0.5 * (gray.at(xx, yy + 1) - gray.at(xx, yy - 1));
                a += ix * ix;
                b += ix * iy;
                c += iy * iy;
            }
        }
        // Smaller eigenvalue of [[a, b], [b, c]].
        0.5 * (a + c - ((a - c) * (a - c) + 4.0 * b * b).sqrt())
    };
    let mut best: Vec<(f32, DVec2)> = Vec::new();
    let mut y0 = border;
    while y0 < h - border {
        let mut x0 = border;
        while x0 < w - border {
            let mut top = (0.0f32, DVec2::ZERO);
            for y in y0..(y0 + cell).min(h - border) {
                for x in x0..(x0 + cell).min(w - border) {
                    let s = score(x, y);
                    if s > top.0 {
                        top = (s, DVec2::new(x as f64, y as f64));
                    }
                }
            }
            if top.0 > 0.0 {
                best.push(top);
            }
            x0 += cell;
        }
        y0 += cell;
    }
    let max = best.iter().map(|b| b.0).fold(0.0f32, f32::max);
    best.into_iter().filter(|b| b.0 >= CORNER_QUALITY * max).map(|b| b.1).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lucas_kanade_follows_a_shifted_image() {
        let (w, h) = (120usize, 90usize);
        let image = |shift: f64| {
            let data = (0..w * h)
                .map(|i| {
                    let (x, y) = ((i % w) as f64 - shift, (i / w) as f64 + 0.5 * shift);
                    (0.5 + 0.2 * (0.21 * x).sin() * (0.17 * y).cos() + 0.15 * (0.37 * x + 0.11 * y).sin()) as f32
                })
                .collect();
            GrayImage::from_vec(w as u32, h as u32, data).expect("sized")
        };
        let (a, b) = (Pyramid::new(image(0.0)), Pyramid::new(image(6.3)));
        let points = corners(&a.levels[0]);
        assert!(points.len() >= 10, "{} corners", points.len());
        let mut tracked = 0;
        for &p in &points {
            // Near the border a coarse level's window can leave the image: those are lost.
            let Some(q) = lk_track(&a, &b, p, p) else { continue };
            tracked += 1;
            let err = (q - p - DVec2::new(6.3, -3.15)).length();
            assert!(err < 0.2, "track of {p} off by {err} px");
        }
        assert!(tracked * 5 >= points.len() * 4, "{tracked} of {} tracked", points.len());
    }
}
