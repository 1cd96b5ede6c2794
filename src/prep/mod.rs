//! Preprocessing: a camera frame becomes the network's image tensor, and VO
//! points become the sparse disparity (see [`points`]).

pub mod points;

pub use points::{
    parse_points, rasterize, Intrinsics, PointsError, PointsFrame, RasterStats, MIN_DEPTH_M,
};
// The frame types belong to the IPC boundary (the client crate needs them
// without the engines); the pipeline uses them from here as before.
pub use vopyd_ipc::frame::{FrameError, FrameView, PixelFormat};

use crate::model::Shape;
use rayon::prelude::*;

/// One output sample of a separable resampling: input indices and weights.
#[derive(Clone, Debug, PartialEq)]
pub struct Taps {
    /// First input index.
    pub start: usize,
    /// Weights of inputs `start..start + weights.len()`; they sum to 1.
    pub weights: Vec<f32>,
}

/// Resampling weights along one axis from `input` to `output` samples:
/// area averaging when shrinking (OpenCV INTER_AREA: each output is the mean
/// of the input interval it covers, partial pixels weighted by coverage),
/// bilinear with half-pixel centres and edge clamp when enlarging.
pub fn resample_taps(input: usize, output: usize) -> Vec<Taps> {
    let scale = input as f64 / output as f64;
    (0..output)
        .map(|o| {
            if input >= output {
                let lo = o as f64 * scale;
                let hi = lo + scale;
                let start = lo.floor() as usize;
                let end = (hi.ceil() as usize).min(input);
                let weights = (start..end)
                    .map(|i| {
                        let overlap = (hi.min(i as f64 + 1.0) - lo.max(i as f64)).max(0.0);
                        (overlap / scale) as f32
                    })
                    .collect();
                Taps { start, weights }
            } else {
                let src = ((o as f64 + 0.5) * scale - 0.5).max(0.0);
                let i0 = (src.floor() as usize).min(input - 1);
                let f = (src - i0 as f64) as f32;
                if i0 + 1 < input && f > 0.0 {
                    Taps {
                        start: i0,
                        weights: vec![1.0 - f, f],
                    }
                } else {
                    Taps {
                        start: i0,
                        weights: vec![1.0],
                    }
                }
            }
        })
        .collect()
}

/// Converts a frame to the network's `3 × H × W` RGB tensor in [0, 1]:
/// separable resampling ([`resample_taps`]) horizontally, then vertically.
pub fn frame_to_tensor(frame: &FrameView<'_>, shape: Shape) -> Vec<f32> {
    let mut out = Vec::new();
    FrameResizer::default().run(frame, shape, &mut out);
    out
}

/// [`frame_to_tensor`] with its taps and row buffer kept between frames of
/// one size, so that a stream of frames resizes without allocating (the
/// taps alone are a `Vec` per output row and column).
#[derive(Debug, Default)]
pub struct FrameResizer {
    /// (frame width, frame height, shape) the taps are for.
    key: Option<(usize, usize, Shape)>,
    tx: Vec<Taps>,
    ty: Vec<Taps>,
    rows: Vec<f32>,
}

impl FrameResizer {
    /// Writes [`frame_to_tensor`] of `frame` into `out` (resized to fit).
    pub fn run(&mut self, frame: &FrameView<'_>, shape: Shape, out: &mut Vec<f32>) {
        let (h, w) = (shape.height(), shape.width());
        let key = (frame.width(), frame.height(), shape);
        if self.key != Some(key) {
            self.tx = resample_taps(frame.width(), w);
            self.ty = resample_taps(frame.height(), h);
            self.key = Some(key);
        }
        let (tx, ty) = (&self.tx, &self.ty);
        // Horizontal pass per input row: [row][channel][x].
        self.rows.resize(frame.height() * 3 * w, 0.0);
        self.rows
            .par_chunks_mut(3 * w)
            .enumerate()
            .for_each(|(y, dst)| {
                for (x, taps) in tx.iter().enumerate() {
                    let mut acc = [0.0f32; 3];
                    for (i, &wt) in taps.weights.iter().enumerate() {
                        let px = frame.rgb(taps.start + i, y);
                        for c in 0..3 {
                            acc[c] += wt * px[c] as f32;
                        }
                    }
                    for c in 0..3 {
                        dst[c * w + x] = acc[c];
                    }
                }
            });
        let rows = &self.rows;
        out.clear();
        out.resize(3 * h * w, 0.0);
        // Output rows in channel-major order: row r is channel r / h, line r % h.
        out.par_chunks_mut(w).enumerate().for_each(|(r, dst)| {
            let (c, taps) = (r / h, &ty[r % h]);
            for (i, &wt) in taps.weights.iter().enumerate() {
                let src = &rows[(taps.start + i) * 3 * w + c * w..][..w];
                for (d, s) in dst.iter_mut().zip(src) {
                    *d += wt * s;
                }
            }
            dst.iter_mut().for_each(|v| *v /= 255.0);
        });
    }
}
