//! Preprocessing: a camera frame becomes the network's image tensor, and VO
//! points become the sparse disparity (see [`points`]).

pub mod points;

pub use points::{parse_points, rasterize, Intrinsics, PointsError, PointsFrame, RasterStats};

use crate::model::Shape;
use rayon::prelude::*;

/// Pixel layouts a frame may arrive in; the codes are those of the IPC header.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum PixelFormat {
    /// 8-bit red, green, blue.
    Rgb8 = 1,
    /// 8-bit blue, green, red (OpenCV's default).
    Bgr8 = 2,
    /// RGB with an alpha byte, ignored.
    Rgba8 = 3,
    /// BGR with an alpha byte, ignored.
    Bgra8 = 4,
    /// 8-bit luminance, replicated to three channels.
    Gray8 = 5,
}

impl PixelFormat {
    /// All formats, in code order.
    pub const ALL: [PixelFormat; 5] = [
        PixelFormat::Rgb8,
        PixelFormat::Bgr8,
        PixelFormat::Rgba8,
        PixelFormat::Bgra8,
        PixelFormat::Gray8,
    ];

    /// The format for an IPC code.
    pub fn from_code(code: u32) -> Option<PixelFormat> {
        PixelFormat::ALL.into_iter().find(|f| *f as u32 == code)
    }

    /// Bytes per pixel.
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => 3,
            PixelFormat::Rgba8 | PixelFormat::Bgra8 => 4,
            PixelFormat::Gray8 => 1,
        }
    }

    /// Byte offsets of red, green and blue within a pixel.
    pub fn rgb_offsets(self) -> [usize; 3] {
        match self {
            PixelFormat::Rgb8 | PixelFormat::Rgba8 => [0, 1, 2],
            PixelFormat::Bgr8 | PixelFormat::Bgra8 => [2, 1, 0],
            PixelFormat::Gray8 => [0, 0, 0],
        }
    }
}

/// A frame that cannot be read as declared.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum FrameError {
    /// Zero width or height.
    #[error("frame is empty ({width}x{height}): width and height must be positive")]
    Empty {
        /// Declared width.
        width: usize,
        /// Declared height.
        height: usize,
    },
    /// Rows shorter than a line of pixels.
    #[error("frame stride {stride} is below width × bytes per pixel = {min} for {format:?}")]
    StrideTooSmall {
        /// Declared stride in bytes.
        stride: usize,
        /// width · bytes per pixel.
        min: usize,
        /// Pixel format.
        format: PixelFormat,
    },
    /// Fewer bytes than the rows need.
    #[error("frame data holds {got} bytes, but {height} rows of stride {stride} need {need}")]
    TooShort {
        /// Bytes available.
        got: usize,
        /// Bytes needed: stride·(height − 1) + width·bytes per pixel.
        need: usize,
        /// Declared height.
        height: usize,
        /// Declared stride.
        stride: usize,
    },
}

/// A borrowed 8-bit frame with an explicit row stride, validated at construction.
#[derive(Clone, Copy, Debug)]
pub struct FrameView<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
    stride: usize,
    format: PixelFormat,
}

impl<'a> FrameView<'a> {
    /// Checks that `data` holds `height` rows of `stride` bytes (the last row may be unpadded).
    pub fn new(
        data: &'a [u8],
        width: usize,
        height: usize,
        stride: usize,
        format: PixelFormat,
    ) -> Result<Self, FrameError> {
        if width == 0 || height == 0 {
            return Err(FrameError::Empty { width, height });
        }
        let min = width * format.bytes_per_pixel();
        if stride < min {
            return Err(FrameError::StrideTooSmall {
                stride,
                min,
                format,
            });
        }
        let need = stride * (height - 1) + min;
        if data.len() < need {
            return Err(FrameError::TooShort {
                got: data.len(),
                need,
                height,
                stride,
            });
        }
        Ok(FrameView {
            data,
            width,
            height,
            stride,
            format,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Row stride in bytes.
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Pixel format.
    pub fn format(&self) -> PixelFormat {
        self.format
    }

    /// The raw bytes.
    pub fn data(&self) -> &'a [u8] {
        self.data
    }

    /// Red, green, blue of pixel (x, y).
    #[inline]
    pub fn rgb(&self, x: usize, y: usize) -> [u8; 3] {
        let base = y * self.stride + x * self.format.bytes_per_pixel();
        self.format.rgb_offsets().map(|o| self.data[base + o])
    }
}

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
    let (h, w) = (shape.height(), shape.width());
    let tx = resample_taps(frame.width(), w);
    let ty = resample_taps(frame.height(), h);
    // Horizontal pass per input row: [row][channel][x].
    let mut rows = vec![0.0f32; frame.height() * 3 * w];
    rows.par_chunks_mut(3 * w).enumerate().for_each(|(y, dst)| {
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
    let mut out = vec![0.0f32; 3 * h * w];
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
    out
}
