//! Intel RAPL energy counters through the powercap sysfs interface.
//!
//! Each zone `/sys/class/powercap/intel-rapl:N` (and sub-zones
//! `intel-rapl:N:M`: core, uncore, dram) has `name`, `energy_uj`, a counter
//! in microjoules, and `max_energy_range_uj`, where the counter wraps to 0.
//! Since Linux 5.10 `energy_uj` is readable by root only.
//!
//! The counters are cumulative, so the sampler only has to read often enough
//! that no counter wraps twice between reads; each wrap is unwrapped here.

use super::{
    read_integer, read_text, sorted_entries, under, PowerError, PowerReader, Reading, Total,
};
use std::path::{Path, PathBuf};

/// One RAPL zone.
#[derive(Debug)]
struct Zone {
    energy: PathBuf,
    range_uj: u64,
    top_level: bool,
    last_uj: u64,
    total_uj: u128,
}

/// The RAPL zones of the machine.
#[derive(Debug)]
pub struct Rapl {
    rails: Vec<String>,
    zones: Vec<Zone>,
}

impl Rapl {
    /// Finds every readable zone under `root` (`/` on a real machine).
    pub fn discover(root: &Path) -> Result<Rapl, PowerError> {
        let mut rapl = Rapl {
            rails: Vec::new(),
            zones: Vec::new(),
        };
        for dir in sorted_entries(&under(root, "/sys/class/powercap")) {
            let Some(id) = dir.file_name().and_then(|n| n.to_str()) else {
                continue;
            };
            // `intel-rapl` itself is the control type, not a zone.
            let Some(rest) = id.strip_prefix("intel-rapl:") else {
                continue;
            };
            let energy = dir.join("energy_uj");
            let range = dir.join("max_energy_range_uj");
            if !energy.exists() {
                continue;
            }
            let name = read_text(&dir.join("name"))?;
            let range_uj = read_integer(&range)?;
            let last = read_integer(&energy)?;
            if range_uj <= 0 || last < 0 {
                return Err(PowerError::Parse {
                    origin: dir.display().to_string(),
                    problem: format!("energy_uj {last} / max_energy_range_uj {range_uj} are not a counter and its range"),
                });
            }
            let top_level = !rest.contains(':');
            // Sub-zone names repeat across packages (two `core`s): qualify them.
            let rail = if top_level {
                name
            } else {
                let parent = rest.split(':').next().unwrap_or("?");
                format!("{name}:{parent}")
            };
            rapl.rails.push(rail);
            rapl.zones.push(Zone {
                energy,
                range_uj: range_uj as u64,
                top_level,
                last_uj: last as u64,
                total_uj: 0,
            });
        }
        if rapl.zones.is_empty() {
            return Err(PowerError::NotFound {
                what: "RAPL zone (powercap intel-rapl:N with energy_uj)",
                root: root.to_path_buf(),
            });
        }
        Ok(rapl)
    }
}

/// Microjoules from `last` to `now` on a counter that wraps to 0 after `range`.
pub fn counter_delta(last: u64, now: u64, range: u64) -> u64 {
    if now >= last {
        now - last
    } else {
        // One wrap: up to the range, then from 0 (the range is the last value the counter holds).
        range.saturating_sub(last) + now
    }
}

impl PowerReader for Rapl {
    fn name(&self) -> String {
        "RAPL (powercap)".into()
    }

    fn rails(&self) -> &[String] {
        &self.rails
    }

    fn total(&self) -> Total {
        // Packages, not psys (which covers the packages too) or sub-zones (inside them).
        let packages: Vec<String> = self
            .zones
            .iter()
            .zip(&self.rails)
            .filter(|(z, r)| z.top_level && r.starts_with("package"))
            .map(|(_, r)| r.clone())
            .collect();
        if packages.is_empty() {
            Total::Sum(
                self.zones
                    .iter()
                    .zip(&self.rails)
                    .filter(|(z, _)| z.top_level)
                    .map(|(_, r)| r.clone())
                    .collect(),
            )
        } else {
            Total::Sum(packages)
        }
    }

    fn read(&mut self) -> Result<Reading, PowerError> {
        let mut joules = Vec::with_capacity(self.zones.len());
        for zone in &mut self.zones {
            let now = read_integer(&zone.energy)?;
            if now < 0 || now as u64 > zone.range_uj {
                return Err(PowerError::Parse {
                    origin: zone.energy.display().to_string(),
                    problem: format!("{now} is outside the counter's range 0..={}", zone.range_uj),
                });
            }
            zone.total_uj += u128::from(counter_delta(zone.last_uj, now as u64, zone.range_uj));
            zone.last_uj = now as u64;
            joules.push(zone.total_uj as f64 / 1e6);
        }
        Ok(Reading::Joules(joules))
    }

    fn interval(&self) -> std::time::Duration {
        // The counters integrate by themselves; reads only have to beat the wrap.
        std::time::Duration::from_millis(200)
    }
}
