//! The training loop: Adam with the paper's schedule, a checkpoint at the end
//! of every epoch, exact resume, and a CSV log of every step's loss terms.
//!
//! A run folder holds:
//! - `config.json`: what was asked (variant, size, epochs, batch, points, seed);
//! - `checkpoint/model.safetensors` (F32, the weights contract), `checkpoint/optimizer.bpk`
//!   (Adam's moments) and `checkpoint/state.json` (epochs and steps done);
//! - `losses.csv`: one row per step (with a `gt` column when the run supervises
//!   with ground truth);
//! - `model.safetensors`: the latest weights, F32, with their training size
//!   (written with the checkpoint).

use super::data::{batch, Augment, PointsSource, TrainDataError, TrainSet};
use super::loss::{
    total_loss, GtPenalty, GtScales, LossOptions, LossTerms, LossWeights, Supervision,
};
use super::net::{Ablation, NetPart, TrainNet};
use crate::model::weights::StorageDtype;
use crate::model::{Shape, Variant, Weights, WeightsError};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::io::Write;
use std::path::{Path, PathBuf};

/// What a run was asked to do; stored as `config.json` and reused by `--resume`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainConfig {
    /// The network.
    pub variant: String,
    /// Training size `HxW`.
    pub size: String,
    /// Total epochs.
    pub epochs: usize,
    /// Frames per step.
    pub batch: usize,
    /// Adam's initial learning rate (halved at 3/5 and 4/5 of the epochs).
    pub learning_rate: f64,
    /// Which VO points feed the network.
    pub points: PointsSource,
    /// Seeds the epoch orders and augmentations.
    pub seed: u64,
    /// The dataset folder, for the record.
    pub data: PathBuf,
    /// The initial weights file, if any (else LSUV-calibrated seeded weights).
    pub init: Option<PathBuf>,
    /// Also checkpoint every this many steps inside an epoch (0: only at its end),
    /// so that a long epoch stopped midway loses at most this many steps.
    #[serde(default)]
    pub checkpoint_every: usize,
    /// Whether the VO branch of `init` was started afresh (`--reinit-vo`).
    #[serde(default)]
    pub reinit_vo: bool,
    /// Parts of VOPyD-Net's VO branch switched off (the paper's ablations).
    #[serde(default)]
    pub ablation: Ablation,
    /// Stop after this many steps in all, inside an epoch if need be (a
    /// budget in images rather than passes). The learning rate still
    /// follows `epochs`.
    #[serde(default)]
    pub max_steps: Option<usize>,
    /// Validation sets (dataset folders with ground truth) scored at every
    /// checkpoint (`vopyd train --val`), to pick a checkpoint on them
    /// rather than on the sets that measure the result.
    #[serde(default)]
    pub val: Vec<PathBuf>,
    /// Compute every scale's appearance and left-right terms at the input
    /// size (`--full-res-loss`, Monodepth2's); off in runs from before it.
    #[serde(default)]
    pub full_res_loss: bool,
    /// The edge-aware smoothness weight β_ds (`--smoothness`); the paper's
    /// 0.1 in runs from before it.
    #[serde(default = "default_smoothness")]
    pub smoothness: f32,
    /// What supervises the disparity (`--supervision`); self-supervised in
    /// runs from before it.
    #[serde(default)]
    pub supervision: Supervision,
    /// The weight of the ground-truth term (`--gt-weight`) when
    /// `supervision` uses it.
    #[serde(default = "default_gt_weight")]
    pub gt_weight: f32,
    /// The weight of the ground truth's gradient-matching term
    /// (`--gt-gradient`) inside the ground-truth term; 0, berHu alone, in
    /// runs from before it.
    #[serde(default)]
    pub gt_gradient: f32,
    /// The ground-truth term's per-pixel penalty (`--gt-loss`); berHu in
    /// runs from before it.
    #[serde(default)]
    pub gt_loss: GtPenalty,
    /// The extra weight of the pixels near a ground-truth depth edge in the
    /// ground-truth term (`--gt-edge-weight`); 0, all pixels alike, in runs
    /// from before it.
    #[serde(default)]
    pub gt_edge_weight: f32,
    /// The maps the ground-truth term judges (`--gt-scales`); all four in
    /// runs from before it.
    #[serde(default)]
    pub gt_scales: GtScales,
    /// Parts of the network held still (`--freeze`): their parameters keep
    /// their initial values; none in runs from before it.
    #[serde(default)]
    pub freeze: Vec<NetPart>,
}

fn default_smoothness() -> f32 {
    LossWeights::default().smoothness
}

pub use super::loss::DEFAULT_GT_WEIGHT;

fn default_gt_weight() -> f32 {
    DEFAULT_GT_WEIGHT
}

impl TrainConfig {
    /// The variant named in the config.
    pub fn variant(&self) -> Result<Variant, TrainError> {
        Variant::parse(&self.variant).ok_or_else(|| {
            TrainError::Config(format!(
                "unknown variant {:?}: expected one of {}",
                self.variant,
                Variant::expected()
            ))
        })
    }

    /// Reads the `config.json` of the run folder `run_dir`.
    pub fn load(run_dir: &Path) -> Result<TrainConfig, TrainError> {
        read_json(&run_dir.join("config.json"))
    }

    /// The training size named in the config.
    pub fn shape(&self) -> Result<Shape, TrainError> {
        Shape::parse(&self.size).map_err(|e| TrainError::Config(e.to_string()))
    }

    /// The loss this config asks for, or why its settings make no sense.
    pub fn loss_options(&self) -> Result<LossOptions, TrainError> {
        if !(self.smoothness.is_finite() && self.smoothness >= 0.0) {
            return Err(TrainError::Config(format!(
                "--smoothness {} must be a finite weight of at least 0",
                self.smoothness
            )));
        }
        if self.supervision.uses_gt() && !(self.gt_weight.is_finite() && self.gt_weight > 0.0) {
            return Err(TrainError::Config(format!(
                "--gt-weight {} must be a finite weight above 0 with --supervision {}",
                self.gt_weight,
                self.supervision.name()
            )));
        }
        if !(self.gt_gradient.is_finite() && self.gt_gradient >= 0.0) {
            return Err(TrainError::Config(format!(
                "--gt-gradient {} must be a finite weight of at least 0",
                self.gt_gradient
            )));
        }
        if !(self.gt_edge_weight.is_finite() && self.gt_edge_weight >= 0.0) {
            return Err(TrainError::Config(format!(
                "--gt-edge-weight {} must be a finite weight of at least 0",
                self.gt_edge_weight
            )));
        }
        if !self.supervision.uses_gt() {
            for (flag, set) in [
                (
                    format!("--gt-loss {}", self.gt_loss.name()),
                    self.gt_loss != GtPenalty::Berhu,
                ),
                (
                    format!("--gt-gradient {}", self.gt_gradient),
                    self.gt_gradient > 0.0,
                ),
                (
                    format!("--gt-edge-weight {}", self.gt_edge_weight),
                    self.gt_edge_weight > 0.0,
                ),
                (
                    format!("--gt-scales {}", self.gt_scales.name()),
                    self.gt_scales != GtScales::All,
                ),
            ] {
                if set {
                    return Err(TrainError::Config(format!(
                        "{flag} shapes the ground-truth term, which --supervision self does not have"
                    )));
                }
            }
        }
        Ok(LossOptions {
            weights: LossWeights {
                smoothness: self.smoothness,
                ..LossWeights::default()
            },
            full_res: self.full_res_loss,
            supervision: self.supervision,
            gt_weight: self.gt_weight,
            gt_gradient: self.gt_gradient,
            gt_loss: self.gt_loss,
            gt_edge_weight: self.gt_edge_weight,
            gt_scales: self.gt_scales,
        })
    }
}

/// Progress of a run, stored as `checkpoint/state.json`.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainState {
    /// Epochs finished.
    pub epochs_done: usize,
    /// Steps finished over all epochs.
    pub steps_done: usize,
    /// Steps finished of the epoch in progress (checkpoints inside an epoch).
    #[serde(default)]
    pub steps_into_epoch: usize,
}

/// Why training stopped.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A file of the run folder could not be written or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Weights could not be read, written or exported.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// The training data is unusable.
    #[error(transparent)]
    Data(#[from] TrainDataError),
    /// A checkpoint file is damaged or from another run.
    #[error("{path}: {reason} (resume from an intact run folder, or start a new one with --out)")]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The settings make no sense.
    #[error("{0}")]
    Config(String),
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The learning rate of `epoch` (0-based): halved at 3/5 and again at 4/5 of `epochs`.
pub fn learning_rate(base: f64, epoch: usize, epochs: usize) -> f64 {
    let mut lr = base;
    if 5 * epoch >= 3 * epochs {
        lr /= 2.0;
    }
    if 5 * epoch >= 4 * epochs {
        lr /= 2.0;
    }
    lr
}

/// One finished step, for progress output.
#[derive(Clone, Copy, Debug)]
pub struct StepReport {
    /// 0-based epoch.
    pub epoch: usize,
    /// 0-based step within the epoch.
    pub step: usize,
    /// Steps per epoch.
    pub steps_per_epoch: usize,
    /// The learning rate used.
    pub learning_rate: f64,
    /// The batch's loss terms.
    pub terms: LossTerms,
    /// Steps finished over all epochs, this one included.
    pub steps_done: usize,
    /// Whether a checkpoint inside the epoch was written after this step
    /// (`checkpoint_every`); the epoch's last one is written after
    /// [`Trainer::run_epoch`] returns.
    pub checkpointed: bool,
}

/// Seconds one training step spent in each phase.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct StepTimes {
    /// Augmenting and stacking the batch, and copying it to the device.
    pub data: f64,
    /// The network's forward pass.
    pub forward: f64,
    /// The loss terms (their forward pass; reading them out syncs).
    pub loss: f64,
    /// Backpropagation.
    pub backward: f64,
    /// Adam's update.
    pub optimizer: f64,
}

impl StepTimes {
    /// The whole step.
    pub fn total(&self) -> f64 {
        self.data + self.forward + self.loss + self.backward + self.optimizer
    }
}

/// A training run in progress.
pub struct Trainer {
    config: TrainConfig,
    variant: Variant,
    shape: Shape,
    baseline_m: f32,
    net: TrainNet,
    optimizer: ModuleOptimizer,
    device: Device,
    run_dir: PathBuf,
    state: TrainState,
    loss: LossOptions,
}

/// Refuses a `--freeze` that names a part the network lacks, or an ablated
/// one, or that leaves nothing to train.
fn check_freeze(
    frozen: &[NetPart],
    variant: Variant,
    ablation: Ablation,
) -> Result<(), TrainError> {
    let ablated = |part: NetPart| match part {
        NetPart::Autoencoder => !ablation.autoencoder,
        NetPart::Skip => !ablation.skip,
        NetPart::Estimator => false,
    };
    for &part in frozen {
        if !part.exists_in(variant) {
            return Err(TrainError::Config(format!(
                "--freeze {}: {variant} has no {0}; it has only the estimator",
                part.name()
            )));
        }
        if ablated(part) {
            return Err(TrainError::Config(format!(
                "--freeze {0} with --no-{0}: the run has no {0} to freeze",
                part.name()
            )));
        }
    }
    let trains = NetPart::ALL
        .into_iter()
        .any(|part| part.exists_in(variant) && !ablated(part) && !frozen.contains(&part));
    if !trains {
        return Err(TrainError::Config(
            "--freeze holds every part of the network still, so there is nothing to train".into(),
        ));
    }
    Ok(())
}

fn adam() -> ModuleOptimizer {
    AdamConfig::new()
        .with_beta_1(0.9)
        .with_beta_2(0.999)
        .with_epsilon(1e-8)
        .init()
}

/// The device training runs on: burn's pure-Rust CPU backend with autodiff.
pub fn training_device() -> Device {
    Device::flex().autodiff()
}

/// Where `vopyd train --device` runs: burn's CPU backend, or one of its GPU
/// backends when vopyd is built with them (`train-wgpu`, `train-cuda`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum TrainDevice {
    /// burn's pure-Rust CPU backend (flex) on all cores rayon gives it.
    #[default]
    Cpu,
    /// burn's wgpu backend on the default adapter: Vulkan, Metal or DX12
    /// (feature `train-wgpu`).
    Wgpu,
    /// burn's CUDA backend on GPU 0 (feature `train-cuda`).
    Cuda,
    /// burn's LibTorch backend on the CPU (feature `train-tch`): PyTorch's
    /// own kernels under burn's autodiff, several times flex's speed.
    Libtorch,
}

impl TrainDevice {
    /// The autodiff device, or what to rebuild with to get it.
    pub fn device(self) -> Result<Device, TrainError> {
        let missing = |feature: &str| {
            TrainError::Config(format!(
                "this vopyd was built without {self:?} training: rebuild with `cargo build --release --features {feature}` (docs/training.md, On a GPU)"
            ))
        };
        match self {
            TrainDevice::Cpu => Ok(training_device()),
            #[cfg(feature = "train-wgpu")]
            TrainDevice::Wgpu => {
                Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice).autodiff())
            }
            #[cfg(not(feature = "train-wgpu"))]
            TrainDevice::Wgpu => Err(missing("train-wgpu")),
            #[cfg(feature = "train-cuda")]
            TrainDevice::Cuda => Ok(Device::cuda(0).autodiff()),
            #[cfg(not(feature = "train-cuda"))]
            TrainDevice::Cuda => Err(missing("train-cuda")),
            // Deprecated in burn 0.22 in favour of CubeCL's CPU backend, which
            // needs an LLVM download at build time; LibTorch is what runs here.
            #[cfg(feature = "train-tch")]
            #[allow(deprecated)]
            TrainDevice::Libtorch => Ok(Device::libtorch().autodiff()),
            #[cfg(not(feature = "train-tch"))]
            TrainDevice::Libtorch => Err(missing("train-tch")),
        }
    }
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), TrainError> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(io_error(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_error(path))
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, TrainError> {
    let text = std::fs::read_to_string(path).map_err(io_error(path))?;
    serde_json::from_str(&text).map_err(|e| TrainError::Checkpoint {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

impl Trainer {
    /// Starts a new run in `run_dir` (created; it must not hold a run already) from `init`.
    pub fn new(
        config: TrainConfig,
        init: &Weights,
        baseline_m: f32,
        run_dir: &Path,
    ) -> Result<Trainer, TrainError> {
        Trainer::new_on(TrainDevice::Cpu, config, init, baseline_m, run_dir)
    }

    /// [`Trainer::new`] on `device`.
    pub fn new_on(
        device: TrainDevice,
        config: TrainConfig,
        init: &Weights,
        baseline_m: f32,
        run_dir: &Path,
    ) -> Result<Trainer, TrainError> {
        let device = device.device()?;
        let variant = config.variant()?;
        let shape = config.shape()?;
        let loss = config.loss_options()?;
        if init.variant() != variant {
            return Err(TrainError::Config(format!(
                "the initial weights are {} but the run trains {variant}",
                init.variant()
            )));
        }
        if !config.ablation.is_full() && !variant.uses_points() {
            return Err(TrainError::Config(format!(
                "--no-autoencoder, --no-skip and --no-symmetric switch off parts of VOPyD-Net's VO branch; {variant} has none"
            )));
        }
        check_freeze(&config.freeze, variant, config.ablation)?;
        if config.epochs == 0 || config.batch == 0 {
            return Err(TrainError::Config(
                "--epochs and --batch must be at least 1".into(),
            ));
        }
        if run_dir.join("config.json").exists() {
            return Err(TrainError::Config(format!(
                "{} already holds a run; continue it with --resume {0}, or pick another --out",
                run_dir.display()
            )));
        }
        std::fs::create_dir_all(run_dir.join("checkpoint")).map_err(io_error(run_dir))?;
        let config_path = run_dir.join("config.json");
        let json = serde_json::to_string_pretty(&config).expect("the config serialises");
        write_atomic(&config_path, json.as_bytes())?;
        let csv = run_dir.join("losses.csv");
        std::fs::write(
            &csv,
            format!(
                "epoch,step,learning_rate,{}\n",
                LossTerms::csv_header(config.supervision.uses_gt())
            ),
        )
        .map_err(io_error(&csv))?;
        Ok(Trainer {
            net: TrainNet::from_weights(init, &device).freeze(&config.freeze),
            config,
            variant,
            shape,
            baseline_m,
            optimizer: adam(),
            device,
            run_dir: run_dir.to_path_buf(),
            state: TrainState::default(),
            loss,
        })
    }

    /// Continues the run in `run_dir` from its last checkpoint, exactly as if it had not stopped.
    pub fn resume(run_dir: &Path) -> Result<Trainer, TrainError> {
        Trainer::resume_on(TrainDevice::Cpu, run_dir)
    }

    /// [`Trainer::resume`] on `device` (a run may move between devices).
    pub fn resume_on(device: TrainDevice, run_dir: &Path) -> Result<Trainer, TrainError> {
        let device = device.device()?;
        let config = TrainConfig::load(run_dir)?;
        let variant = config.variant()?;
        let shape = config.shape()?;
        let loss = config.loss_options()?;
        let checkpoint = run_dir.join("checkpoint");
        let state: TrainState = read_json(&checkpoint.join("state.json"))?;
        let weights = Weights::load(checkpoint.join("model.safetensors"))?;
        if weights.variant() != variant {
            return Err(TrainError::Checkpoint {
                path: checkpoint.join("model.safetensors"),
                reason: format!(
                    "holds {} weights but config.json says {variant}",
                    weights.variant()
                ),
            });
        }
        let net = TrainNet::from_weights(&weights, &device).freeze(&config.freeze);
        let optimizer_path = checkpoint.join("optimizer.bpk");
        // A run carried from machine to machine (models/round3/) keeps its
        // weights and progress but not Adam's moments, which are twice the
        // weights' size: Adam starts them afresh, and its bias correction
        // makes the first steps as cautious as a new run's.
        let optimizer = if optimizer_path.exists() {
            adam()
                .load(&optimizer_path)
                .map_err(|e| TrainError::Checkpoint {
                    path: optimizer_path.clone(),
                    reason: format!("{e:?}"),
                })?
        } else {
            eprintln!(
                "note: {} is missing; Adam's moments start afresh from step {}",
                optimizer_path.display(),
                state.steps_done
            );
            adam()
        };
        truncate_log(&run_dir.join("losses.csv"), state.steps_done)?;
        Ok(Trainer {
            baseline_m: weights.baseline_m(),
            config,
            variant,
            shape,
            net,
            optimizer,
            device,
            run_dir: run_dir.to_path_buf(),
            state,
            loss,
        })
    }

    /// Sets the baseline the written weights record as their default (metres).
    pub fn set_baseline_m(&mut self, baseline_m: f32) {
        self.baseline_m = baseline_m;
    }

    /// The run's settings.
    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    /// The loss the run minimises (from its config).
    pub fn loss_options(&self) -> LossOptions {
        self.loss
    }

    /// Epochs and steps done.
    pub fn state(&self) -> TrainState {
        self.state
    }

    /// The training size.
    pub fn shape(&self) -> Shape {
        self.shape
    }

    /// Whether every epoch has run, or the step budget (`max_steps`) is spent.
    pub fn finished(&self) -> bool {
        self.state.epochs_done >= self.config.epochs
            || self
                .config
                .max_steps
                .is_some_and(|budget| self.state.steps_done >= budget)
    }

    /// Sets the run's step budget (`None`: all its epochs) and records it in
    /// `config.json`, so that a resumed run can be stopped earlier or later
    /// than it was started with.
    pub fn set_max_steps(&mut self, max_steps: Option<usize>) -> Result<(), TrainError> {
        self.config.max_steps = max_steps;
        self.save_config()
    }

    /// Sets the run's validation sets and records them in `config.json`, as
    /// [`Trainer::set_max_steps`] does its budget.
    pub fn set_val(&mut self, val: Vec<PathBuf>) -> Result<(), TrainError> {
        self.config.val = val;
        self.save_config()
    }

    fn save_config(&self) -> Result<(), TrainError> {
        let config_path = self.run_dir.join("config.json");
        let json = serde_json::to_string_pretty(&self.config).expect("the config serialises");
        write_atomic(&config_path, json.as_bytes())
    }

    /// Steps left to train: the rest of the epochs, or of the step budget if it ends first.
    pub fn remaining_steps(&self, set: &TrainSet) -> usize {
        let steps = self.steps_per_epoch(set);
        let by_epochs = self.config.epochs.saturating_sub(self.state.epochs_done) * steps
            - self.state.steps_into_epoch.min(steps);
        match self.config.max_steps {
            Some(budget) => by_epochs.min(budget.saturating_sub(self.state.steps_done)),
            None => by_epochs,
        }
    }

    /// Steps in one epoch over `set` (incomplete last batches are dropped).
    pub fn steps_per_epoch(&self, set: &TrainSet) -> usize {
        (set.samples.len() / self.config.batch.min(set.samples.len())).max(1)
    }

    /// One optimisation step on the frames `indices` of `set` with `augments`.
    ///
    /// Panics if the run supervises with ground truth and `set` was loaded
    /// without it ([`Trainer::run_epoch`] says so as an error).
    pub fn step(
        &mut self,
        set: &TrainSet,
        indices: &[usize],
        augments: &[Augment],
        learning_rate: f64,
    ) -> LossTerms {
        self.step_timed(set, indices, augments, learning_rate).0
    }

    /// [`Trainer::step`], with where its time went (for `cargo bench --bench train_step`).
    ///
    /// burn's CPU backend runs eagerly, so each phase's time is its own.
    pub fn step_timed(
        &mut self,
        set: &TrainSet,
        indices: &[usize],
        augments: &[Augment],
        learning_rate: f64,
    ) -> (LossTerms, StepTimes) {
        let mut clock = std::time::Instant::now();
        let mut lap = || {
            let now = std::time::Instant::now();
            let seconds = (now - clock).as_secs_f64();
            clock = now;
            seconds
        };
        let tensors = batch(set, indices, augments, &self.device);
        let data = lap();
        let sparse = self
            .variant
            .uses_points()
            .then(|| match self.variant.sparse_level() {
                0 => tensors.sparse_full.clone(),
                _ => tensors.sparse_half.clone(),
            });
        let out = self
            .net
            .forward_train(tensors.left.clone(), sparse, self.config.ablation);
        let forward = lap();
        let (loss, terms) = total_loss(&out, &tensors, &self.loss);
        let loss_time = lap();
        let grads = GradientsParams::from_grads(loss.backward(), &self.net);
        let backward = lap();
        self.net = self.optimizer.step(learning_rate, self.net.clone(), grads);
        let optimizer = lap();
        (
            terms,
            StepTimes {
                data,
                forward,
                loss: loss_time,
                backward,
                optimizer,
            },
        )
    }

    /// Trains the rest of the current epoch, logging every step and
    /// checkpointing at its end and every `checkpoint_every` steps inside it.
    /// A step budget (`max_steps`) that runs out inside the epoch ends it
    /// there, with a checkpoint.
    pub fn run_epoch(
        &mut self,
        set: &TrainSet,
        on_step: &mut dyn FnMut(&StepReport),
    ) -> Result<LossTerms, TrainError> {
        if set.shape != self.shape {
            return Err(TrainError::Config(format!(
                "the data was loaded at {} but the run trains at {}",
                set.shape, self.shape
            )));
        }
        if self.loss.supervision.uses_gt() && !set.has_gt() {
            return Err(TrainError::Config(format!(
                "the run supervises with ground truth (--supervision {}) but the data was loaded without it",
                self.loss.supervision.name()
            )));
        }
        let epoch = self.state.epochs_done;
        let lr = learning_rate(self.config.learning_rate, epoch, self.config.epochs);
        let order = set.epoch_order(self.config.seed, epoch);
        let batch_size = self.config.batch.min(order.len());
        let steps = self.steps_per_epoch(set);
        let csv_path = self.run_dir.join("losses.csv");
        let mut csv = std::fs::OpenOptions::new()
            .append(true)
            .open(&csv_path)
            .map_err(io_error(&csv_path))?;
        let mut sum = LossTerms::default();
        let first = self.state.steps_into_epoch.min(steps);
        let last = match self.config.max_steps {
            Some(budget) => steps.min(first + budget.saturating_sub(self.state.steps_done)),
            None => steps,
        };
        for step in first..last {
            let indices = &order[step * batch_size..(step + 1) * batch_size];
            let mut rng = ChaCha8Rng::seed_from_u64(
                self.config.seed.wrapping_add(1)
                    ^ ((epoch * 1_000_003 + step) as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93),
            );
            let augments: Vec<Augment> = indices.iter().map(|_| Augment::draw(&mut rng)).collect();
            let terms = self.step(set, indices, &augments, lr);
            if !terms.total.is_finite() {
                return Err(TrainError::Config(format!(
                    "the loss became {} at epoch {epoch} step {step}; lower --lr or resume from the last checkpoint",
                    terms.total
                )));
            }
            let with_gt = self.loss.supervision.uses_gt();
            writeln!(csv, "{epoch},{step},{lr},{}", terms.csv_row(with_gt))
                .map_err(io_error(&csv_path))?;
            sum.accumulate(&terms);
            self.state.steps_done += 1;
            self.state.steps_into_epoch = step + 1;
            let every = self.config.checkpoint_every;
            let checkpointed = every > 0 && (step + 1) % every == 0 && step + 1 < steps;
            if checkpointed {
                csv.flush().map_err(io_error(&csv_path))?;
                self.checkpoint()?;
            }
            on_step(&StepReport {
                epoch,
                step,
                steps_per_epoch: steps,
                learning_rate: lr,
                terms,
                steps_done: self.state.steps_done,
                checkpointed,
            });
        }
        csv.flush().map_err(io_error(&csv_path))?;
        if last == steps {
            self.state.epochs_done += 1;
            self.state.steps_into_epoch = 0;
        }
        self.checkpoint()?;
        Ok(sum.scaled((last - first).max(1) as f32))
    }

    /// The current weights in the contract's form.
    /// They record the training size, so engines run them at it by default.
    ///
    /// Without the skip module its last layer is exported as zeros, so the
    /// engines' correction DD′ is 0 and they compute what training did.
    pub fn weights(&self) -> Result<Weights, TrainError> {
        let mut weights = self.net.to_weights(self.baseline_m)?;
        weights.set_trained_size(Some(self.shape));
        if !self.config.ablation.skip {
            let graph = crate::model::graph::Graph::new(self.variant, self.shape);
            let correction = graph.outputs().skip_correction.expect("a VO variant");
            let layer = graph.node(correction).op.param().expect("a convolution");
            let layer = graph.param(layer);
            for name in [&layer.weight, &layer.bias] {
                if let Some(t) = weights.tensor_mut(name) {
                    t.data.iter_mut().for_each(|v| *v = 0.0);
                }
            }
        }
        Ok(weights)
    }

    /// Whether the engines can run the trained network as it is: all but
    /// the ablation without the autoencoder, which has no form in the
    /// weights contract (evaluate it with `vopyd eval --run`).
    pub fn deployable(&self) -> bool {
        self.config.ablation.autoencoder
    }

    /// The burn model (for tests that compare it with the engines).
    pub fn net(&self) -> &TrainNet {
        &self.net
    }

    fn checkpoint(&self) -> Result<(), TrainError> {
        let dir = self.run_dir.join("checkpoint");
        let weights = self.weights()?;
        let bytes = weights.to_bytes(StorageDtype::F32);
        write_atomic(&dir.join("model.safetensors"), &bytes)?;
        let optimizer_path = dir.join("optimizer.bpk");
        let tmp = dir.join("optimizer.tmp.bpk");
        self.optimizer
            .save(&tmp)
            .map_err(|e| TrainError::Checkpoint {
                path: tmp.clone(),
                reason: format!("{e:?}"),
            })?;
        std::fs::rename(&tmp, &optimizer_path).map_err(io_error(&optimizer_path))?;
        let state = serde_json::to_string(&self.state).expect("the state serialises");
        write_atomic(&dir.join("state.json"), state.as_bytes())?;
        if self.deployable() {
            write_atomic(&self.run_dir.join("model.safetensors"), &bytes)?;
        }
        Ok(())
    }
}

/// Keeps the header and the first `steps` rows of the log: rows of an epoch
/// that was interrupted before its checkpoint are trained again on resume.
fn truncate_log(path: &Path, steps: usize) -> Result<(), TrainError> {
    let text = std::fs::read_to_string(path).map_err(io_error(path))?;
    let kept: Vec<&str> = text.lines().take(steps + 1).collect();
    std::fs::write(path, kept.join("\n") + "\n").map_err(io_error(path))
}

/// Reads a run's `losses.csv` into (epoch, step, terms) rows, for charts.
///
/// Rows may end with a `gt` column (runs supervised with ground truth); without
/// it the term reads as 0.
pub fn read_log(path: &Path) -> Result<Vec<(usize, usize, LossTerms)>, TrainError> {
    let text = std::fs::read_to_string(path).map_err(io_error(path))?;
    let bad = |line: usize| TrainError::Checkpoint {
        path: path.to_path_buf(),
        reason: format!(
            "line {line} is not epoch,step,learning_rate,{}[,gt]",
            LossTerms::CSV_HEADER
        ),
    };
    let mut rows = Vec::new();
    for (n, line) in text.lines().enumerate().skip(1) {
        let v: Vec<&str> = line.split(',').collect();
        if v.len() != 10 && v.len() != 11 {
            return Err(bad(n + 1));
        }
        let f = |i: usize| v[i].parse::<f32>().map_err(|_| bad(n + 1));
        rows.push((
            v[0].parse().map_err(|_| bad(n + 1))?,
            v[1].parse().map_err(|_| bad(n + 1))?,
            LossTerms {
                total: f(3)?,
                appearance: f(4)?,
                smoothness: f(5)?,
                lr: f(6)?,
                occlusion: f(7)?,
                inner: f(8)?,
                outer: f(9)?,
                gt: if v.len() == 11 { f(10)? } else { 0.0 },
            },
        ));
    }
    Ok(rows)
}
