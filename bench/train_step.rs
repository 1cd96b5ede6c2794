//! Where one training step's time goes: `cargo bench --features train --bench train_step -- DATA [SIZE...]`.
//!
//! For each variant and size (default 128x256 and 256x512) it runs warm-up
//! steps, then reports the median seconds of data, forward, loss, backward and
//! optimiser over the timed steps, and images per second. Threads come from
//! RAYON_NUM_THREADS (burn's CPU backend runs on rayon's global pool), so run
//! it once per thread count, side by side with nothing else, or say what else ran.
//! Environment: STEPS (timed steps, default 5), BATCH (default 4), VARIANTS
//! (comma-separated, default `pydnet,vopydnet`; the ResNet ones are
//! `monodepth,vomonodepth`), DEVICES (comma-separated `vopyd train --device`
//! values, default `cpu`; `libtorch` needs `--features train-tch`), each
//! device's rows side by side in one run.

use clap::ValueEnum;
use std::path::PathBuf;
use vopyd::dataset::{Dataset, PointsSource};
use vopyd::model::{Shape, Variant};
use vopyd::train::data::Augment;
use vopyd::train::trainer::StepTimes;
use vopyd::train::TrainDevice;
use vopyd::train::{TrainConfig, TrainSet, Trainer};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1).filter(|a| a != "--bench");
    let data = PathBuf::from(args.next().ok_or_else(|| {
        anyhow::anyhow!("usage: train_step DATA [HxW ...] (a `vopyd synth` folder)")
    })?);
    let mut sizes: Vec<Shape> = args.map(|s| Shape::parse(&s)).collect::<Result<_, _>>()?;
    if sizes.is_empty() {
        sizes = vec![Shape::new(128, 256)?, Shape::new(256, 512)?];
    }
    let (steps, batch) = (env("STEPS", 5), env("BATCH", 4));
    let variants: Vec<Variant> = std::env::var("VARIANTS")
        .unwrap_or_else(|_| "pydnet,vopydnet".into())
        .split(',')
        .map(|v| v.parse().map_err(anyhow::Error::msg))
        .collect::<anyhow::Result<_>>()?;
    let devices: Vec<TrainDevice> = std::env::var("DEVICES")
        .unwrap_or_else(|_| "cpu".into())
        .split(',')
        .map(|d| TrainDevice::from_str(d, true).map_err(anyhow::Error::msg))
        .collect::<anyhow::Result<_>>()?;
    let threads = rayon::current_num_threads();
    let dataset = Dataset::open(&data)?;
    println!("| variant | device | size | batch | threads | data | forward | loss | backward | optimiser | step s | images/s |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for shape in sizes {
        let set = TrainSet::load(&dataset, shape, PointsSource::Stereo, &|| {})?;
        anyhow::ensure!(set.samples.len() >= batch, "need at least {batch} frames");
        for (&variant, &device) in variants
            .iter()
            .flat_map(|v| devices.iter().map(move |d| (v, d)))
        {
            let tmp = tempfile::tempdir()?;
            let config = TrainConfig {
                variant: variant.name().into(),
                size: shape.to_string(),
                epochs: 1,
                batch,
                learning_rate: 1e-4,
                points: PointsSource::Stereo,
                seed: 0,
                data: data.clone(),
                init: None,
                reinit_vo: false,
                checkpoint_every: 0,
                max_steps: None,
                ablation: Default::default(),
                val: Vec::new(),
                full_res_loss: false,
                smoothness: vopyd::train::LossWeights::default().smoothness,
                supervision: Default::default(),
                gt_weight: vopyd::train::trainer::DEFAULT_GT_WEIGHT,
                gt_gradient: 0.0,
                gt_loss: Default::default(),
                gt_edge_weight: 0.0,
                gt_scales: Default::default(),
                freeze: Vec::new(),
            };
            let init = vopyd::train::initial_weights(variant, shape);
            let mut trainer = Trainer::new_on(
                device,
                config,
                &init,
                set.baseline_m,
                &tmp.path().join("run"),
            )?;
            let augments = vec![Augment::NONE; batch];
            let mut times: Vec<StepTimes> = Vec::new();
            for step in 0..steps + 1 {
                let indices: Vec<usize> = (0..batch)
                    .map(|i| (step * batch + i) % set.samples.len())
                    .collect();
                let (_, t) = trainer.step_timed(&set, &indices, &augments, 1e-4);
                if step > 0 {
                    times.push(t);
                }
            }
            let m = |f: fn(&StepTimes) -> f64| median(times.iter().map(f).collect());
            let total = m(StepTimes::total);
            println!(
                "| {variant} | {device:?} | {shape} | {batch} | {threads} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {total:.3} | {:.2} |",
                m(|t| t.data),
                m(|t| t.forward),
                m(|t| t.loss),
                m(|t| t.backward),
                m(|t| t.optimizer),
                batch as f64 / total
            );
        }
    }
    Ok(())
}
