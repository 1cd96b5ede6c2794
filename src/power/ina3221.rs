//! The INA3221 power monitors of NVIDIA Jetson modules, read through sysfs.
//!
//! Three layouts exist, found by looking, not by board name:
//!
//! | L4T | driver | channel files | power |
//! | --- | --- | --- | --- |
//! | 28 (TX1/TX2) | `ina3221x` iio | `.../0-0040/iio_device/rail_name_N`, `in_powerN_input` | mW |
//! | 32 (TX2, Xavier, Nano) | `ina3221x` iio | `/sys/bus/i2c/drivers/ina3221x/*/iio:deviceK/rail_name_N`, `in_powerN_input` | mW |
//! | 34+ (Orin, Xavier on JetPack 5) | upstream `ina3221` hwmon | `/sys/bus/i2c/drivers/ina3221/*/hwmon/hwmonK/inN_label`, `inN_input` (mV), `currN_input` (mA) | V·I |
//!
//! On L4T 28 the devices sit under `/sys/devices/<bus>.i2c/i2c-M/`, and the
//! same directories may also be reachable through `/sys/bus/i2c/drivers`;
//! each channel is read once.

use super::{
    read_integer, read_text, sorted_entries, under, PowerError, PowerReader, Reading, Total,
};
use std::path::{Path, PathBuf};

/// How one channel is read.
#[derive(Clone, Debug, PartialEq)]
enum Channel {
    /// An `in_powerN_input` file in milliwatts.
    Power(PathBuf),
    /// `inN_input` (mV) and `currN_input` (mA) of the hwmon driver.
    VoltageCurrent(PathBuf, PathBuf),
}

/// The INA3221 rails of a Jetson.
#[derive(Debug)]
pub struct Ina3221 {
    layout: &'static str,
    rails: Vec<String>,
    channels: Vec<Channel>,
}

impl Ina3221 {
    /// Finds every INA3221 channel under `root` (`/` on a board).
    pub fn discover(root: &Path) -> Result<Ina3221, PowerError> {
        let mut found = Ina3221 {
            layout: "",
            rails: Vec::new(),
            channels: Vec::new(),
        };
        let mut seen = Vec::new();
        let mut iio_dirs = Vec::new();
        for parent in sorted_entries(&under(root, "/sys/bus/i2c/drivers/ina3221x")) {
            iio_dirs.extend(sorted_entries(&parent));
        }
        // L4T 28 names the device by its bus address under /sys/devices.
        for bus in sorted_entries(&under(root, "/sys/devices")) {
            if bus.extension().is_some_and(|e| e == "i2c") {
                for adapter in sorted_entries(&bus) {
                    for device in sorted_entries(&adapter) {
                        iio_dirs.extend(sorted_entries(&device));
                    }
                }
            }
        }
        for dir in iio_dirs {
            let Some(name) = dir.file_name().and_then(|n| n.to_str()) else {
                continue;
            };
            let layout = if name == "iio_device" {
                "L4T 28 iio"
            } else if name.starts_with("iio:device") {
                "L4T 32 iio"
            } else {
                continue;
            };
            let key = dir.canonicalize().unwrap_or_else(|_| dir.clone());
            if seen.contains(&key) {
                continue;
            }
            seen.push(key);
            for n in 0..3 {
                let label = dir.join(format!("rail_name_{n}"));
                let power = dir.join(format!("in_power{n}_input"));
                if label.exists() && power.exists() {
                    found.add(layout, read_text(&label)?, Channel::Power(power));
                }
            }
        }
        for device in sorted_entries(&under(root, "/sys/bus/i2c/drivers/ina3221")) {
            for hwmon in sorted_entries(&device.join("hwmon")) {
                for n in 1..=3 {
                    let label = hwmon.join(format!("in{n}_label"));
                    let volts = hwmon.join(format!("in{n}_input"));
                    let amps = hwmon.join(format!("curr{n}_input"));
                    if label.exists() && volts.exists() && amps.exists() {
                        found.add(
                            "L4T 34+ hwmon",
                            read_text(&label)?,
                            Channel::VoltageCurrent(volts, amps),
                        );
                    }
                }
            }
        }
        if found.channels.is_empty() {
            return Err(PowerError::NotFound {
                what: "INA3221 rail (ina3221x iio or ina3221 hwmon)",
                root: root.to_path_buf(),
            });
        }
        // A first read proves the files are readable before a run relies on them.
        found.read()?;
        Ok(found)
    }

    fn add(&mut self, layout: &'static str, rail: String, channel: Channel) {
        // Unconnected channels are labelled NC on some carrier boards.
        if rail.is_empty() || rail.eq_ignore_ascii_case("NC") {
            return;
        }
        self.layout = layout;
        self.rails.push(rail);
        self.channels.push(channel);
    }

    fn read_channel(channel: &Channel) -> Result<f64, PowerError> {
        Ok(match channel {
            Channel::Power(p) => read_integer(p)? as f64 / 1e3,
            Channel::VoltageCurrent(v, i) => {
                read_integer(v)? as f64 / 1e3 * (read_integer(i)? as f64 / 1e3)
            }
        })
    }
}

impl PowerReader for Ina3221 {
    fn name(&self) -> String {
        format!("INA3221 ({})", self.layout)
    }

    fn rails(&self) -> &[String] {
        &self.rails
    }

    fn total(&self) -> Total {
        super::jetson_total(&self.rails)
    }

    fn read(&mut self) -> Result<Reading, PowerError> {
        self.channels
            .iter()
            .map(Ina3221::read_channel)
            .collect::<Result<_, _>>()
            .map(Reading::Watts)
    }
}
