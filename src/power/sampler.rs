//! Sampling a [`PowerReader`] in a background thread while frames run, and
//! turning the samples into mean power per rail and energy per frame.

use super::{PowerError, PowerReader, Reading, Total};
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Mean power of one rail over a run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RailPower {
    /// Rail name.
    pub rail: String,
    /// Mean power, watts.
    pub mean_w: f64,
}

/// Power over one benchmark run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EnergyReport {
    /// The reader, e.g. `INA3221 (L4T 32 iio)`.
    pub source: String,
    /// Every rail's mean power.
    pub rails: Vec<RailPower>,
    /// The rails the total counts (`VDD_IN`, `package-0 + package-1`).
    pub total: String,
    /// Mean power of the total, watts.
    pub total_w: f64,
    /// Energy of the total per frame: `total_w · seconds / frames`, millijoules.
    pub mj_per_frame: f64,
    /// Readings taken.
    pub samples: usize,
}

/// Accumulates readings of one reader and reduces them to means.
///
/// Power readings ([`Reading::Watts`]) are averaged over the samples, which
/// are evenly spaced in time; energy readings ([`Reading::Joules`]) are
/// differenced between the first and the last and divided by the time
/// between them.
#[derive(Clone, Debug, Default)]
pub struct Integrator {
    sum_w: Vec<f64>,
    watts_samples: usize,
    first_j: Option<(f64, Vec<f64>)>,
    last_j: Option<(f64, Vec<f64>)>,
    samples: usize,
}

impl Integrator {
    /// An empty integrator.
    pub fn new() -> Integrator {
        Integrator::default()
    }

    /// Adds a reading taken `t_s` seconds after any fixed origin.
    pub fn push(&mut self, t_s: f64, reading: Reading) {
        self.samples += 1;
        match reading {
            Reading::Watts(w) => {
                if self.sum_w.is_empty() {
                    self.sum_w = vec![0.0; w.len()];
                }
                for (s, v) in self.sum_w.iter_mut().zip(&w) {
                    *s += v;
                }
                self.watts_samples += 1;
            }
            Reading::Joules(j) => {
                if self.first_j.is_none() {
                    self.first_j = Some((t_s, j.clone()));
                }
                self.last_j = Some((t_s, j));
            }
        }
    }

    /// Readings so far.
    pub fn samples(&self) -> usize {
        self.samples
    }

    /// Mean power per rail, watts; `None` until there is enough to say
    /// (one power reading, or two energy readings apart in time).
    pub fn mean_watts(&self) -> Option<Vec<f64>> {
        if self.watts_samples > 0 {
            let n = self.watts_samples as f64;
            return Some(self.sum_w.iter().map(|s| s / n).collect());
        }
        let ((t0, j0), (t1, j1)) = (self.first_j.as_ref()?, self.last_j.as_ref()?);
        let dt = t1 - t0;
        (dt > 0.0).then(|| j0.iter().zip(j1).map(|(a, b)| (b - a) / dt).collect())
    }

    /// The report for a run of `frames` frames over `seconds`; `None` without enough readings.
    pub fn report(
        &self,
        source: String,
        rails: &[String],
        total: &Total,
        seconds: f64,
        frames: usize,
    ) -> Option<EnergyReport> {
        let mean = self.mean_watts()?;
        let rails: Vec<RailPower> = rails
            .iter()
            .zip(&mean)
            .map(|(r, &w)| RailPower {
                rail: r.clone(),
                mean_w: w,
            })
            .collect();
        let counted = total.rails();
        let total_w: f64 = rails
            .iter()
            .filter(|r| counted.contains(&r.rail.as_str()))
            .map(|r| r.mean_w)
            .sum();
        Some(EnergyReport {
            source,
            rails,
            total: total.describe(),
            total_w,
            mj_per_frame: total_w * seconds / frames.max(1) as f64 * 1e3,
            samples: self.samples,
        })
    }
}

/// What the sampling thread hands back: the reader, its readings, and the error that ended it early.
type Outcome = (Box<dyn PowerReader>, Integrator, Option<PowerError>);

/// A reader being sampled in a background thread.
pub struct Sampler {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Outcome>>,
}

impl Sampler {
    /// Starts sampling `reader` at its own [`PowerReader::interval`]; the first reading is immediate.
    pub fn start(mut reader: Box<dyn PowerReader>) -> Sampler {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let origin = Instant::now();
            let interval = reader.interval();
            let mut integrator = Integrator::new();
            let mut error = None;
            loop {
                match reader.read() {
                    Ok(r) => integrator.push(origin.elapsed().as_secs_f64(), r),
                    Err(e) => {
                        error = Some(e);
                        break;
                    }
                }
                if flag.load(Ordering::Acquire) {
                    break;
                }
                // Sleep in slices so that stopping does not wait a whole interval.
                let wake = Instant::now() + interval;
                while !flag.load(Ordering::Acquire) && Instant::now() < wake {
                    std::thread::sleep((wake - Instant::now()).min(Duration::from_millis(10)));
                }
            }
            (reader, integrator, error)
        });
        Sampler {
            stop,
            thread: Some(thread),
        }
    }

    /// Stops after one last reading (so counters cover the whole run) and
    /// hands back the reader for the next run with what was sampled.
    pub fn stop(mut self) -> Result<(Box<dyn PowerReader>, Integrator), PowerError> {
        self.stop.store(true, Ordering::Release);
        let (reader, integrator, error) = self
            .thread
            .take()
            .expect("only stop() takes the thread")
            .join()
            .expect("the power sampler thread does not panic");
        match error {
            Some(e) => Err(e),
            None => Ok((reader, integrator)),
        }
    }
}

impl Drop for Sampler {
    /// A run that fails half-way drops its sampler: the thread ends too.
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
    }
}
