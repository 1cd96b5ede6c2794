//! The power readers against recorded sysfs trees and tegrastats lines
//! (tests/data/power), with hand-computed means and energies.

use std::path::{Path, PathBuf};
use vopyd::power::ina3221::Ina3221;
use vopyd::power::rapl::{counter_delta, Rapl};
use vopyd::power::tegrastats::{parse_line, Tegrastats};
use vopyd::power::{self, Integrator, PowerChoice, PowerReader, Reading, Sampler, Total};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/power")
        .join(name)
}

fn watts(reader: &mut dyn PowerReader) -> Vec<f64> {
    match reader.read().unwrap() {
        Reading::Watts(w) => w,
        other => panic!("expected watts, got {other:?}"),
    }
}

fn assert_close(got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len(), "{got:?} vs {want:?}");
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-9, "{got:?} vs {want:?}");
    }
}

/// Copies a fixture tree to a temporary folder so a test can change the readings.
fn copy_tree(from: &Path, to: &Path) {
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let dst = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            std::fs::create_dir_all(&dst).unwrap();
            copy_tree(&entry.path(), &dst);
        } else {
            std::fs::copy(entry.path(), dst).unwrap();
        }
    }
}

/// The rails of a TX2 module's two INA3221s (0-0040, 0-0041), as L4T names them.
const TX2_RAILS: [&str; 6] = [
    "VDD_SYS_GPU",
    "VDD_SYS_SOC",
    "VDD_4V0_WIFI",
    "VDD_IN",
    "VDD_SYS_CPU",
    "VDD_SYS_DDR",
];

#[test]
fn l4t28_tx2_rails_from_the_devices_tree() {
    let mut r = Ina3221::discover(&data("l4t28-tx2")).unwrap();
    assert_eq!(r.name(), "INA3221 (L4T 28 iio)");
    // The module's two monitors, then the developer kit carrier's (0-0042).
    let carrier = ["VDD_MUX", "VDD_5V0_IO_SYS", "VDD_3V3_SYS"];
    assert_eq!(r.rails(), [&TX2_RAILS[..], &carrier[..]].concat());
    assert_eq!(r.total(), Total::Rail("VDD_IN".into()));
    assert_close(
        &watts(&mut r),
        &[0.152, 0.687, 0.0, 3.056, 0.152, 0.883, 3.4, 1.048, 0.48],
    );
}

#[test]
fn l4t32_tx2_rails_from_the_driver_tree() {
    let mut r = Ina3221::discover(&data("l4t32-tx2")).unwrap();
    assert_eq!(r.name(), "INA3221 (L4T 32 iio)");
    assert_eq!(r.rails(), TX2_RAILS);
    assert_eq!(r.total(), Total::Rail("VDD_IN".into()));
    assert_close(&watts(&mut r), &[1.831, 0.917, 0.038, 6.414, 1.527, 1.221]);
}

#[test]
fn l4t32_xavier_without_vdd_in_sums_its_rails() {
    let r = Ina3221::discover(&data("l4t32-xavier")).unwrap();
    assert_eq!(r.rails(), ["GPU", "CPU", "SOC", "CV", "VDDRQ", "SYS5V"]);
    assert_eq!(r.total().describe(), "GPU + CPU + SOC + CV + VDDRQ + SYS5V");
    // 2321 + 774 + 2167 + 0 + 464 + 2014 mW over 0.2 s and 4 frames: 7.74 W · 0.05 s.
    let mut i = Integrator::new();
    let mut r = r;
    i.push(0.0, r.read().unwrap());
    let report = i.report(r.name(), r.rails(), &r.total(), 0.2, 4).unwrap();
    assert!((report.total_w - 7.74).abs() < 1e-9, "{report:?}");
    assert!((report.mj_per_frame - 387.0).abs() < 1e-6, "{report:?}");
}

#[test]
fn l4t35_orin_hwmon_multiplies_voltage_and_current() {
    let mut r = Ina3221::discover(&data("l4t35-orin")).unwrap();
    assert_eq!(r.name(), "INA3221 (L4T 34+ hwmon)");
    assert_eq!(r.rails(), ["VDD_IN", "VDD_CPU_GPU_CV", "VDD_SOC"]);
    // 5008 mV · 1250 mA, 5016 mV · 300 mA, 5016 mV · 400 mA.
    assert_close(&watts(&mut r), &[6.26, 1.5048, 2.0064]);
}

#[test]
fn ina3221_means_follow_changing_readings() {
    let tmp = tempfile::tempdir().unwrap();
    copy_tree(&data("l4t32-tx2"), tmp.path());
    let mut r = Ina3221::discover(tmp.path()).unwrap();
    let vdd_in = tmp
        .path()
        .join("sys/bus/i2c/drivers/ina3221x/0-0041/iio:device1/in_power0_input");
    let mut i = Integrator::new();
    for (t, mw) in [(0.0, 6414), (0.05, 8000), (0.10, 7000), (0.15, 5586)] {
        std::fs::write(&vdd_in, format!("{mw}\n")).unwrap();
        i.push(t, r.read().unwrap());
    }
    // Mean of 6414, 8000, 7000, 5586 mW = 6750 mW; 30 frames in 1.2 s: 6.75 W · 0.04 s = 270 mJ.
    let report = i.report(r.name(), r.rails(), &r.total(), 1.2, 30).unwrap();
    assert_eq!(report.total, "VDD_IN");
    assert!((report.total_w - 6.75).abs() < 1e-9, "{report:?}");
    assert!((report.mj_per_frame - 270.0).abs() < 1e-6, "{report:?}");
    assert!((report.rails[0].mean_w - 1.831).abs() < 1e-9);
    assert_eq!(report.samples, 4);
}

#[test]
fn no_ina3221_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let e = Ina3221::discover(tmp.path()).unwrap_err().to_string();
    assert!(e.contains("no INA3221"), "{e}");
}

#[test]
fn unreadable_sensor_file_names_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    copy_tree(&data("l4t32-tx2"), tmp.path());
    let file = tmp
        .path()
        .join("sys/bus/i2c/drivers/ina3221x/0-0040/iio:device0/in_power1_input");
    std::fs::write(&file, "n/a\n").unwrap();
    let e = Ina3221::discover(tmp.path()).unwrap_err().to_string();
    assert!(
        e.contains("in_power1_input") && e.contains("not an integer"),
        "{e}"
    );
}

#[test]
fn rapl_unwraps_the_counter_and_totals_the_packages() {
    let tmp = tempfile::tempdir().unwrap();
    copy_tree(&data("rapl"), tmp.path());
    let mut r = Rapl::discover(tmp.path()).unwrap();
    // intel-rapl-mmio zones belong to another control type and are not read twice.
    assert_eq!(r.rails(), ["package-0", "core:0", "uncore:0", "psys"]);
    assert_eq!(r.total(), Total::Sum(vec!["package-0".into()]));
    let mut i = Integrator::new();
    i.push(0.0, r.read().unwrap());
    let zone = |z: &str| {
        tmp.path()
            .join("sys/class/powercap")
            .join(z)
            .join("energy_uj")
    };
    // package-0 wraps: 262143000000 → max 262143328850 (+328850 µJ) → 671150 (+671150 µJ) = 1 J.
    std::fs::write(zone("intel-rapl:0"), "671150\n").unwrap();
    std::fs::write(zone("intel-rapl:0:0"), "1500000\n").unwrap();
    std::fs::write(zone("intel-rapl:0:1"), "250000\n").unwrap();
    std::fs::write(zone("intel-rapl:1"), "7000000\n").unwrap();
    let reading = r.read().unwrap();
    assert_eq!(reading, Reading::Joules(vec![1.0, 0.5, 0.0, 2.0]));
    i.push(0.5, reading);
    // Over 0.5 s: 2 W, 1 W, 0 W, 4 W; 10 frames in those 0.5 s: 2 W · 0.05 s = 100 mJ.
    let report = i.report(r.name(), r.rails(), &r.total(), 0.5, 10).unwrap();
    assert_close(
        &report.rails.iter().map(|p| p.mean_w).collect::<Vec<_>>(),
        &[2.0, 1.0, 0.0, 4.0],
    );
    assert_eq!(report.total, "package-0");
    assert!((report.mj_per_frame - 100.0).abs() < 1e-9, "{report:?}");
}

#[test]
fn rapl_counter_delta_by_hand() {
    assert_eq!(counter_delta(10, 25, 100), 15);
    assert_eq!(counter_delta(90, 5, 100), 15);
    assert_eq!(counter_delta(100, 0, 100), 0);
}

#[test]
fn rapl_value_outside_its_range_is_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    copy_tree(&data("rapl"), tmp.path());
    let mut r = Rapl::discover(tmp.path()).unwrap();
    let f = tmp.path().join("sys/class/powercap/intel-rapl:1/energy_uj");
    std::fs::write(&f, "999999999999999\n").unwrap();
    let e = r.read().unwrap_err().to_string();
    assert!(e.contains("intel-rapl:1") && e.contains("range"), "{e}");
}

#[test]
fn tegrastats_tx2_line_rails_by_hand() {
    let text = std::fs::read_to_string(data("tegrastats-tx2.txt")).unwrap();
    let rails = parse_line(text.lines().next().unwrap());
    let names: Vec<&str> = rails.iter().map(|r| r.name.as_str()).collect();
    // RAM 2344/7852MB and SWAP 0/3926MB carry a unit: not rails.
    assert_eq!(names, TX2_RAILS);
    assert_eq!((rails[3].current_mw, rails[3].average_mw), (3056.0, 3056.0));
    let second = parse_line(text.lines().nth(1).unwrap());
    assert_eq!(
        (second[0].current_mw, second[0].average_mw),
        (3431.0, 1791.0)
    );
}

#[test]
fn tegrastats_orin_line_with_units() {
    let text = std::fs::read_to_string(data("tegrastats-orin.txt")).unwrap();
    let rails = parse_line(text.lines().nth(1).unwrap());
    let got: Vec<(&str, f64, f64)> = rails
        .iter()
        .map(|r| (r.name.as_str(), r.current_mw, r.average_mw))
        .collect();
    assert_eq!(
        got,
        [
            ("VDD_IN", 8183.0, 6627.0),
            ("VDD_CPU_GPU_CV", 3812.0, 2621.0),
            ("VDD_SOC", 1942.0, 1686.0)
        ]
    );
    assert!(
        parse_line("RAM 1839/7620MB (lfb 4x2MB) IRAM 0/252kB(lfb 252kB) APE 174 GPU@35C")
            .is_empty()
    );
}

#[test]
fn tegrastats_reader_means_over_recorded_lines() {
    let file = std::fs::File::open(data("tegrastats-tx2.txt")).unwrap();
    let mut r =
        Tegrastats::from_lines(std::io::BufReader::new(file), "tegrastats-tx2.txt").unwrap();
    assert_eq!(r.total(), Total::Rail("VDD_IN".into()));
    let mut i = Integrator::new();
    for t in 0..3 {
        i.push(t as f64, r.read().unwrap());
    }
    // VDD_IN 3056, 8622, 8851 mW: mean 6843 mW; 100 frames in 5 s: 6.843 W · 0.05 s = 342.15 mJ.
    let report = i.report(r.name(), r.rails(), &r.total(), 5.0, 100).unwrap();
    assert!((report.total_w - 6.843).abs() < 1e-9, "{report:?}");
    assert!((report.mj_per_frame - 342.15).abs() < 1e-6, "{report:?}");
    // The recording ends: the reader says so instead of repeating a value.
    let e = r.read().unwrap_err().to_string();
    assert!(e.contains("ended"), "{e}");
}

#[test]
fn tegrastats_xavier_sums_its_rails() {
    let file = std::fs::File::open(data("tegrastats-xavier.txt")).unwrap();
    let mut r = Tegrastats::from_lines(std::io::BufReader::new(file), "xavier").unwrap();
    assert_eq!(r.rails(), ["GPU", "CPU", "SOC", "CV", "VDDRQ", "SYS5V"]);
    let mut i = Integrator::new();
    i.push(0.0, r.read().unwrap());
    i.push(1.0, r.read().unwrap());
    // Line sums 3823 and 11090 mW: mean 7456.5 mW.
    let report = i.report(r.name(), r.rails(), &r.total(), 1.0, 1).unwrap();
    assert!((report.total_w - 7.4565).abs() < 1e-9, "{report:?}");
}

#[test]
fn sampler_thread_on_a_static_tree_reports_the_tree() {
    let r = Ina3221::discover(&data("l4t32-tx2")).unwrap();
    let sampler = Sampler::start(Box::new(r));
    std::thread::sleep(std::time::Duration::from_millis(120));
    let (r, i) = sampler.stop().unwrap();
    // An immediate reading, one per 50 ms, and one at the stop.
    assert!(i.samples() >= 2, "{}", i.samples());
    let report = i.report(r.name(), r.rails(), &r.total(), 0.12, 3).unwrap();
    assert!((report.total_w - 6.414).abs() < 1e-9, "{report:?}");
    assert!(
        (report.mj_per_frame - 6.414 * 0.04 * 1e3).abs() < 1e-6,
        "{report:?}"
    );
}

#[test]
fn auto_finds_ina3221_then_rapl_else_nothing() {
    let mut notes = Vec::new();
    let r = power::open(PowerChoice::Auto, &data("l4t28-tx2"), &mut notes)
        .unwrap()
        .unwrap();
    assert_eq!(r.name(), "INA3221 (L4T 28 iio)");
    let tmp = tempfile::tempdir().unwrap();
    copy_tree(&data("rapl"), tmp.path());
    let r = power::open(PowerChoice::Auto, tmp.path(), &mut notes)
        .unwrap()
        .unwrap();
    assert_eq!(r.name(), "RAPL (powercap)");
    let empty = tempfile::tempdir().unwrap();
    notes.clear();
    assert!(power::open(PowerChoice::Auto, empty.path(), &mut notes)
        .unwrap()
        .is_none());
    assert_eq!(notes.len(), 2, "{notes:?}");
    assert!(power::open(PowerChoice::Rapl, empty.path(), &mut notes).is_err());
    assert!(
        power::open(PowerChoice::Off, &data("l4t28-tx2"), &mut notes)
            .unwrap()
            .is_none()
    );
}
