//! Writing and reading float32 `.npy` arrays, the CLI's numeric output format.

use npyz::WriterBuilder;
use std::io::BufWriter;
use std::path::Path;

/// Writes a row-major f32 array of `shape` as `.npy`.
pub fn write_f32(path: &Path, shape: &[u64], data: &[f32]) -> anyhow::Result<()> {
    use anyhow::Context;
    let file =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut writer = npyz::WriteOptions::<f32>::new()
        .default_dtype()
        .shape(shape)
        .writer(BufWriter::new(file))
        .begin_nd()
        .with_context(|| format!("cannot write {}", path.display()))?;
    writer
        .extend(data.iter().copied())
        .with_context(|| format!("cannot write {}", path.display()))?;
    writer
        .finish()
        .with_context(|| format!("cannot finish {}", path.display()))?;
    Ok(())
}

/// Reads a float32 `.npy` array: its shape and row-major values.
pub fn read_f32(path: &Path) -> anyhow::Result<(Vec<u64>, Vec<f32>)> {
    use anyhow::Context;
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let npy = npyz::NpyFile::new(&bytes[..])
        .with_context(|| format!("{} is not a .npy file", path.display()))?;
    let shape = npy.shape().to_vec();
    let data = npy
        .into_vec::<f32>()
        .with_context(|| format!("{} does not hold float32 values", path.display()))?;
    Ok((shape, data))
}
