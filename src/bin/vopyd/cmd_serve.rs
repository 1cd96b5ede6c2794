//! `vopyd serve`: the shared-memory depth service (docs/ipc.md).

use crate::common;
use anyhow::{Context, Result};
use std::path::PathBuf;
use std::time::Duration;
use vopyd::engine::{Backend, Precision};
use vopyd::ipc::Limits;
use vopyd::model::Variant;
use vopyd::notify::Notifier;
use vopyd::pipeline::{FrameOptions, FrameRunner};
use vopyd::service::config::{Invalid, Output, OutputSize};
use vopyd::service::{stats, Config, Ports, Server, ServerSettings, Shutdown};

/// Flags of `vopyd serve`; each overrides the same key of the config file.
#[derive(clap::Args)]
pub struct Args {
    /// TOML configuration (docs/ipc.md lists the keys); flags override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// service.name: prefix of the service names NAME/frames and NAME/depth.
    #[arg(long)]
    pub name: Option<String>,
    /// model.weights: safetensors file (default: the shipped trained model of model.variant).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// model.variant served without a weights file: vopydnet, pydnet, monodepth or vomonodepth.
    #[arg(long)]
    pub variant: Option<Variant>,
    /// model.seeded = true: seeded, untrained weights (right speed, meaningless depth).
    #[arg(long, conflicts_with = "weights")]
    pub seeded: bool,
    /// model.height and model.width as HEIGHTxWIDTH.
    #[arg(long, value_parser = common::parse_shape)]
    pub size: Option<vopyd::model::Shape>,
    /// model.baseline_m.
    #[arg(long)]
    pub baseline: Option<f32>,
    /// model.max_depth_m.
    #[arg(long)]
    pub max_depth: Option<f32>,
    /// engine.backend.
    #[arg(long, value_enum)]
    pub backend: Option<Backend>,
    /// engine.precision.
    #[arg(long, value_enum)]
    pub precision: Option<Precision>,
    /// engine.device.
    #[arg(long)]
    pub device: Option<u32>,
    /// engine.post_processing = true.
    #[arg(long)]
    pub pp: bool,
    /// engine.refine_edges = true (the default).
    #[arg(long, overrides_with = "no_refine_edges")]
    pub refine_edges: bool,
    /// engine.refine_edges = false: the network's map as it is.
    #[arg(long, overrides_with = "refine_edges")]
    pub no_refine_edges: bool,
    /// service.output.
    #[arg(long, value_enum)]
    pub output: Option<Output>,
    /// service.output_size: network (the network's grid) or camera (the frame's size; docs/ipc.md).
    #[arg(long, value_enum)]
    pub output_size: Option<OutputSize>,
    /// service.invalid: clamp (max depth) or nan (NaN without an estimate, +Inf beyond max depth).
    #[arg(long, value_enum)]
    pub invalid: Option<Invalid>,
    /// service.max_frame_bytes.
    #[arg(long)]
    pub max_frame_bytes: Option<u64>,
    /// service.max_points.
    #[arg(long)]
    pub max_points: Option<u32>,
    /// service.queue.
    #[arg(long)]
    pub queue: Option<usize>,
    /// service.stats_interval_s.
    #[arg(long)]
    pub stats_interval: Option<f64>,
    /// service.stats_file.
    #[arg(long)]
    pub stats_file: Option<PathBuf>,
}

impl Args {
    /// The config file with the flags applied, checked.
    pub fn config(&self) -> Result<Config> {
        let mut c = match &self.config {
            Some(path) => Config::load(path)?,
            None => Config::default(),
        };
        if let Some(v) = &self.name {
            c.service.name = v.clone();
        }
        if let Some(v) = &self.weights {
            c.model.weights = Some(v.clone());
        }
        if let Some(v) = self.variant {
            c.model.variant = v;
        }
        if self.seeded {
            c.model.seeded = true;
        }
        if let Some(v) = self.size {
            (c.model.height, c.model.width) = (Some(v.height()), Some(v.width()));
        }
        if let Some(v) = self.baseline {
            c.model.baseline_m = Some(v);
        }
        if let Some(v) = self.max_depth {
            c.model.max_depth_m = v;
        }
        if let Some(v) = self.backend {
            c.engine.backend = v;
        }
        if let Some(v) = self.precision {
            c.engine.precision = v;
        }
        if let Some(v) = self.device {
            c.engine.device = v;
        }
        if self.pp {
            c.engine.post_processing = true;
        }
        if self.refine_edges {
            c.engine.refine_edges = true;
        }
        if self.no_refine_edges {
            c.engine.refine_edges = false;
        }
        if let Some(v) = self.output {
            c.service.output = v;
        }
        if let Some(v) = self.output_size {
            c.service.output_size = v;
        }
        if let Some(v) = self.invalid {
            c.service.invalid = v;
        }
        if let Some(v) = self.max_frame_bytes {
            c.service.max_frame_bytes = v;
        }
        if let Some(v) = self.max_points {
            c.service.max_points = v;
        }
        if let Some(v) = self.queue {
            c.service.queue = v;
        }
        if let Some(v) = self.stats_interval {
            c.service.stats_interval_s = v;
        }
        if let Some(v) = &self.stats_file {
            c.service.stats_file = Some(v.clone());
        }
        c.validate()?;
        Ok(c)
    }
}

/// Runs `vopyd serve`.
pub fn run(args: Args) -> Result<()> {
    quiet_iceoryx2();
    let c = args.config()?;
    let variant = c.model.variant;
    let (weights, origin) = match &c.model.weights {
        Some(path) => (common::load_weights(path)?, path.display().to_string()),
        None if c.model.seeded => {
            let shape = match vopyd::sample::trained(variant) {
                Ok((trained, _)) => c.shape(&trained),
                Err(_) => c.shape_or_default(),
            };
            eprintln!(
                "vopyd serve: model.seeded = true: serving seeded, untrained {variant} weights (right speed, meaningless depth)"
            );
            let seeded = vopyd::sample::seeded_weights(variant, shape);
            (seeded, "seeded weights".to_string())
        }
        None => {
            let (trained, origin) = vopyd::sample::trained(variant)?;
            (trained, origin.to_string())
        }
    };
    let shape = c.shape(&weights);
    eprintln!(
        "vopyd serve: serving {} from {origin} at {shape}{}",
        weights.variant(),
        match weights.trained_size() {
            Some(size) => format!(" (trained at {size})"),
            None => String::new(),
        }
    );
    let options = FrameOptions {
        baseline_m: c.model.baseline_m.unwrap_or(weights.baseline_m()),
        max_depth_m: c.model.max_depth_m,
        post_process: c.engine.post_processing,
    };
    let mut spec = c.engine_spec(shape);
    let (backend, note) = vopyd::engines::resolve(spec.backend);
    if let Some(note) = note {
        eprintln!("vopyd serve: engine.{note}");
    }
    spec.backend = backend;
    let mut engine = vopyd::engines::build(&spec, weights)?;
    let info = engine.info();
    // systemd must not see READY before the engine has really run a frame:
    // the first one pays for lazy allocations, caches and (on the GPU)
    // pipeline compilation.
    let warmup = warm_up(engine.as_mut(), &options)?;
    let stats_file = c
        .service
        .stats_file
        .clone()
        .unwrap_or_else(|| stats::default_stats_path(&c.service.name));
    let settings = ServerSettings {
        name: c.service.name.clone(),
        limits: Limits {
            max_frame_bytes: c.service.max_frame_bytes,
            max_points: c.service.max_points,
        },
        queue: c.service.queue,
        output: c.service.output,
        options,
        stats_interval: Duration::from_secs_f64(c.service.stats_interval_s),
        stats_file: stats_file.clone(),
    };
    let ros = c.ros_output();
    let ports =
        Ports::open_for(&settings, shape.pixels(), &ros).context("cannot start the service")?;
    let mut server = Server::new(engine.as_mut(), settings).with_output(ros);
    eprintln!(
        "vopyd serve: {name}/frames -> {name}/depth ({output}{ros}), {variant} {backend} on {device} ({precision}) at {h}x{w}{pp}; stats in {stats}",
        name = c.service.name,
        output = match c.service.output {
            Output::Depth => "depth in metres",
            Output::Disparity => "disparity",
        },
        ros = match (ros.size, ros.invalid) {
            (OutputSize::Network, Invalid::Clamp) => "",
            (OutputSize::Camera, Invalid::Clamp) => " at the frame's size",
            (OutputSize::Network, Invalid::Nan) => ", NaN/+Inf where invalid",
            (OutputSize::Camera, Invalid::Nan) => " at the frame's size, NaN/+Inf where invalid",
        },
        variant = info.variant,
        backend = info.backend,
        device = info.device,
        precision = info.precision,
        h = shape.height(),
        w = shape.width(),
        pp = common::post_steps(options.post_process, c.engine.refine_edges),
        stats = stats_file.display(),
    );
    eprintln!(
        "vopyd serve: warm-up frame took {:.1} ms",
        warmup.as_secs_f64() * 1e3
    );
    let mut notifier = Notifier::from_env();
    if let Some(timeout) = notifier.watchdog_timeout() {
        eprintln!(
            "vopyd serve: systemd watchdog {:.1} s; pinging every {:.1} s",
            timeout.as_secs_f64(),
            timeout.as_secs_f64() / 2.0
        );
    }
    // The services are open and the engine has run a frame: clients may come.
    notifier.ready(&format!(
        "ready after a {:.1} ms warm-up frame; serving {}/frames",
        warmup.as_secs_f64() * 1e3,
        c.service.name
    ));
    let Shutdown::Terminated = server.run(&ports, &mut notifier)?;
    eprintln!(
        "vopyd serve: termination request (SIGTERM or SIGINT) received; exiting after \
         publishing the frame in flight, if any"
    );
    Ok(())
}

/// Runs the embedded sample frame once; returns how long it took.
fn warm_up(engine: &mut dyn vopyd::engine::Engine, options: &FrameOptions) -> Result<Duration> {
    let image = common::ImageFile::decode(vopyd::sample::FRAME_PNG, vopyd::sample::ORIGIN)?;
    let points = vopyd::prep::parse_points(vopyd::sample::POINTS_TXT, vopyd::sample::ORIGIN)?;
    let started = std::time::Instant::now();
    FrameRunner::new()
        .run(
            engine,
            &image.view(),
            &points,
            vopyd::prep::PointsFrame::Camera,
            &vopyd::sample::INTRINSICS,
            options,
        )
        .context("the warm-up frame failed")?;
    Ok(started.elapsed())
}

/// iceoryx2 warns on stderr that it runs without a config file; that is the
/// intended setup, so only its errors are shown unless IOX2_LOG_LEVEL says otherwise.
pub fn quiet_iceoryx2() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
}
