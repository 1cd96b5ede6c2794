//! The kernels and what each is specialised with.
//!
//! Every kernel of kernels/ has one `#[repr(C)]` struct here, `<Kernel>Spec`,
//! whose fields are its `layout(constant_id = i)` constants in id order,
//! named as in the shader in lower case, `uint` as `u32` and `bool` as
//! [`Bool32`]. build.rs checks exactly that and fails the build otherwise,
//! so a struct's memory is the specialization data (constant i at byte 4i).
//! Offsets count elements of the buffer the shader reads them from; `_f32`
//! flags pick the fp32 view of a tensor or weight (see [`TensorInfo::wide`](super::plan::TensorInfo::wide)).
//!
//! build.rs also generates [`Kernel`], [`KernelSpec`], [`Binding`] and
//! [`Act`] from the shaders and its tables, and the shaders get the same
//! binding and activation names, and the model constants, from it.

pub use ash::vk::Bool32;

include!(concat!(env!("OUT_DIR"), "/kernels.rs"));

/// A kernel's specialization-constant struct.
pub trait SpecConstants: Copy + Into<KernelSpec> {
    /// The kernel it specialises.
    const KERNEL: Kernel;

    /// The struct's memory: constant_id i at byte 4i.
    fn bytes(&self) -> &[u8] {
        // SAFETY: build.rs checked that every field is a 4-byte integer or
        // float, and a const assertion that the size is 4 per field, so a
        // #[repr(C)] struct of them has no padding and every byte is initialised.
        unsafe {
            std::slice::from_raw_parts(
                self as *const Self as *const u8,
                std::mem::size_of::<Self>(),
            )
        }
    }
}

/// Dense K×K convolution (kernels/conv2d.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dSpec {
    /// Input channels.
    pub cin: u32,
    /// Output channels.
    pub cout: u32,
    /// Input height.
    pub hin: u32,
    /// Input width.
    pub win: u32,
    /// Output height.
    pub hout: u32,
    /// Output width.
    pub wout: u32,
    /// Kernel size (zero padding K/2).
    pub k: u32,
    /// Stride.
    pub stride: u32,
    /// Input offset (batch item 0, first channel read).
    pub in_off: u32,
    /// Input elements per batch item.
    pub in_bstride: u32,
    /// Output offset (batch item 0, first channel written).
    pub out_off: u32,
    /// Output elements per batch item.
    pub out_bstride: u32,
    /// Weight offset.
    pub w_off: u32,
    /// Bias offset.
    pub b_off: u32,
    /// [`Act`] code.
    pub act: u32,
    /// Input channels staged in shared memory at a time.
    pub ci_chunk: u32,
    /// The input is fp32.
    pub in_f32: Bool32,
    /// The output is fp32.
    pub out_f32: Bool32,
    /// Weights and bias are fp32.
    pub w_f32: Bool32,
    /// Invocations per workgroup along x.
    pub lx: u32,
    /// Invocations per workgroup along y.
    pub ly: u32,
}

/// Convolution as a tiled implicit GEMM with an optional fused residual add
/// (kernels/conv_gemm.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGemmSpec {
    /// Input channels.
    pub cin: u32,
    /// Output channels.
    pub cout: u32,
    /// Input height.
    pub hin: u32,
    /// Input width.
    pub win: u32,
    /// Output height.
    pub hout: u32,
    /// Output width.
    pub wout: u32,
    /// Kernel size (zero padding K/2).
    pub k: u32,
    /// Stride.
    pub stride: u32,
    /// Input offset (batch item 0, first channel read).
    pub in_off: u32,
    /// Input elements per batch item.
    pub in_bstride: u32,
    /// Output offset (batch item 0, first channel written).
    pub out_off: u32,
    /// Output elements per batch item.
    pub out_bstride: u32,
    /// Weight offset.
    pub w_off: u32,
    /// Bias offset.
    pub b_off: u32,
    /// [`Act`] code, applied after the residual add.
    pub act: u32,
    /// The input is fp32.
    pub in_f32: Bool32,
    /// The output is fp32.
    pub out_f32: Bool32,
    /// Weights and bias are fp32.
    pub w_f32: Bool32,
    /// A residual tensor is added before the activation.
    pub res: Bool32,
    /// Residual offset (batch item 0, first channel).
    pub res_off: u32,
    /// Residual elements per batch item.
    pub res_bstride: u32,
    /// The residual is fp32.
    pub res_f32: Bool32,
    /// Invocations per workgroup along pixels (4·pxv pixels each).
    pub lx: u32,
    /// Invocations per workgroup along output channels (8 channels each).
    pub ly: u32,
    /// vec4s of pixels per invocation (1 or 2).
    pub pxv: u32,
    /// Output channels rounded up to 4: the row length of the transposed weights.
    pub cop: u32,
    /// The input is read as aligned vec4s (1×1, stride 1, offsets and planes multiples of 4).
    pub vec_x: Bool32,
    /// Reduction ranges, one per workgroup along z (split-K); 1: no split.
    pub ksplit: u32,
    /// Offset of the fp32 partial sums (act32), when split.
    pub part_off: u32,
    /// Partial-sum elements per batch item (`ksplit · cout · hout · wout`).
    pub part_bstride: u32,
}

/// The sum of a split-K GEMM's partial sums and its epilogue (kernels/gemm_reduce.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GemmReduceSpec {
    /// Output channels.
    pub cout: u32,
    /// Output pixels per channel.
    pub hw: u32,
    /// Partial sums per output.
    pub ksplit: u32,
    /// Offset of the fp32 partial sums (act32).
    pub part_off: u32,
    /// Partial-sum elements per batch item.
    pub part_bstride: u32,
    /// Output offset (batch item 0, first channel written).
    pub out_off: u32,
    /// Output elements per batch item.
    pub out_bstride: u32,
    /// Bias offset.
    pub b_off: u32,
    /// [`Act`] code, applied after the residual add.
    pub act: u32,
    /// The output is fp32.
    pub out_f32: Bool32,
    /// The bias is fp32.
    pub w_f32: Bool32,
    /// A residual tensor is added before the activation.
    pub res: Bool32,
    /// Residual offset (batch item 0, first channel).
    pub res_off: u32,
    /// Residual elements per batch item.
    pub res_bstride: u32,
    /// The residual is fp32.
    pub res_f32: Bool32,
}

/// 2×2 stride-2 transposed convolution, 8 → 8 channels (kernels/conv_transpose2x2.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvTranspose2x2Spec {
    /// Input height.
    pub h: u32,
    /// Input width.
    pub w: u32,
    /// Input offset.
    pub in_off: u32,
    /// Input elements per batch item.
    pub in_bstride: u32,
    /// Output offset (first channel written).
    pub out_off: u32,
    /// Output elements per batch item.
    pub out_bstride: u32,
    /// Weight offset.
    pub w_off: u32,
    /// Bias offset.
    pub b_off: u32,
}

/// The u8 frame to the 3×H×W image, direct and mirrored (kernels/frame_to_tensor.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameToTensorSpec {
    /// Network height.
    pub h: u32,
    /// Network width.
    pub w: u32,
    /// Header word offset in the io buffer.
    pub hdr: u32,
    /// Frame word offset in the io buffer.
    pub frame: u32,
    /// Output offset.
    pub out_off: u32,
    /// Output elements per batch item.
    pub out_bstride: u32,
    /// The output is fp32.
    pub out_f32: Bool32,
}

/// Flip post-processing and depth (kernels/postprocess.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PostprocessSpec {
    /// Height.
    pub h: u32,
    /// Width.
    pub w: u32,
    /// Offset of the final disparity of item 0 in the fp32 disparity buffer.
    pub d_off: u32,
    /// 1: blend with the mirrored item.
    pub pp: u32,
    /// Header offset in the io buffer.
    pub hdr: u32,
    /// Disparity output offset in the io buffer.
    pub disp_out: u32,
    /// Depth output offset in the io buffer.
    pub depth_out: u32,
    /// Write the disparity to the accf buffer at `disp_out` and no depth,
    /// for edge refinement (kernels/guided_median.comp) to finish.
    pub to_accf: Bool32,
}

/// Edge refinement and depth (kernels/guided_median.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GuidedMedianSpec {
    /// Height.
    pub h: u32,
    /// Width.
    pub w: u32,
    /// Spacing of the samples, in pixels.
    pub step: u32,
    /// Samples either way of the centre along each axis (radius / step).
    pub reach: u32,
    /// −log2(e) / (2σ²) as f32 bits: the colour weight is 2^(scale·|Δc|²).
    pub scale_bits: u32,
    /// Offset of the image tensor's batch item 0 (three planes).
    pub img_off: u32,
    /// The image tensor is fp32.
    pub img_f32: Bool32,
    /// Offset of the unrefined disparity in the accf buffer.
    pub d_in: u32,
    /// Header offset in the io buffer.
    pub hdr: u32,
    /// Disparity output offset in the io buffer.
    pub disp_out: u32,
    /// Depth output offset in the io buffer.
    pub depth_out: u32,
}

/// The reply's map off the network's grid or with REP 118 marking
/// (kernels/camera_map.comp); the camera's size comes per frame in the header.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CameraMapSpec {
    /// Network height.
    pub h: u32,
    /// Network width.
    pub w: u32,
    /// Header offset in the io buffer.
    pub hdr: u32,
    /// Disparity offset in the io buffer.
    pub disp: u32,
    /// Depth offset in the io buffer.
    pub depth: u32,
}

/// The skip module's fused tail (kernels/skip_tail.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SkipTailSpec {
    /// Height.
    pub h: u32,
    /// Width.
    pub w: u32,
    /// skip.conv output offset.
    pub mix_off: u32,
    /// skip.conv output elements per batch item.
    pub mix_bstride: u32,
    /// DD offset.
    pub dd_off: u32,
    /// DD tensor elements per batch item.
    pub dd_bstride: u32,
    /// PyD-Net's D in the fp32 disparity buffer.
    pub d_off: u32,
    /// The final d in the fp32 disparity buffer.
    pub out_off: u32,
    /// skip.expand weight.
    pub we: u32,
    /// skip.expand bias.
    pub be: u32,
    /// skip.shortcut weight.
    pub ws: u32,
    /// skip.shortcut bias.
    pub bs: u32,
    /// skip.out weight.
    pub wo: u32,
    /// skip.out bias.
    pub bo: u32,
    /// skip.conv's output is fp32.
    pub mix_f32: Bool32,
    /// DD is fp32.
    pub dd_f32: Bool32,
    /// The weights are fp32.
    pub w_f32: Bool32,
    /// Pixels per invocation (1 to 4), 64 apart.
    pub px: u32,
}

/// One fused sparsity-invariant convolution (kernels/sparse_conv.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SparseConvSpec {
    /// Input channels.
    pub cin: u32,
    /// Output channels.
    pub cout: u32,
    /// Height.
    pub h: u32,
    /// Width.
    pub w: u32,
    /// Kernel size.
    pub k: u32,
    /// Input offset.
    pub x_off: u32,
    /// Input elements per batch item.
    pub x_bstride: u32,
    /// Mask offset.
    pub m_off: u32,
    /// Mask elements per batch item (also of the next mask).
    pub m_bstride: u32,
    /// Output offset.
    pub y_off: u32,
    /// Output elements per batch item.
    pub y_bstride: u32,
    /// Next mask's offset, or `u32::MAX` for the last layer.
    pub mn_off: u32,
    /// Weight offset.
    pub w_off: u32,
    /// Bias offset.
    pub b_off: u32,
    /// [`Act`] code.
    pub act: u32,
    /// Tensors and weights are fp32.
    pub wide: Bool32,
    /// Pixels per invocation (1 to 4), 64 apart.
    pub px: u32,
}

/// The uploaded sparse disparity to the autoencoder's input and first mask (kernels/sparse_input.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SparseInputSpec {
    /// Height (H/2).
    pub h: u32,
    /// Width (W/2).
    pub w: u32,
    /// Sparse disparity offset in the io buffer.
    pub sd_off: u32,
    /// Input tensor offset.
    pub x_off: u32,
    /// Mask offset.
    pub m_off: u32,
    /// Elements per batch item of both.
    pub bstride: u32,
    /// Both are fp32.
    pub out_f32: Bool32,
}

/// Bilinear ×2 upsampling of one channel (kernels/upsample2x.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Upsample2xSpec {
    /// Input height.
    pub h: u32,
    /// Input width.
    pub w: u32,
    /// Input offset.
    pub in_off: u32,
    /// Input elements per batch item.
    pub in_bstride: u32,
    /// Output offset.
    pub out_off: u32,
    /// Output elements per batch item.
    pub out_bstride: u32,
    /// 0: into an activation; 1: the disparity head (scaled sigmoid of the taps) into the fp32 disparity buffer.
    pub mode: u32,
    /// The input is fp32.
    pub in_f32: Bool32,
    /// The output is fp32 (mode 0).
    pub out_f32: Bool32,
}

/// Winograd step 2, the 36 matrix products (kernels/wino_gemm.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WinoGemmSpec {
    /// Input channels.
    pub cin: u32,
    /// Output channels.
    pub cout: u32,
    /// Tiles per batch item rounded up to 8.
    pub tp: u32,
    /// V offset.
    pub v_off: u32,
    /// V elements per batch item.
    pub v_bstride: u32,
    /// M offset (fp32).
    pub m_off: u32,
    /// M elements per batch item.
    pub m_bstride: u32,
    /// U offset in the fp32 weights (a multiple of 4).
    pub u_off: u32,
    /// Output channels rounded up to 16.
    pub cop: u32,
    /// V is fp32.
    pub v_f32: Bool32,
    /// Invocations per workgroup (its local_size_x).
    pub lx: u32,
}

/// Winograd step 1, the input transform (kernels/wino_in.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WinoInSpec {
    /// Input channels.
    pub cin: u32,
    /// Input height.
    pub hin: u32,
    /// Input width.
    pub win: u32,
    /// Tile rows.
    pub th: u32,
    /// Tile columns.
    pub tw: u32,
    /// Input offset (first channel read).
    pub in_off: u32,
    /// Input elements per batch item.
    pub in_bstride: u32,
    /// V offset.
    pub v_off: u32,
    /// V elements per batch item.
    pub v_bstride: u32,
    /// The input is fp32.
    pub in_f32: Bool32,
    /// Tiles per batch item rounded up to 8.
    pub tp: u32,
    /// V is fp32.
    pub v_f32: Bool32,
    /// The input is one channel through a fused 1→CIN 1×1 convolution and ReLU.
    pub in_reduce: Bool32,
    /// That convolution's weights (fp32).
    pub red_w: u32,
    /// Its bias (fp32).
    pub red_b: u32,
}

/// Winograd step 3, the output transform with bias, activation and slice write (kernels/wino_out.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WinoOutSpec {
    /// Output channels.
    pub cout: u32,
    /// Output height.
    pub hout: u32,
    /// Output width.
    pub wout: u32,
    /// Tile rows.
    pub th: u32,
    /// Tile columns.
    pub tw: u32,
    /// M offset (fp32).
    pub m_off: u32,
    /// M elements per batch item.
    pub m_bstride: u32,
    /// Output offset (first channel written).
    pub out_off: u32,
    /// Output elements per batch item.
    pub out_bstride: u32,
    /// Bias offset.
    pub b_off: u32,
    /// [`Act`] code.
    pub act: u32,
    /// The output is fp32.
    pub out_f32: Bool32,
    /// Tiles per batch item rounded up to 8.
    pub tp: u32,
    /// The bias is fp32.
    pub w_f32: Bool32,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::spec;

    #[test]
    fn kernels_are_compiled_with_the_model_constants() {
        assert_eq!(SHADER_LEAKY_SLOPE, spec::LEAKY_SLOPE);
        assert_eq!(SHADER_DISPARITY_SCALE, spec::DISPARITY_SCALE);
    }

    #[test]
    fn specialization_data_is_the_fields_in_order() {
        let s = WinoGemmSpec {
            cin: 1,
            cout: 2,
            tp: 3,
            v_off: 4,
            v_bstride: 5,
            m_off: 6,
            m_bstride: 7,
            u_off: 8,
            cop: 9,
            v_f32: 1,
            lx: 10,
        };
        let words: Vec<u32> = s
            .bytes()
            .chunks_exact(4)
            .map(|c| u32::from_ne_bytes(c.try_into().unwrap()))
            .collect();
        assert_eq!(words, [1, 2, 3, 4, 5, 6, 7, 8, 9, 1, 10]);
        assert_eq!(KernelSpec::from(s).kernel(), Kernel::WinoGemm);
    }
}

/// Max pooling over a zero-padded input (kernels/max_pool.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MaxPoolSpec {
    /// Input height.
    pub hin: u32,
    /// Input width.
    pub win: u32,
    /// Output height.
    pub hout: u32,
    /// Output width.
    pub wout: u32,
    /// Window size.
    pub k: u32,
    /// Stride.
    pub stride: u32,
    /// Zero padding on every side.
    pub pad: u32,
    /// Input offset (batch item 0, first channel read).
    pub in_off: u32,
    /// Input elements per batch item.
    pub in_bstride: u32,
    /// Output offset (first channel written).
    pub out_off: u32,
    /// Output elements per batch item.
    pub out_bstride: u32,
    /// The input is fp32.
    pub in_f32: Bool32,
    /// The output is fp32.
    pub out_f32: Bool32,
}

/// Nearest ×2 upsampling of every channel (kernels/upsample_nearest.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UpsampleNearestSpec {
    /// Input height.
    pub h: u32,
    /// Input width.
    pub w: u32,
    /// Input offset (first channel read).
    pub in_off: u32,
    /// Input elements per batch item.
    pub in_bstride: u32,
    /// Output offset (first channel written).
    pub out_off: u32,
    /// Output elements per batch item.
    pub out_bstride: u32,
    /// The input is fp32.
    pub in_f32: Bool32,
    /// The output is fp32.
    pub out_f32: Bool32,
}

/// Elementwise act(a + b) (kernels/add.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AddSpec {
    /// Elements per channel.
    pub plane: u32,
    /// First operand's offset.
    pub a_off: u32,
    /// First operand's elements per batch item.
    pub a_bstride: u32,
    /// Second operand's offset.
    pub b_off: u32,
    /// Second operand's elements per batch item.
    pub b_bstride: u32,
    /// Output offset.
    pub out_off: u32,
    /// Output elements per batch item.
    pub out_bstride: u32,
    /// [`Act`] code.
    pub act: u32,
    /// The first operand is fp32.
    pub a_f32: Bool32,
    /// The second operand is fp32.
    pub b_f32: Bool32,
    /// The output is fp32.
    pub out_f32: Bool32,
}

/// An activation on its own, optionally into the fp32 disparity buffer (kernels/activate.comp).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ActivateSpec {
    /// Elements per channel.
    pub plane: u32,
    /// Input offset (first channel read).
    pub in_off: u32,
    /// Input elements per batch item.
    pub in_bstride: u32,
    /// Output offset (an activation, or the disparity buffer with `out_accf`).
    pub out_off: u32,
    /// Output elements per batch item.
    pub out_bstride: u32,
    /// [`Act`] code.
    pub act: u32,
    /// The input is fp32.
    pub in_f32: Bool32,
    /// The output is fp32.
    pub out_f32: Bool32,
    /// Write into the fp32 disparity buffer.
    pub out_accf: Bool32,
}
