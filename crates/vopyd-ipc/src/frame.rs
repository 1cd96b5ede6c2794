//! The frame as the IPC boundary describes it: pixel layout, a validated
//! view over the bytes, the camera intrinsics and the frame of the points.
//! Here rather than in the engine crate so that a client links only this;
//! `vopyd::prep` re-exports every item.

use glam::Mat4;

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
