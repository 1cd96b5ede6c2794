//! VO points: reading them, and rasterising them into the sparse disparity
//! SD at half network resolution.

use glam::{Vec3, Vec4};

pub use vopyd_ipc::frame::{Intrinsics, PointsFrame};

/// A points file line that is not `x y z`.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("{origin}:{line}: {reason}")]
pub struct PointsError {
    /// File or stream name.
    pub origin: String,
    /// 1-based line number.
    pub line: usize,
    /// What is wrong with it.
    pub reason: String,
}

/// Parses a points file: one `x y z` per line, separated by spaces or commas;
/// `#` starts a comment, blank lines are skipped.
pub fn parse_points(text: &str, origin: &str) -> Result<Vec<Vec3>, PointsError> {
    let mut points = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let content = raw.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let error = |reason: String| PointsError {
            origin: origin.to_string(),
            line: i + 1,
            reason,
        };
        let fields: Vec<&str> = content
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|f| !f.is_empty())
            .collect();
        if fields.len() != 3 {
            return Err(error(format!(
                "expected three numbers `x y z`, found {} fields in {content:?}",
                fields.len()
            )));
        }
        let mut xyz = [0.0f32; 3];
        for (v, f) in xyz.iter_mut().zip(&fields) {
            *v = f
                .parse()
                .map_err(|_| error(format!("{f:?} is not a number")))?;
        }
        points.push(Vec3::from(xyz));
    }
    Ok(points)
}

/// The nearest depth a VO point may have, metres (1 mm). Nearer, `B·f/z`
/// overflows f32 or dwarfs every other disparity of the frame.
pub const MIN_DEPTH_M: f32 = 1e-3;

/// What happened to the points of one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RasterStats {
    /// Points that landed in the grid (several may share a cell).
    pub used: u32,
    /// Points with a NaN or infinite coordinate, or whose disparity overflows.
    pub non_finite: u32,
    /// Points at or behind the camera (z ≤ 0).
    pub behind: u32,
    /// Points in front of the camera but nearer than [`MIN_DEPTH_M`]: their
    /// disparity would be huge or infinite and spread through the map.
    pub too_near: u32,
    /// Points that project outside the grid.
    pub outside: u32,
    /// Cells that hold a value.
    pub cells: u32,
}

impl RasterStats {
    /// All dropped points.
    pub fn rejected(&self) -> u32 {
        self.non_finite + self.behind + self.too_near + self.outside
    }
}

/// Rasterises points into SD, `grid_h × grid_w` (H/2 × W/2), for a camera
/// frame of `cam_w × cam_h` pixels: cell `j = ⌊(u + ½)·grid_w/cam_w⌋`,
/// `i = ⌊(v + ½)·grid_h/cam_h⌋`, value `B·(fx/cam_w)/z`; the nearest point
/// of a cell wins. Returns the grid and what was dropped.
#[allow(clippy::too_many_arguments)]
pub fn rasterize(
    points: &[Vec3],
    frame: PointsFrame,
    k: &Intrinsics,
    cam_w: usize,
    cam_h: usize,
    grid_h: usize,
    grid_w: usize,
    baseline_m: f32,
    grid: &mut Vec<f32>,
) -> RasterStats {
    grid.clear();
    grid.resize(grid_h * grid_w, 0.0);
    let mut stats = RasterStats::default();
    let scale = baseline_m * k.fx / cam_w as f32;
    let sx = grid_w as f32 / cam_w as f32;
    let sy = grid_h as f32 / cam_h as f32;
    for &p in points {
        if !p.is_finite() {
            stats.non_finite += 1;
            continue;
        }
        let c = match frame {
            PointsFrame::Camera => p,
            PointsFrame::World(t_cw) => (t_cw * Vec4::new(p.x, p.y, p.z, 1.0)).truncate(),
        };
        if !c.is_finite() {
            stats.non_finite += 1;
            continue;
        }
        if c.z <= 0.0 {
            stats.behind += 1;
            continue;
        }
        if c.z < MIN_DEPTH_M {
            stats.too_near += 1;
            continue;
        }
        let u = k.fx * c.x / c.z + k.cx;
        let v = k.fy * c.y / c.z + k.cy;
        let j = ((u + 0.5) * sx).floor();
        let i = ((v + 0.5) * sy).floor();
        if !(j >= 0.0 && i >= 0.0 && j < grid_w as f32 && i < grid_h as f32) {
            stats.outside += 1;
            continue;
        }
        let d = scale / c.z;
        // Finite inputs can still overflow here (an fx near f32::MAX).
        if !d.is_finite() {
            stats.non_finite += 1;
            continue;
        }
        stats.used += 1;
        let cell = &mut grid[i as usize * grid_w + j as usize];
        if *cell == 0.0 {
            stats.cells += 1;
        }
        if d > *cell {
            *cell = d;
        }
    }
    stats
}
