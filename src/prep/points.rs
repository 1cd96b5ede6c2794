//! VO points: reading them, and rasterising them into the sparse disparity
//! SD at half network resolution.

use glam::{Mat4, Vec3, Vec4};

/// Pinhole intrinsics of the camera that took the frame, in its own pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point x, pixels (pixel centres at integers).
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
}

impl Intrinsics {
    /// Parses `FX,FY,CX,CY`, requiring positive finite focal lengths.
    pub fn parse(text: &str) -> Result<Intrinsics, String> {
        let values: Vec<f32> = text
            .split(',')
            .map(|v| v.trim().parse::<f32>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("cannot read intrinsics {text:?}: write FX,FY,CX,CY in pixels, e.g. 721.5,721.5,609.6,172.9"))?;
        let [fx, fy, cx, cy] = values[..] else {
            return Err(format!(
                "intrinsics {text:?} need exactly four numbers FX,FY,CX,CY, found {}",
                values.len()
            ));
        };
        let k = Intrinsics { fx, fy, cx, cy };
        k.validate()?;
        Ok(k)
    }

    /// Checks for positive finite focal lengths and a finite principal point.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.fx.is_finite() && self.fx > 0.0 && self.fy.is_finite() && self.fy > 0.0) {
            return Err(format!(
                "focal lengths must be positive and finite, got fx={} fy={}",
                self.fx, self.fy
            ));
        }
        if !(self.cx.is_finite() && self.cy.is_finite()) {
            return Err(format!(
                "principal point must be finite, got cx={} cy={}",
                self.cx, self.cy
            ));
        }
        Ok(())
    }
}

/// The frame the points are expressed in.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PointsFrame {
    /// Camera frame: x right, y down, z forward, metres.
    Camera,
    /// World frame, with the 4×4 world-to-camera transform.
    World(Mat4),
}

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

/// What happened to the points of one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RasterStats {
    /// Points that landed in the grid (several may share a cell).
    pub used: u32,
    /// Points with a NaN or infinite coordinate.
    pub non_finite: u32,
    /// Points at or behind the camera (z ≤ 0).
    pub behind: u32,
    /// Points that project outside the grid.
    pub outside: u32,
    /// Cells that hold a value.
    pub cells: u32,
}

impl RasterStats {
    /// All dropped points.
    pub fn rejected(&self) -> u32 {
        self.non_finite + self.behind + self.outside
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
        let u = k.fx * c.x / c.z + k.cx;
        let v = k.fy * c.y / c.z + k.cy;
        let j = ((u + 0.5) * sx).floor();
        let i = ((v + 0.5) * sy).floor();
        if !(j >= 0.0 && i >= 0.0 && j < grid_w as f32 && i < grid_h as f32) {
            stats.outside += 1;
            continue;
        }
        stats.used += 1;
        let cell = &mut grid[i as usize * grid_w + j as usize];
        let d = scale / c.z;
        if *cell == 0.0 {
            stats.cells += 1;
        }
        if d > *cell {
            *cell = d;
        }
    }
    stats
}
