//! `vopyd train`: self-supervised training from stereo pairs and VO points
//! (built with `--features train`).

use crate::common::PointsArg;
use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::time::Instant;
use vopyd::dataset::Dataset;
use vopyd::model::weights::StorageDtype;
use vopyd::model::{Shape, Variant, Weights};
use vopyd::train::trainer::DEFAULT_GT_WEIGHT;
use vopyd::train::{LossWeights, TrainConfig, TrainSet, Trainer};

use crate::train_val::Validation;

/// Flags of `vopyd train`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset folder: `vopyd synth` output or KITTI raw (DATE/DRIVE/...) with VO points
    /// (a resumed run reads the folder it was started on).
    #[arg(long, required_unless_present = "resume")]
    pub data: Option<PathBuf>,
    /// Network to train.
    #[arg(long, default_value = "vopydnet")]
    pub variant: Variant,
    /// Run folder for checkpoints, the loss log and the trained weights.
    #[arg(long, required_unless_present = "resume")]
    pub out: Option<PathBuf>,
    /// Training size HEIGHTxWIDTH (multiples of 64).
    #[arg(long, default_value = "128x256", value_parser = crate::common::parse_shape)]
    pub size: Shape,
    /// Passes over the data.
    #[arg(long, default_value_t = 10)]
    pub epochs: usize,
    /// Frames per step.
    #[arg(long, default_value_t = 4)]
    pub batch: usize,
    /// Continue the run in this folder from its last checkpoint (its settings are kept).
    #[arg(long, conflicts_with = "out")]
    pub resume: Option<PathBuf>,
    /// VO points fed to the network: stereo VO, or monocular VO for fine-tuning ("+ft").
    #[arg(long, value_enum, default_value = "vo_stereo")]
    pub points: PointsArg,
    /// Start from these weights (e.g. a vo_stereo run's model.safetensors for fine-tuning);
    /// default: seeded weights calibrated to unit activations (LSUV).
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// With --init: start VOPyD-Net's VO branch (autoencoder, skip module, DD input
    /// channel) afresh and keep only the estimator, e.g. for weights whose VO branch
    /// was trained before the VO input scale existed (docs/training.md).
    #[arg(long, requires = "init")]
    pub reinit_vo: bool,
    /// Adam's learning rate, halved at 3/5 and at 4/5 of the epochs.
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    /// Also checkpoint every N steps inside an epoch (0: only at epoch ends), for
    /// long epochs on a machine that may stop.
    #[arg(long, default_value_t = 0)]
    pub checkpoint_every: usize,
    /// Seeds the epoch orders and the augmentation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Stop after N steps in all (N × batch images), even inside an epoch; the
    /// learning rate still follows --epochs. With --resume it replaces the
    /// run's budget.
    #[arg(long)]
    pub max_steps: Option<usize>,
    /// Where the training runs: cpu (burn's own kernels), libtorch (PyTorch's CPU
    /// kernels, --features train-tch), or a GPU through burn's wgpu or CUDA
    /// backend (--features train-wgpu or train-cuda). A run may resume on another.
    #[arg(long, value_enum, default_value = "cpu")]
    pub device: vopyd::train::TrainDevice,
    /// Ablation (VOPyD-Net): the estimator reads SD itself, with no autoencoder
    /// (the paper's baseline row). The engines cannot run the result; `vopyd
    /// eval --run RUN/` evaluates it.
    #[arg(long)]
    pub no_autoencoder: bool,
    /// Ablation (VOPyD-Net): no skip module, d = D (exported with a zero correction).
    #[arg(long)]
    pub no_skip: bool,
    /// Ablation (VOPyD-Net): only the left camera's points go through the VO branch.
    #[arg(long)]
    pub no_symmetric: bool,
    /// Validation set (a dataset folder with ground truth, like `--data`'s),
    /// scored at every checkpoint into RUN/val.csv. The checkpoint with the
    /// lowest mean abs rel over the sets is kept in RUN/best/ (F32 and F16).
    /// Repeat for several sets; with --resume it replaces the run's sets.
    #[arg(long)]
    pub val: Vec<PathBuf>,
    /// Compute every scale's appearance and left-right terms at the input size,
    /// its disparity upsampled bilinearly, as Monodepth2 does (smoothness stays
    /// at each scale's size). Off: each scale on images downsampled to it (the
    /// paper's). Fixed when the run starts; not with --supervision gt.
    #[arg(long, conflicts_with = "resume")]
    pub full_res_loss: bool,
    /// Weight W ≥ 0 of the edge-aware smoothness term (β_ds; scale s is weighted
    /// W / 2^s; 0 removes it) [default: 0.1, the paper's]. Fixed when the run
    /// starts; not with --supervision gt.
    #[arg(long, value_name = "W", value_parser = parse_weight_or_zero, allow_negative_numbers = true, conflicts_with = "resume")]
    pub smoothness: Option<f32>,
    /// What supervises the disparity: the stereo terms (self), the ground-truth
    /// depth of the data's proj_depth/groundtruth/image_02/ (gt; every frame needs
    /// it), or the stereo terms plus the ground-truth term (both). The VO terms
    /// stay in all. Fixed when the run starts.
    #[arg(long, value_enum, default_value = "self", conflicts_with = "resume")]
    pub supervision: vopyd::train::Supervision,
    /// Weight W > 0 of the ground-truth term (berHu of log disparity, summed over
    /// scales), with --supervision gt or both [default: 1].
    #[arg(long, value_name = "W", value_parser = parse_positive_weight, allow_negative_numbers = true, conflicts_with = "resume")]
    pub gt_weight: Option<f32>,
    /// Weight W ≥ 0 of the ground truth's gradient-matching term (Li & Snavely
    /// 2018: log-disparity differences 1 to 8 px apart against the ground
    /// truth's, on the full-size disparity), added to the ground-truth term;
    /// with --supervision gt or both [default: 0, berHu alone].
    #[arg(long, value_name = "W", value_parser = parse_weight_or_zero, allow_negative_numbers = true, conflicts_with = "resume")]
    pub gt_gradient: Option<f32>,
    /// The ground-truth term's penalty on each pixel's log-disparity residual:
    /// berhu (Laina et al.: L1 below a fifth of the batch's largest residual,
    /// quadratic above) or l1; with --supervision gt or both [default: berhu].
    #[arg(long, value_enum, value_name = "PENALTY", conflicts_with = "resume")]
    pub gt_loss: Option<vopyd::train::GtPenalty>,
    /// Extra weight W ≥ 0 of the pixels within 2 px of a ground-truth depth
    /// edge (the boundary metric's edges and window) in the ground-truth term:
    /// they weigh 1 + W in its mean, the others 1; with --supervision gt or
    /// both [default: 0, all pixels alike].
    #[arg(long, value_name = "W", value_parser = parse_weight_or_zero, allow_negative_numbers = true, conflicts_with = "resume")]
    pub gt_edge_weight: Option<f32>,
    /// The maps the ground-truth term judges: all (the final map and the
    /// estimator's three coarser levels, upsampled to the input size) or
    /// final (the final map alone, where the edges are drawn); with
    /// --supervision gt or both [default: all].
    #[arg(long, value_enum, value_name = "SCALES", conflicts_with = "resume")]
    pub gt_scales: Option<vopyd::train::GtScales>,
    /// Hold these parts of the network at their initial values and train the
    /// rest: autoencoder, estimator (PyD-Net's or Monodepth's encoder and
    /// decoder) or skip; repeat or separate by commas. For example
    /// `--freeze estimator` trains the VO branch alone on a trained estimator.
    /// Fixed when the run starts.
    #[arg(
        long,
        value_enum,
        value_name = "PART",
        value_delimiter = ',',
        conflicts_with = "resume"
    )]
    pub freeze: Vec<vopyd::train::NetPart>,
}

/// A weight from the command line: a finite number, at least 0 or above 0.
fn parse_weight(text: &str, allow_zero: bool) -> Result<f32, String> {
    let w: f32 = text
        .parse()
        .map_err(|_| format!("{text:?} is not a number"))?;
    match (w.is_finite(), allow_zero) {
        (true, true) if w >= 0.0 => Ok(w),
        (true, false) if w > 0.0 => Ok(w),
        _ if allow_zero => Err(format!("{text} is not a finite weight of at least 0")),
        _ => Err(format!("{text} is not a finite weight above 0")),
    }
}

fn parse_weight_or_zero(text: &str) -> Result<f32, String> {
    parse_weight(text, true)
}

fn parse_positive_weight(text: &str) -> Result<f32, String> {
    parse_weight(text, false)
}

/// Refuses loss flags that the chosen supervision would ignore, so that a
/// run never records a setting that did nothing.
fn check_loss_flags(args: &Args) -> Result<()> {
    use vopyd::train::Supervision;
    if args.supervision == Supervision::SelfSupervised {
        for (flag, given) in [
            ("--gt-weight", args.gt_weight.is_some()),
            ("--gt-gradient", args.gt_gradient.is_some()),
            ("--gt-loss", args.gt_loss.is_some()),
            ("--gt-edge-weight", args.gt_edge_weight.is_some()),
            ("--gt-scales", args.gt_scales.is_some()),
        ] {
            if given {
                bail!(
                    "{flag} shapes the ground-truth term, which only --supervision gt or both has"
                );
            }
        }
    }
    if args.supervision == Supervision::Gt {
        for (flag, given) in [
            ("--full-res-loss", args.full_res_loss),
            ("--smoothness", args.smoothness.is_some()),
        ] {
            if given {
                bail!(
                    "{flag} shapes the stereo terms, which --supervision gt replaces by the ground-truth term; use --supervision both to keep them"
                );
            }
        }
    }
    Ok(())
}

fn load_data(
    data: &Path,
    shape: Shape,
    points: vopyd::dataset::PointsSource,
    with_gt: bool,
) -> Result<TrainSet> {
    let dataset = Dataset::open(data)?;
    let bar = ProgressBar::new(dataset.frame_count() as u64).with_style(
        ProgressStyle::with_template("loading {bar:30} {pos}/{len} frames ({eta})")
            .expect("valid template"),
    );
    let set = if with_gt {
        TrainSet::load_with_gt(&dataset, shape, points, &|| bar.inc(1))?
    } else {
        TrainSet::load(&dataset, shape, points, &|| bar.inc(1))?
    };
    bar.finish_and_clear();
    eprintln!(
        "data: {} frames from {} sequences under {} at {shape}, {} points",
        set.samples.len(),
        dataset.sequences.len(),
        data.display(),
        points.folder()
    );
    Ok(set)
}

/// Runs `vopyd train`.
pub fn run(args: Args) -> Result<()> {
    // Data is read before a new run folder is made, so bad data leaves nothing behind.
    let (mut trainer, set, mut validation) = match &args.resume {
        Some(run_dir) => {
            let mut trainer = Trainer::resume_on(args.device, run_dir)?;
            if args.max_steps.is_some() {
                trainer.set_max_steps(args.max_steps)?;
            }
            let config = trainer.config();
            let val = if args.val.is_empty() {
                &config.val
            } else {
                &args.val
            };
            let validation =
                Validation::open(val, config.points, trainer.shape(), config.ablation)?;
            if !args.val.is_empty() {
                trainer.set_val(args.val.clone())?;
            }
            let s = trainer.state();
            eprintln!(
                "resuming {} after epoch {} of {} ({} steps)",
                run_dir.display(),
                s.epochs_done,
                trainer.config().epochs,
                s.steps_done
            );
            if trainer.finished() {
                eprintln!(
                    "{} has finished (step {} of its budget); nothing to do",
                    run_dir.display(),
                    s.steps_done
                );
                return write_outputs(&trainer, run_dir);
            }
            let config = trainer.config().clone();
            let set = load_data(
                &config.data,
                trainer.shape(),
                config.points,
                config.supervision.uses_gt(),
            )?;
            // Checkpoints before the reference baseline recorded the first sequence's.
            trainer.set_baseline_m(set.baseline_m);
            (trainer, set, validation)
        }
        None => {
            check_loss_flags(&args)?;
            let out = args
                .out
                .clone()
                .expect("clap requires --out without --resume");
            let data = args
                .data
                .clone()
                .expect("clap requires --data without --resume");
            let init = match &args.init {
                Some(path) => {
                    let mut weights = Weights::load(path)?;
                    if args.reinit_vo {
                        vopyd::train::vo_scale::reinit_vo_branch(&mut weights, args.seed);
                    }
                    weights
                }
                None => vopyd::train::initial_weights(args.variant, args.size),
            };
            let config = TrainConfig {
                variant: args.variant.name().into(),
                size: args.size.to_string(),
                epochs: args.epochs,
                batch: args.batch,
                learning_rate: args.lr,
                points: args.points.into(),
                seed: args.seed,
                data: data.clone(),
                init: args.init.clone(),
                reinit_vo: args.reinit_vo,
                checkpoint_every: args.checkpoint_every,
                max_steps: args.max_steps,
                val: args.val.clone(),
                ablation: vopyd::train::Ablation {
                    autoencoder: !args.no_autoencoder,
                    skip: !args.no_skip,
                    symmetric: !args.no_symmetric,
                },
                full_res_loss: args.full_res_loss,
                smoothness: args.smoothness.unwrap_or(LossWeights::default().smoothness),
                supervision: args.supervision,
                gt_weight: args.gt_weight.unwrap_or(DEFAULT_GT_WEIGHT),
                gt_gradient: args.gt_gradient.unwrap_or(0.0),
                gt_loss: args.gt_loss.unwrap_or_default(),
                gt_edge_weight: args.gt_edge_weight.unwrap_or(0.0),
                gt_scales: args.gt_scales.unwrap_or_default(),
                freeze: frozen_parts(&args.freeze),
            };
            // Bad loss settings are refused before the data is read.
            config.loss_options()?;
            let validation =
                Validation::open(&config.val, config.points, args.size, config.ablation)?;
            let set = load_data(
                &data,
                args.size,
                config.points,
                config.supervision.uses_gt(),
            )?;
            if set.samples.len() < config.batch {
                bail!(
                    "{}: {} frames is fewer than one batch of {}",
                    data.display(),
                    set.samples.len(),
                    config.batch
                );
            }
            let baseline = set.baseline_m;
            (
                Trainer::new_on(args.device, config, &init, baseline, &out)?,
                set,
                validation,
            )
        }
    };
    let run_dir = args
        .resume
        .clone()
        .or(args.out.clone())
        .expect("one of them is set");
    let config = trainer.config().clone();
    let steps = trainer.steps_per_epoch(&set);
    let remaining = trainer.remaining_steps(&set);
    eprintln!(
        "training {}{} at {} for {} epochs of {steps} steps{} (batch {}, lr {:e}; {}); checkpoint every {} in {}",
        config.variant,
        match config.freeze.as_slice() {
            [] => String::new(),
            parts => format!(
                " with its {} frozen",
                parts.iter().map(|p| p.name()).collect::<Vec<_>>().join(" and ")
            ),
        },
        config.size,
        config.epochs,
        match config.max_steps {
            Some(budget) => format!(", stopping at step {budget}"),
            None => String::new(),
        },
        config.batch,
        config.learning_rate,
        describe_loss(&config),
        match config.checkpoint_every {
            0 => "epoch".to_string(),
            n => format!("{n} steps"),
        },
        run_dir.display()
    );
    let bar = ProgressBar::new(remaining as u64).with_style(
        ProgressStyle::with_template("{bar:24} {pos}/{len} steps {elapsed} eta {eta}  {msg}")
            .expect("valid template"),
    );
    let started = Instant::now();
    // Validation is advisory: a set that fails to score is reported, and the
    // run, whose checkpoint is already saved, goes on.
    let score = |validation: &mut Option<Validation>, bar: &ProgressBar, step: usize| {
        let Some(v) = validation else { return };
        match v.score_checkpoint(&run_dir, step) {
            Ok(Some(line)) => log_line(bar, line),
            Ok(None) => {}
            Err(e) => log_line(
                bar,
                format!("validation at step {step} failed, training goes on: {e:#}"),
            ),
        }
    };
    while !trainer.finished() {
        let mean = trainer.run_epoch(&set, &mut |r| {
            if r.checkpointed {
                score(&mut validation, &bar, r.steps_done);
            }
            let t = &r.terms;
            let mut message = format!(
                "ep {}/{} L {:.4} ap {:.3} ds {:.3} lr {:.4} occ {:.3} in {:.4} out {:.4}",
                r.epoch + 1,
                config.epochs,
                t.total,
                t.appearance,
                t.smoothness,
                t.lr,
                t.occlusion,
                t.inner,
                t.outer
            );
            if config.supervision.uses_gt() {
                message += &format!(" gt {:.4}", t.gt);
            }
            // Without a terminal (a log file, systemd) the bar is hidden: print a line per tenth of an epoch.
            if bar.is_hidden() && (r.step + 1) % (r.steps_per_epoch / 10).max(1) == 0 {
                eprintln!(
                    "step {}/{} {message} ({:.0} s)",
                    r.step + 1,
                    r.steps_per_epoch,
                    started.elapsed().as_secs_f64()
                );
            }
            bar.set_message(message);
            bar.inc(1);
        })?;
        let state = trainer.state();
        let done = match state.steps_into_epoch {
            // The step budget ended this epoch early.
            0 => format!("epoch {}/{}", state.epochs_done, config.epochs),
            into => format!(
                "step {} (--max-steps), {into} steps into epoch {}/{}",
                state.steps_done,
                state.epochs_done + 1,
                config.epochs
            ),
        };
        let gt = if config.supervision.uses_gt() {
            format!(", gt {:.4}", mean.gt)
        } else {
            String::new()
        };
        let summary = format!(
            "{done}: mean loss {:.4} (appearance {:.4}, lr {:.4}, inner {:.4}, outer {:.4}{gt}), {:.0} s so far; checkpoint saved",
            mean.total,
            mean.appearance,
            mean.lr,
            mean.inner,
            mean.outer,
            started.elapsed().as_secs_f64()
        );
        log_line(&bar, summary);
        score(&mut validation, &bar, state.steps_done);
        write_chart(&run_dir)?;
    }
    bar.finish_and_clear();
    write_outputs(&trainer, &run_dir)
}

/// `--freeze`'s parts, each once, in the graph's order (so that a config
/// names the same setting one way).
fn frozen_parts(given: &[vopyd::train::NetPart]) -> Vec<vopyd::train::NetPart> {
    let mut parts = given.to_vec();
    parts.sort();
    parts.dedup();
    parts
}

/// The loss settings in a few words, for the run's first line.
fn describe_loss(config: &TrainConfig) -> String {
    let mut parts = vec![format!("supervision {}", config.supervision.name())];
    if config.supervision.uses_gt() {
        parts.push(format!("gt weight {}", config.gt_weight));
        if config.gt_loss != vopyd::train::GtPenalty::Berhu {
            parts.push(format!("gt loss {}", config.gt_loss.name()));
        }
        if config.gt_gradient > 0.0 {
            parts.push(format!("gt gradient {}", config.gt_gradient));
        }
        if config.gt_edge_weight > 0.0 {
            parts.push(format!("gt edge weight {}", config.gt_edge_weight));
        }
        if config.gt_scales != vopyd::train::GtScales::All {
            parts.push(format!("gt scales {}", config.gt_scales.name()));
        }
    }
    if config.supervision.uses_stereo() {
        parts.push(format!("smoothness {}", config.smoothness));
        if config.full_res_loss {
            parts.push("full-resolution loss".into());
        }
    }
    parts.join(", ")
}

/// Prints a line above the progress bar, or to stderr where the bar is hidden
/// (a log file, systemd).
fn log_line(bar: &ProgressBar, line: String) {
    if bar.is_hidden() {
        eprintln!("{line}");
    } else {
        bar.println(line);
    }
}

fn write_outputs(trainer: &Trainer, run_dir: &Path) -> Result<()> {
    if !trainer.deployable() {
        write_chart(run_dir)?;
        eprintln!(
            "{} trains VOPyD-Net with {}: the engines cannot run it, so no model.safetensors is written; evaluate the checkpoint with `vopyd eval --run {}`",
            run_dir.display(),
            trainer.config().ablation.describe(),
            run_dir.display()
        );
        return Ok(());
    }
    // The F32 model.safetensors is the last checkpoint's; only the F16 copy is new.
    let f32_path = run_dir.join("model.safetensors");
    let f16_path = run_dir.join("model.f16.safetensors");
    trainer.weights()?.save(&f16_path, StorageDtype::F16)?;
    write_chart(run_dir)?;
    eprintln!(
        "wrote {} (F32), {} (F16, for shipping), {} and {}",
        f32_path.display(),
        f16_path.display(),
        run_dir.join("losses.csv").display(),
        run_dir.join("losses.png").display()
    );
    Ok(())
}

fn write_chart(run_dir: &Path) -> Result<()> {
    let rows = vopyd::train::trainer::read_log(&run_dir.join("losses.csv"))?;
    crate::train_chart::loss_chart(&rows, &run_dir.join("losses.png"))
        .with_context(|| format!("cannot draw {}", run_dir.join("losses.png").display()))
}
