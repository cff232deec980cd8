//! `train` end to end on a tiny dataset: the loss falls, checkpoints resume to the same bytes
//! as an uninterrupted run, and a model file the run writes loads for inference.

use std::path::Path;

use matany_models::compact::{CompactModel, Role};
use matany_train::dataset::{DatasetOptions, KindMix, write_dataset};
use matany_train::train::{Timesteps, TrainOptions, train};

fn dataset(dir: &Path) {
    let opts = DatasetOptions {
        objects: 2,
        seed: 3,
        view_size: 32,
        uv_size: 32,
        shard_objects: 2,
        mix: KindMix { light_less: 1.0, de_lit: 0.0, texture_less: 0.0, realistic: 0.0, unrealistic: 0.0 },
        ..DatasetOptions::default()
    };
    write_dataset(dir, &opts, &|_, _| true).expect("dataset");
}

fn options(data: &Path, out: &Path, steps: usize) -> TrainOptions {
    TrainOptions {
        role: Role::Estimator,
        data: data.to_path_buf(),
        out: out.to_path_buf(),
        steps,
        batch: 2,
        // High, because the first 200 steps warm the rate up linearly from zero.
        lr: 2e-2,
        seed: 9,
        checkpoint_every: 1000,
        sample_every: 0,
        render_weight: 0.5,
        x0_weight: 1.0,
        crop: 0,
        timesteps: Timesteps::Final,
        init: None,
        prefetch: true,
    }
}

fn losses(out: &Path) -> Vec<f32> {
    std::fs::read_to_string(out.join("loss.csv"))
        .expect("loss.csv")
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).and_then(|v| v.parse().ok()).expect("a loss"))
        .collect()
}

#[test]
fn the_loss_falls_and_a_resumed_run_is_the_uninterrupted_one() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    dataset(&data);
    // Uninterrupted: 12 steps.
    let whole = dir.path().join("whole");
    let mut seen = Vec::new();
    train(&options(&data, &whole, 12), &mut |r| {
        seen.push(r.step);
        assert!(r.phases.total() > 0.0 && r.phases.total() <= r.seconds + 1e-6, "phases {:?} within {} s", r.phases, r.seconds);
        true
    })
    .expect("training");
    assert_eq!(seen, (1..=12).collect::<Vec<_>>());
    let l = losses(&whole);
    assert_eq!(l.len(), 12);
    // Fitting the same two objects over and over: the last steps' loss is well below the
    // first steps' (a model that did not learn keeps its loss).
    let (first, last) = (l[..3].iter().sum::<f32>() / 3.0, l[9..].iter().sum::<f32>() / 3.0);
    assert!(last < 0.8 * first, "loss {first:.4} → {last:.4}");
    // Interrupted after 5 steps (the callback says stop), then resumed to 12.
    let parts = dir.path().join("parts");
    let stopped = train(&options(&data, &parts, 12), &mut |r| r.step < 5);
    assert!(stopped.is_err(), "a stop is reported as cancelled");
    train(&options(&data, &parts, 12), &mut |_| true).expect("resumed");
    assert_eq!(losses(&whole), losses(&parts), "the same losses step by step");
    let read = |p: &Path| std::fs::read(p.join("model.safetensors")).expect("model file");
    assert!(read(&whole) == read(&parts), "resuming gives the same weights, bit for bit");
    // The model file is a working estimator.
    let model = CompactModel::load(Role::Estimator, &whole.join("model.safetensors"), &candle_core::Device::Cpu).expect("loads");
    assert_eq!(model.role, Role::Estimator);
}

#[test]
fn batches_drawn_ahead_on_another_thread_are_the_batches_drawn_in_turn() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    dataset(&data);
    let run = |name: &str, prefetch: bool| {
        let out = dir.path().join(name);
        // Several timesteps and crops, so that a batch drawn for the wrong step, or from a
        // stream left in another state, changes the losses.
        let opts = TrainOptions { prefetch, timesteps: Timesteps::All, crop: 24, ..options(&data, &out, 6) };
        train(&opts, &mut |_| true).expect("training");
        (losses(&out), std::fs::read(out.join("model.safetensors")).expect("model file"))
    };
    let (ahead, in_turn) = (run("ahead", true), run("in-turn", false));
    assert_eq!(ahead.0, in_turn.0, "the same losses step by step");
    assert!(ahead.1 == in_turn.1, "the same weights, bit for bit");
    // The steps differ from each other: a run that drew one batch for every step would
    // still agree with itself.
    assert!(ahead.0.windows(2).all(|w| w[0] != w[1]), "losses {:?}", ahead.0);
}

#[test]
fn a_run_starts_from_given_weights_and_refuses_a_mismatched_file() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    dataset(&data);
    // One step from another run's weights: its first loss is the other run's last level,
    // far below a fresh start's.
    let first = dir.path().join("first");
    train(&options(&data, &first, 12), &mut |_| true).expect("training");
    let second = dir.path().join("second");
    let mut o = options(&data, &second, 1);
    o.init = Some(first.join("model.safetensors"));
    train(&o, &mut |_| true).expect("from given weights");
    let (fresh, warm) = (losses(&first)[0], losses(&second)[0]);
    assert!(warm < 0.8 * fresh, "started from trained weights: {warm:.4} vs a fresh start's {fresh:.4}");
    let mut o = options(&data, &dir.path().join("third"), 1);
    let refiner_like = dir.path().join("bad.safetensors");
    candle_core::safetensors::save(
        &std::collections::HashMap::from([(
            "unet.conv_in.weight".to_string(),
            candle_core::Tensor::zeros((1, 1), candle_core::DType::F32, &candle_core::Device::Cpu).unwrap(),
        )]),
        &refiner_like,
    )
    .unwrap();
    o.init = Some(refiner_like.clone());
    let e = train(&o, &mut |_| true).expect_err("refused").to_string();
    assert!(e.contains("bad.safetensors"), "{e}");
}
