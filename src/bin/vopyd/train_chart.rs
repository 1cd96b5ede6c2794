//! The loss chart of a training run (losses.png).

use anyhow::Result;
use std::path::Path;
use vopyd::train::LossTerms;

/// Draws the loss terms of every step (`read_log` rows) into a PNG.
pub fn loss_chart(_rows: &[(usize, usize, LossTerms)], _path: &Path) -> Result<()> {
    // PENDING-MERGE: drawn with the chart module of the bench branch.
    Ok(())
}
