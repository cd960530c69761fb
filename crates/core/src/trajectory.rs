//! Timestamped trajectories and the TUM text format
//! (`timestamp tx ty tz qx qy qz qw`, camera pose in the world: `world_from_camera`).

use crate::{CoreError, Se3, So3};
use glam::{DQuat, DVec3};
use std::fmt::Write as _;
use std::path::Path;

/// A trajectory of `world_from_camera` poses with increasing timestamps (seconds).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trajectory {
    /// Timestamps, seconds.
    pub stamps: Vec<f64>,
    /// Camera poses in the world (`world_from_camera`).
    pub poses: Vec<Se3>,
}

impl Trajectory {
    /// Number of poses.
    pub fn len(&self) -> usize {
        self.stamps.len()
    }
    /// Whether it has no pose.
    pub fn is_empty(&self) -> bool {
        self.stamps.is_empty()
    }
    /// Appends a pose.
    pub fn push(&mut self, stamp: f64, world_from_camera: Se3) {
        self.stamps.push(stamp);
        self.poses.push(world_from_camera);
    }

    /// Parses TUM text: `#` comments and blank lines skipped; 8 numbers a line. Errors name the
    /// line; non-finite values and zero quaternions are errors.
    pub fn parse_tum(text: &str, path: &Path) -> Result<Self, CoreError> {
        let mut traj = Trajectory::default();
        for (i, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let vals = parse_numbers(line, path, i + 1)?;
            if vals.len() != 8 {
                return Err(CoreError::parse(path, i + 1, format!("expected 8 numbers, found {}", vals.len())));
            }
            let q = DQuat::from_xyzw(vals[4], vals[5], vals[6], vals[7]);
            let rotation = So3::from_quat(q)
                .ok_or_else(|| CoreError::parse(path, i + 1, "zero quaternion"))?;
            for (axis, v) in ["x", "y", "z"].iter().zip(&vals[1..4]) {
                if !(v.abs() <= crate::io::MAX_POSITION_M) {
                    return Err(CoreError::parse(
                        path,
                        i + 1,
                        format!("t{axis} = {v:e}: beyond {:e} m (a trajectory's squared errors would overflow)", crate::io::MAX_POSITION_M),
                    ));
                }
            }
            if traj.stamps.last().is_some_and(|&last| vals[0] <= last) {
                return Err(CoreError::parse(path, i + 1, "timestamps must increase"));
            }
            traj.push(vals[0], Se3::new(rotation, DVec3::new(vals[1], vals[2], vals[3])));
        }
        Ok(traj)
    }

    /// Reads a TUM trajectory file.
    pub fn read_tum(path: &Path) -> Result<Self, CoreError> {
        let text = crate::io::read_text(path, crate::io::FileKind::List)?;
        Self::parse_tum(&text, path)
    }

    /// Formats as TUM text, each number in its shortest form that reads back exactly.
    pub fn to_tum(&self) -> String {
        let mut s = String::with_capacity(self.len() * 100);
        for (t, p) in self.stamps.iter().zip(&self.poses) {
            let q = p.rotation.quat();
            let tr = p.translation;
            let _ = writeln!(s, "{t} {} {} {} {} {} {} {}", tr.x, tr.y, tr.z, q.x, q.y, q.z, q.w);
        }
        s
    }

    /// Writes a TUM trajectory file, atomically (see [`crate::io::write_atomically`]).
    pub fn write_tum(&self, path: &Path) -> Result<(), CoreError> {
        crate::io::write_bytes_atomically(path, self.to_tum().as_bytes())
    }

    /// The pose at time `t`: linear in translation, slerp in rotation between the bracketing
    /// poses; `None` outside `[first, last]` (with `tolerance` seconds of slack at either end,
    /// where the end pose is returned).
    pub fn interpolate(&self, t: f64, tolerance: f64) -> Option<Se3> {
        let n = self.stamps.len();
        if n == 0 || !t.is_finite() {
            return None;
        }
        if t <= self.stamps[0] {
            return (self.stamps[0] - t <= tolerance).then_some(self.poses[0]);
        }
        if t >= self.stamps[n - 1] {
            return (t - self.stamps[n - 1] <= tolerance).then_some(self.poses[n - 1]);
        }
        let j = self.stamps.partition_point(|&s| s <= t);
        let (t0, t1) = (self.stamps[j - 1], self.stamps[j]);
        if t == t0 {
            return Some(self.poses[j - 1]);
        }
        let a = (t - t0) / (t1 - t0);
        Some(interpolate_pose(&self.poses[j - 1], &self.poses[j], a))
    }
}

/// Pose between `a` (at 0) and `b` (at 1): lerp translation, slerp rotation.
pub fn interpolate_pose(a: &Se3, b: &Se3, s: f64) -> Se3 {
    let q = a.rotation.quat().slerp(b.rotation.quat(), s);
    Se3::new(
        So3::from_quat(q).unwrap_or(a.rotation),
        a.translation.lerp(b.translation, s),
    )
}

/// Parses whitespace-separated finite numbers; errors name the line.
pub(crate) fn parse_numbers(line: &str, path: &Path, line_no: usize) -> Result<Vec<f64>, CoreError> {
    line.split_whitespace()
        .map(|tok| {
            let v: f64 = tok
                .parse()
                .map_err(|_| CoreError::parse(path, line_no, format!("'{tok}' is not a number")))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(CoreError::parse(path, line_no, format!("'{tok}' is not finite")))
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tum_roundtrip_and_errors() {
        let p = Path::new("gt.txt");
        let text = "# comment\n1.0 1 2 3 0 0 0 1\n2.0 2 2 3 0 0 0.7071067811865476 0.7071067811865476\n";
        let t = Trajectory::parse_tum(text, p).unwrap();
        assert_eq!(t.len(), 2);
        let back = Trajectory::parse_tum(&t.to_tum(), p).unwrap();
        assert!((back.poses[1].translation - t.poses[1].translation).length() < 1e-9);
        let mid = t.interpolate(1.5, 0.0).unwrap();
        assert!((mid.translation.x - 1.5).abs() < 1e-12);
        assert!((mid.rotation.log().z - std::f64::consts::FRAC_PI_4).abs() < 1e-9);
        assert!(t.interpolate(2.5, 0.0).is_none());

        let err = Trajectory::parse_tum("1.0 1 2 3 0 0 0 1\n2.0 nan 2 3 0 0 0 1\n", p).unwrap_err();
        assert!(err.to_string().starts_with("gt.txt:2:"), "{err}");
        let err = Trajectory::parse_tum("1.0 1 2 3 0 0 0\n", p).unwrap_err();
        assert!(err.to_string().contains("gt.txt:1"), "{err}");
        let err = Trajectory::parse_tum("1.0 1 2 3 0 0 0 0\n", p).unwrap_err();
        assert!(err.to_string().contains("zero quaternion"), "{err}");
        // Finite, but its squared error is not: refused, naming the line and the value.
        let err = Trajectory::parse_tum("1.0 1 2 3 0 0 0 1\n2.0 1e308 2 3 0 0 0 1\n", p).unwrap_err().to_string();
        assert!(err.starts_with("gt.txt:2:") && err.contains("tx = 1e308"), "{err}");
        assert!(Trajectory::parse_tum("1.0 -1e9 2 3 0 0 0 1\n", p).is_ok());
    }
}
