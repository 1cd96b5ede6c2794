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
/// separable resampling ([`resample_taps`]), vertically, then horizontally.
pub fn frame_to_tensor(frame: &FrameView<'_>, shape: Shape) -> Vec<f32> {
    let mut out = Vec::new();
    FrameResizer::default().run(frame, shape, &mut out);
    out
}

thread_local! {
    /// The resize's scratch, per worker.
    static SCRATCH: std::cell::RefCell<ResizeScratch> = std::cell::RefCell::default();
}

/// Output rows per parallel task of the resize: few enough that a 128-row
/// output still splits across workers.
const ROWS_PER_TASK: usize = 8;

/// One worker's rows in flight: the vertical sum of an output row's input
/// rows (still interleaved, one value per byte of a pixel) and its channels
/// split into lines for the horizontal pass.
#[derive(Default)]
struct ResizeScratch {
    sums: Vec<f32>,
    lines: Vec<f32>,
}

/// Outputs per group of [`resample_line`]: a wide vector register's floats.
/// Shapes are multiples of 64 wide, so groups never straddle the row's end.
const LANES: usize = 8;

/// `out[x] = Σ_t weights[t · w + x] · line[starts[x] + t]` for t < taps,
/// summed in tap order from zero. Outputs go in groups of [`LANES`], each
/// with its sums in registers: summed one output at a time, the chain of
/// dependent adds made the horizontal pass latency-bound (2–3 ms of a
/// KITTI frame, a tenth of a 128×256 frame on the CPU engine).
fn resample_line(line: &[f32], starts: &[usize], weights: &[f32], taps: usize, out: &mut [f32]) {
    let w = out.len();
    // A remainder would be left unwritten by the groups below.
    assert_eq!(
        w % LANES,
        0,
        "resize width {w} is not a multiple of {LANES}"
    );
    for (x0, group) in (0..w).step_by(LANES).zip(out.chunks_exact_mut(LANES)) {
        let at: &[usize; LANES] = starts[x0..x0 + LANES].try_into().expect("LANES starts");
        // Each output's input window, bounds-checked once here rather than per tap.
        let windows: [&[f32]; LANES] = std::array::from_fn(|k| &line[at[k]..][..taps]);
        let mut acc = [0.0f32; LANES];
        for t in 0..taps {
            let wt: &[f32; LANES] = weights[t * w + x0..][..LANES]
                .try_into()
                .expect("LANES weights");
            for k in 0..LANES {
                acc[k] += wt[k] * windows[k][t];
            }
        }
        group.copy_from_slice(&acc);
    }
}

/// `sums[i] += weight · row[i]`: one input row's share of an output row, on
/// the frame's bytes as they are (interleaved), so that it runs on whole
/// vectors whatever the pixel format.
fn accumulate_row(sums: &mut [f32], row: &[u8], weight: f32) {
    for (s, &b) in sums.iter_mut().zip(row) {
        *s += weight * f32::from(b);
    }
}

/// Splits a row of `BPP`-value pixels into f32 lines of `line_len`, as many
/// as `lines` holds (one for gray, whose channels are equal; else three),
/// line c from value `offsets[c]` of each pixel
/// ([`PixelFormat::rgb_offsets`]). The tail past the row stays as it is:
/// zeros.
fn split_channels<const BPP: usize>(
    row: &[f32],
    offsets: [usize; 3],
    line_len: usize,
    lines: &mut [f32],
) {
    let pixels = row.as_chunks::<BPP>().0;
    for (line, at) in lines.chunks_exact_mut(line_len).zip(offsets) {
        for (v, px) in line.iter_mut().zip(pixels) {
            *v = px[at];
        }
    }
}

/// [`frame_to_tensor`] with its taps and row buffer kept between frames of
/// one size, so that a stream of frames resizes without allocating (the
/// taps alone are a `Vec` per output row and column).
#[derive(Debug, Default)]
pub struct FrameResizer {
    /// (frame width, frame height, shape) the taps are for.
    key: Option<(usize, usize, Shape)>,
    ty: Vec<Taps>,
    /// The horizontal taps, padded with zero weights to `taps_x` each:
    /// output x reads `line[starts_x[x] + t]` with weight `weights_x[t * w + x]`.
    taps_x: usize,
    starts_x: Vec<usize>,
    weights_x: Vec<f32>,
}

impl FrameResizer {
    /// Writes [`frame_to_tensor`] of `frame` into `out` (resized to fit).
    pub fn run(&mut self, frame: &FrameView<'_>, shape: Shape, out: &mut Vec<f32>) {
        let (h, w) = (shape.height(), shape.width());
        let key = (frame.width(), frame.height(), shape);
        if self.key != Some(key) {
            let tx = resample_taps(frame.width(), w);
            self.taps_x = tx.iter().map(|t| t.weights.len()).max().unwrap_or(1);
            self.starts_x = tx.iter().map(|t| t.start).collect();
            self.weights_x = (0..self.taps_x)
                .flat_map(|t| {
                    tx.iter()
                        .map(move |x| x.weights.get(t).copied().unwrap_or(0.0))
                })
                .collect();
            self.ty = resample_taps(frame.height(), h);
            self.key = Some(key);
        }
        let (ty, taps_x) = (&self.ty, self.taps_x);
        let (starts_x, weights_x) = (&self.starts_x, &self.weights_x);
        let (format, fw) = (frame.format(), frame.width());
        let row_values = fw * format.bytes_per_pixel();
        let channels = if format == PixelFormat::Gray8 { 1 } else { 3 };
        // Each line gets `taps_x` zeros past its end, read with weight zero.
        let line_len = fw + taps_x;
        let offsets = format.rgb_offsets();
        out.clear();
        out.resize(3 * h * w, 0.0);
        let (red, rest) = out.split_at_mut(h * w);
        let (green, blue) = rest.split_at_mut(h * w);
        // Vertical first, on the frame's bytes, then horizontal on the one
        // summed row: the horizontal pass (a gather per tap and output) then
        // runs once per output row, not once per input row, and the vertical
        // one is a plain multiply-add over contiguous bytes. Resampling every
        // input row horizontally first took 1.9–3× as long for a KITTI
        // frame to 128×256 (docs/cpu.md). The 1/255 rides on the vertical weights.
        let band = ROWS_PER_TASK * w;
        red.par_chunks_mut(band)
            .zip(green.par_chunks_mut(band))
            .zip(blue.par_chunks_mut(band))
            .enumerate()
            .for_each(|(task, ((red, green), blue))| {
                SCRATCH.with_borrow_mut(|scratch| {
                    let ResizeScratch { sums, lines } = scratch;
                    sums.resize(row_values, 0.0);
                    lines.resize(channels * line_len, 0.0);
                    // The splits below write only the first `fw` of each line.
                    for line in lines.chunks_exact_mut(line_len) {
                        line[fw..].fill(0.0);
                    }
                    let rows = red
                        .chunks_exact_mut(w)
                        .zip(green.chunks_exact_mut(w))
                        .zip(blue.chunks_exact_mut(w));
                    for (y, ((r, g), b)) in (task * ROWS_PER_TASK..).zip(rows) {
                        sums.fill(0.0);
                        for (i, &wt) in ty[y].weights.iter().enumerate() {
                            let at = (ty[y].start + i) * frame.stride();
                            accumulate_row(sums, &frame.data()[at..][..row_values], wt / 255.0);
                        }
                        // By pixel size, so that each split is a loop over fixed-size pixels.
                        match format {
                            PixelFormat::Gray8 => {
                                split_channels::<1>(sums, offsets, line_len, lines)
                            }
                            PixelFormat::Rgb8 | PixelFormat::Bgr8 => {
                                split_channels::<3>(sums, offsets, line_len, lines)
                            }
                            PixelFormat::Rgba8 | PixelFormat::Bgra8 => {
                                split_channels::<4>(sums, offsets, line_len, lines)
                            }
                        }
                        let mut planes = [r, g, b];
                        for (line, dst) in lines.chunks_exact(line_len).zip(&mut planes) {
                            resample_line(line, starts_x, weights_x, taps_x, dst);
                        }
                        // Gray: the other two channels are the same plane.
                        if channels == 1 {
                            let [r, g, b] = planes;
                            g.copy_from_slice(r);
                            b.copy_from_slice(r);
                        }
                    }
                })
            });
    }
}
