//! The training loop (§4 Training): Adam, learning rate 10⁻⁴ decayed ×0.9 every 20,000 iterations,
//! batch 64; on-the-fly rasters from a prefetching loader; atomic checkpoints with exact resume;
//! validation, early stopping; fine-tuning an Eq. 5 model from an Eq. 2 one; optionally a moving
//! average of the weights as the model validated and saved ([`super::average`]).

use actorcast_kernels::adam_optimizer;
use actorcast_kernels::on_cpu_pool;
use std::ops::ControlFlow;
use std::path::Path;
use std::time::Instant;

use actorcast_scene::write_atomic;
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};

use super::average;
use super::checkpoint::{Resumed, RunState, latest_checkpoint, resume, write_checkpoint};
use super::collective::{Collective, all_reduce_step, rank_range, rank_slice, world};
use super::config::{TrainConfig, TrainProgress, TrainReport, ValMetrics};
use super::data::{BatchSource, Loader, spread_batches};
use super::fine_tune::{fine_tune_init, sigma_prior};
use super::loss::{self, scalar};
use super::parallel::data_parallel_grads;
use crate::batch::{HostBatch, to_tensors};
use crate::error::ZooError;
use crate::model_dir::save_model_dir;
use crate::models::{DropoutMode, ModelConfig, TrajectoryNet};
use crate::seed::mix;

/// Trains on a [`crate::Dataset`] (or any [`BatchSource`]); see [`train_source`].
pub fn train(
    model: &ModelConfig,
    cfg: &TrainConfig,
    train_set: &crate::Dataset,
    val_set: Option<&crate::Dataset>,
    out_dir: &Path,
    progress: &mut dyn FnMut(&TrainProgress) -> ControlFlow<()>,
) -> Result<TrainReport, ZooError> {
    train_source(model, cfg, train_set, val_set.map(|v| v as &dyn BatchSource), out_dir, progress)
}

/// Trains `model` on `train_set`, writing checkpoints under `out_dir/checkpoints/` and the final model
/// to `out_dir/model/`. The callback runs after every step; returning `ControlFlow::Break` stops the
/// run at once (like a kill: the latest checkpoint stays, and `resume` continues from it), giving
/// [`ZooError::Interrupted`].
///
/// In a job of several ranks ([`crate::collective::world`]), every rank calls this with the same
/// arguments and data: each trains on its share of every batch, the gradients are summed over the
/// ranks, and rank 0 alone writes under `out_dir` ([`crate::collective`]). A callback that stops
/// the run must stop it on every rank.
pub fn train_source(
    model: &ModelConfig,
    cfg: &TrainConfig,
    train_set: &dyn BatchSource,
    val_set: Option<&dyn BatchSource>,
    out_dir: &Path,
    progress: &mut dyn FnMut(&TrainProgress) -> ControlFlow<()>,
) -> Result<TrainReport, ZooError> {
    model.validate()?;
    cfg.validate()?;
    if cfg.state_noise_m > 0.0 && !model.reads_past_positions() {
        return Err(ZooError::config(
            "train config",
            "state_noise_m",
            "the model's state input has no past positions to add noise to (use_state with state_history ≥ 1)".to_string(),
        ));
    }
    check_source("train", train_set, model)?;
    if let Some(v) = val_set {
        check_source("val", v, model)?;
    }
    let with_prior;
    let model = match sigma_prior(model, cfg, val_set.unwrap_or(train_set))? {
        Some((prior, cross)) => {
            with_prior = ModelConfig { sigma_prior: Some(prior), sigma_prior_cross: cross, ..model.clone() };
            &with_prior
        }
        None => model,
    };
    let world = world();
    let (rank, ranks) = (world.rank(), world.size());
    // Rank 0 writes; a rank given an output folder of its own (the pipeline's `ranks/<r>/`) writes
    // its copy of the model and report there too (checkpoints stay rank 0's).
    let own_dir = !shares_rank0_dir(&*world, out_dir)?; // a collective: every rank calls it
    let writer = rank == 0 || own_dir;
    if writer {
        std::fs::create_dir_all(out_dir).map_err(|e| ZooError::io(out_dir, "creating", e))?;
    }
    let ckpt_root = out_dir.join("checkpoints");
    let devices = cfg.device_list().into_iter().map(|k| k.device().map(|d| d.autodiff())).collect::<Result<Vec<_>, _>>()?;
    let ad = devices[0].clone();

    let optim: ModuleOptimizer = adam_optimizer(cfg.adam_epsilon as f32, cfg.grad_clip_norm.map(|c| c as f32));
    let latest = if cfg.resume { shared_latest(&*world, &ckpt_root)? } else { None };
    let (net, mut st, mut optim, mut best_net, mut average, resumed_from) = match latest {
        Some(dir) => {
            let Resumed { net, state: st, optim, best, average } = resume(&dir, model, cfg, &ad, optim)?;
            if st.ranks != ranks {
                return Err(ZooError::config(
                    dir.join("state.json").display().to_string(),
                    "ranks",
                    format!("the checkpoint was trained on {} rank(s); resume it on as many, not {ranks}", st.ranks),
                ));
            }
            let from = Some(st.iteration);
            (net, st, optim, best, average, from)
        }
        None => {
            let (net, st) = fresh(model, cfg, &ad, ranks)?;
            (net, st, optim, None, None, None)
        }
    };
    let local_devices = devices.len();
    // A fine-tune's weight average starts at the trained weights it starts from (`average.rs`).
    let fine_tune_average = average::starts_at_init(cfg);
    if fine_tune_average && average.is_none() && st.iteration == 0 {
        average = Some(net.valid());
    }

    let mut slot = Some(net);
    let started = Instant::now();
    let mut samples_done = 0usize;
    let mut collective_seconds = 0.0;
    // A checkpoint taken when early stopping ended its run is a finished run: resuming it trains no
    // further (the loop below checks the patience only after a validation).
    let mut stopped_early = resumed_from.is_some() && cfg.patience.is_some_and(|p| st.since_best >= p);
    'epochs: while st.iteration < cfg.iterations && !stopped_early {
        let batches = train_set.epoch_batches(cfg.global_batch() * ranks, cfg.seed, st.epoch);
        let start = st.batch_in_epoch.min(batches.len());
        let remaining = (cfg.iterations - st.iteration) as usize;
        let planned: Vec<&Vec<usize>> = batches[start..].iter().take(remaining).collect();
        // Each batch's global size (the mean's denominator) and this rank's share of it.
        let totals: Vec<usize> = planned.iter().map(|b| b.len()).collect();
        let todo: Vec<Vec<usize>> = planned.iter().map(|b| rank_slice(b, rank, ranks).to_vec()).collect();
        // The augmentation's frame rotations, by position in the global batch (this rank's share).
        let rotations: Vec<Vec<f64>> = if cfg.rotation_deg > 0.0 {
            (0..planned.len())
                .map(|k| rank_range(totals[k], rank, ranks).map(|j| cfg.frame_rotation(st.iteration + k as u64, j)).collect())
                .collect()
        } else {
            Vec::new()
        };
        if let Some(short) = totals.iter().find(|&&n| n < ranks) {
            return Err(ZooError::data(
                "train",
                format!("a batch of {short} sample(s) cannot be shared by {ranks} ranks: the data set needs at least one sample a rank"),
            ));
        }
        let mut interrupted = false;
        let result: Result<(), ZooError> = std::thread::scope(|scope| {
            let loader = Loader::spawn_turned(scope, train_set, todo, rotations, cfg.loader_threads, cfg.prefetch);
            for (k, hb) in loader.enumerate() {
                let mut hb = hb?;
                let total = totals[k];
                let iteration = st.iteration;
                add_state_noise(&mut hb, cfg, model, iteration, rank_range(total, rank, ranks));
                let lr = cfg.learning_rate_at(iteration);
                let Some(cur) = slot.take() else {
                    return Err(ZooError::Interrupted("network lost after a failed step".into()));
                };
                // Dropout masks depend only on (seed, iteration, global replica): a resumed run, and a job
                // of N ranks against one process of N replicas, draw the same ones.
                let seed = |i: usize| {
                    let replica = (rank * local_devices + i) as u64;
                    mix(cfg.seed.wrapping_add(replica.wrapping_mul(0xA076_1D64_78BD_642F)), iteration)
                };
                let optim_ref = &mut optim;
                let collective_ref = &mut collective_seconds;
                let (net, loss_value) = on_cpu_pool(&devices[0], || -> Result<(TrajectoryNet, f64), ZooError> {
                    let (grads, loss_value) = data_parallel_grads(&cur, &hb, &devices, &seed, total)?;
                    let t = Instant::now();
                    let (grads, loss_value) = all_reduce_step(&*world, &cur, grads, loss_value, iteration)?;
                    if ranks > 1 {
                        *collective_ref += t.elapsed().as_secs_f64();
                    }
                    if !loss_value.is_finite() {
                        return Err(ZooError::Output(format!("training loss is {loss_value} at iteration {iteration}")));
                    }
                    // The module moves into the step (no clone), so unshared tensors are updated in place.
                    Ok((optim_ref.step(lr, cur, grads), loss_value))
                })?;
                // A fresh network's weight average starts at the first step's weights (burn draws the
                // initial ones lazily, inside that step's forward pass).
                if let Some(d) = cfg.weight_average {
                    average = Some(match average.take() {
                        Some(a) => average::blend(a, &net, average::decay_at(d, iteration, fine_tune_average)),
                        None => net.valid(),
                    });
                }
                st.iteration += 1;
                st.batch_in_epoch += 1;
                samples_done += total;
                st.recent_losses.push(loss_value);
                if st.recent_losses.len() > 100 {
                    st.recent_losses.remove(0);
                }
                let done = st.iteration >= cfg.iterations;
                let mut val = None;
                if let Some(v) = val_set
                    && (st.iteration % cfg.val_every == 0 || done)
                {
                    // The network validated, selected and saved: the weight average when the run keeps one.
                    // `valid()` snapshots the weights and batch-norm running statistics (a clone would share
                    // the running statistics, which later steps keep updating).
                    let candidate = match &average {
                        Some(a) => a.valid(),
                        None => net.valid(),
                    };
                    let m = validate_in(&*world, &candidate, v, cfg, st.iteration)?;
                    st.history.push(m);
                    if st.best.is_none_or(|b| cfg.select_by.key(&m) < cfg.select_by.key(&b)) {
                        st.best = Some(m);
                        st.since_best = 0;
                        best_net = Some(candidate);
                    } else {
                        st.since_best += 1;
                    }
                    if cfg.patience.is_some_and(|p| st.since_best >= p) {
                        stopped_early = true;
                    }
                    val = Some(m);
                }
                let mut checkpoint = None;
                if rank == 0 && (st.iteration % cfg.checkpoint_every == 0 || done || stopped_early) {
                    checkpoint = Some(write_checkpoint(&ckpt_root, &st, &net, &optim, best_net.as_ref(), average.as_ref())?);
                }
                let secs = started.elapsed().as_secs_f64();
                let p = TrainProgress {
                    iteration: st.iteration,
                    total: cfg.iterations,
                    epoch: st.epoch,
                    loss: loss_value,
                    learning_rate: lr,
                    samples_per_sec: samples_done as f64 / secs.max(1e-9),
                    val,
                    checkpoint,
                };
                slot = Some(net);
                if progress(&p).is_break() {
                    interrupted = true;
                    return Ok(());
                }
                if done || stopped_early {
                    return Ok(());
                }
            }
            Ok(())
        });
        result?;
        if interrupted {
            return Err(ZooError::Interrupted(format!("stopped by the caller after iteration {}", st.iteration)));
        }
        if st.iteration >= cfg.iterations || stopped_early {
            break 'epochs;
        }
        st.epoch += 1;
        st.batch_in_epoch = 0;
    }
    let done = Done { resumed_from, stopped_early, samples_done, started, ranks, collective_seconds };
    // Without validation the saved model is the last weights, or their average when the run keeps one.
    let last = average.or_else(|| slot.map(|n| n.valid()));
    finish(out_dir, writer, best_net, last, st, done)
}

/// Whether `out_dir` is rank 0's output folder (rank 0's absolute path is broadcast).
fn shares_rank0_dir(world: &dyn Collective, out_dir: &Path) -> Result<bool, ZooError> {
    if world.size() == 1 {
        return Ok(true);
    }
    let mine = std::path::absolute(out_dir).map_err(|e| ZooError::io(out_dir, "resolving", e))?;
    // Compared as the (lossy) text sent, so a non-UTF-8 path still matches itself.
    let rank0 = rank0_path(world, Some(&mine), "rank 0's output folder")?;
    Ok(rank0.is_some_and(|p| p.to_string_lossy() == mine.to_string_lossy()))
}

/// The latest checkpoint under `root` as rank 0 sees it, on every rank (rank 0's path is
/// broadcast, so every rank resumes from the same one).
fn shared_latest(world: &dyn Collective, root: &Path) -> Result<Option<std::path::PathBuf>, ZooError> {
    let mine = if world.rank() == 0 { latest_checkpoint(root)? } else { None };
    if world.size() == 1 {
        return Ok(mine);
    }
    rank0_path(world, mine.as_deref(), "the latest checkpoint's path")
}

/// Rank 0's `path` (or its `None`) on every rank.
fn rank0_path(world: &dyn Collective, path: Option<&Path>, what: &str) -> Result<Option<std::path::PathBuf>, ZooError> {
    let mut bytes = path.map(|p| p.to_string_lossy().into_owned().into_bytes()).unwrap_or_default();
    world.broadcast(&mut bytes, what)?;
    let path = String::from_utf8(bytes).map_err(|_| ZooError::Collective(format!("{what}: rank 0's path is not UTF-8")))?;
    Ok((!path.is_empty()).then(|| std::path::PathBuf::from(path)))
}

/// A new run's network (seeded; fine-tuned from `cfg.init_from` when set) and state.
fn fresh(model: &ModelConfig, cfg: &TrainConfig, device: &Device, ranks: usize) -> Result<(TrajectoryNet, RunState), ZooError> {
    device.seed(cfg.seed);
    let net = match &cfg.init_from {
        Some(dir) => fine_tune_init(model, dir, device)?,
        None => model.init(device),
    };
    // burn draws parameters lazily, at their first use: here, the first training step's forward
    // pass. Until dropout masks left the device RNG, the trainer seeded it with `mix(seed, 0)` just
    // before that pass, so every seeded run drew its initial weights from that stream; seeding it
    // here keeps them (the quick preset's endpoint included).
    device.seed(mix(cfg.seed, 0));
    let st = RunState {
        iteration: 0,
        epoch: 0,
        batch_in_epoch: 0,
        best: None,
        since_best: 0,
        history: Vec::new(),
        recent_losses: Vec::new(),
        model: model.clone(),
        train: cfg.clone(),
        ranks,
    };
    Ok((net, st))
}

/// How a run went, for its report.
struct Done {
    resumed_from: Option<u64>,
    stopped_early: bool,
    samples_done: usize,
    started: Instant,
    ranks: usize,
    collective_seconds: f64,
}

/// Saves the final model (the best validated weights, else `last`) and writes `train_report.json`
/// (when `writer`: rank 0 of a job).
fn finish(
    out_dir: &Path,
    writer: bool,
    best_net: Option<TrajectoryNet>,
    last: Option<TrajectoryNet>,
    st: RunState,
    done: Done,
) -> Result<TrainReport, ZooError> {
    let Done { resumed_from, stopped_early, samples_done, started, ranks, collective_seconds } = done;
    let Some(final_net) = best_net.or(last) else {
        return Err(ZooError::Interrupted("network lost after a failed step".into()));
    };
    let model_dir = out_dir.join("model");
    if writer {
        save_model_dir(&final_net, &model_dir)?;
    }
    let secs = started.elapsed().as_secs_f64();
    let report = TrainReport {
        model_dir,
        iterations: st.iteration,
        resumed_from,
        final_train_loss: if st.recent_losses.is_empty() {
            f64::NAN
        } else {
            st.recent_losses.iter().sum::<f64>() / st.recent_losses.len() as f64
        },
        best_val: st.best,
        history: st.history,
        stopped_early,
        samples_per_sec: samples_done as f64 / secs.max(1e-9),
        seconds: secs,
        ranks,
        collective_seconds,
    };
    if writer {
        write_atomic(
            &out_dir.join("train_report.json"),
            &serde_json::to_vec_pretty(&report).map_err(|e| ZooError::Json { path: out_dir.join("train_report.json"), source: e })?,
        )?;
    }
    Ok(report)
}

fn check_source(name: &str, s: &dyn BatchSource, model: &ModelConfig) -> Result<(), ZooError> {
    if s.is_empty() {
        return Err(ZooError::data(name, "no samples"));
    }
    if s.raster_size() != model.raster.size {
        return Err(ZooError::data(name, format!("rasters are {} px, the model reads {} px", s.raster_size(), model.raster.size)));
    }
    if s.horizon() != model.horizon {
        return Err(ZooError::data(name, format!("targets have H = {}, the model predicts H = {}", s.horizon(), model.horizon)));
    }
    Ok(())
}

/// Mean loss and displacement over `set` (at most `val_max_samples` of it, spread evenly:
/// [`spread_batches`]), no dropout.
pub fn validate(net: &TrajectoryNet, set: &dyn BatchSource, cfg: &TrainConfig, iteration: u64) -> Result<ValMetrics, ZooError> {
    validate_in(&super::collective::SingleProcess, net, set, cfg, iteration)
}

/// [`validate`] shared by the ranks of `world`: batch `b` runs on rank `b mod size`, and the sums
/// are all-reduced, so every rank gets the same metrics.
fn validate_in(
    world: &dyn Collective,
    net: &TrajectoryNet,
    set: &dyn BatchSource,
    cfg: &TrainConfig,
    iteration: u64,
) -> Result<ValMetrics, ZooError> {
    let (rank, ranks) = (world.rank(), world.size());
    let batches: Vec<Vec<usize>> = spread_batches(set.len(), cfg.val_max_samples, cfg.batch_size)
        .into_iter()
        .enumerate()
        .filter(|(b, _)| b % ranks == rank)
        .map(|(_, b)| b)
        .collect();
    let device = cfg.device.device()?;
    let (mut loss_sum, mut de_sum, mut count) = (0.0, 0.0, 0usize);
    std::thread::scope(|scope| {
        for hb in Loader::spawn(scope, set, batches, cfg.loader_threads, cfg.prefetch) {
            let hb = hb?;
            let (image, state, target) = to_tensors(&hb, &device);
            let (l, de) = on_cpu_pool(&device, || -> Result<(f64, f64), ZooError> {
                let out = net.forward(image, state, DropoutMode::Off);
                Ok((scalar(loss::loss(&out, target.clone()))?, scalar(loss::mean_displacement(out.xy, target))?))
            })?;
            loss_sum += l * hb.len as f64;
            de_sum += de * hb.len as f64;
            count += hb.len;
        }
        Ok::<(), ZooError>(())
    })?;
    let mut sums = [loss_sum, de_sum, count as f64];
    world.all_reduce_f64(&mut sums, &format!("the validation sums at step {iteration}"))?;
    let [loss_sum, de_sum, count] = sums;
    let count = count as usize;
    let c = count.max(1) as f64;
    Ok(ValMetrics { iteration, loss: loss_sum / c, displacement_m: de_sum / c, samples: count })
}

/// One optimisation step on a batch already on `net`'s device, as a training step runs it: forward
/// with dropout on (masks drawn from `seed`: give each step its own), the loss of the net's configuration ([`loss::loss`]), backward and
/// `optim.step(lr)`, on rayon's pool for the CPU backend ([`on_cpu_pool`](crate::on_cpu_pool)).
/// Returns the updated net; an asynchronous device may still be computing it (read a value back to
/// wait). For benchmarks and custom loops: [`train`] adds batching, data parallelism, validation and
/// checkpoints.
pub fn optimizer_step(
    net: TrajectoryNet,
    optim: &mut ModuleOptimizer,
    lr: f64,
    image: Tensor<4>,
    state: Tensor<2>,
    target: Tensor<3>,
    seed: u64,
) -> TrajectoryNet {
    let device = image.device();
    on_cpu_pool(&device, || {
        let out = net.forward(image, state, DropoutMode::Train { seed });
        let l = loss::loss(&out, target);
        let grads = GradientsParams::from_grads(l.backward(), &net);
        optim.step(lr, net, grads)
    })
}

/// Adds [`TrainConfig::state_noise_m`]'s noise to the past positions in `hb`'s scaled state rows.
/// `hb` is this rank's share of global batch `iteration`, whose row i is the sample at position
/// `share.start + i` ([`rank_range`]). Nothing without the noise.
///
/// The noise reaches the network's input, not its prior. A model with a fitted linear prior
/// ([`ModelConfig::linear_prior`]) computes that prior from the same (now noisy) state row, and the
/// prior is linear in it, so each target moves by the prior's response to the noise, c·n (`rows`
/// of the fitted model times the noise): the loss is then that of the prior on the clean state plus
/// the residual on the noisy one. A jitter of a few centimetres on the past positions moves the
/// fitted prior by metres at 3 s (it extrapolates them about 30-fold), which the residual cannot
/// learn to undo; the network still learns to read jittered positions.
fn add_state_noise(hb: &mut HostBatch, cfg: &TrainConfig, model: &ModelConfig, iteration: u64, share: std::ops::Range<usize>) {
    if cfg.state_noise_m == 0.0 {
        return;
    }
    let d = hb.state_dim;
    let outputs = 2 * hb.horizon;
    let scale = model.scales.position_m;
    // [v, a, ω, x₋₁, y₋₁, …]: the past positions follow the state without them.
    let current = actorcast_scene::state_feature_len(0);
    let mut noise = vec![0.0f64; d.saturating_sub(current)];
    for ((row, target), j) in hb.states.chunks_exact_mut(d).zip(hb.targets.chunks_exact_mut(outputs)).zip(share) {
        for (c, (v, n)) in row.iter_mut().skip(current).zip(noise.iter_mut()).enumerate() {
            *n = cfg.state_noise(iteration, j, c);
            *v += (*n / scale) as f32;
        }
        if let Some(rows) = &model.linear_prior {
            // rows[o] = [bias, c_v, c_a, c_ω, c_x₋₁, c_y₋₁, …] on the raw state, o = 2h + axis.
            for (t, r) in target.iter_mut().zip(rows) {
                *t += r[1 + current..].iter().zip(&noise).map(|(c, n)| c * n).sum::<f64>() as f32;
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Two samples with two past positions, horizon 2, and a linear prior with weight on every input.
    fn batch_and_model(linear_prior: bool) -> (HostBatch, ModelConfig, Vec<Vec<f64>>) {
        let horizon = 2;
        let model = ModelConfig {
            horizon,
            state_history: 2,
            linear_prior: linear_prior
                .then(|| (0..2 * horizon).map(|o| (0..8).map(|i| 0.1 * (o as f64 + 1.0) - 0.07 * i as f64).collect()).collect()),
            ..ModelConfig::default()
        };
        let raw: Vec<Vec<f64>> = vec![vec![8.0, 0.5, 0.05, -0.8, 0.01, -1.6, 0.03], vec![3.0, -1.0, -0.2, -0.3, -0.05, -0.6, -0.1]];
        let scales = model.state_scales();
        let mut hb = HostBatch { len: 2, size: 1, horizon, state_dim: model.state_dim(), ..HostBatch::default() };
        hb.states = raw.iter().flat_map(|r| r.iter().zip(&scales).map(|(v, s)| (v / s) as f32)).collect();
        hb.targets = vec![0.8, 0.0, 1.7, 0.1, 0.3, -0.02, 0.5, -0.06];
        (hb, model, raw)
    }

    fn raw_rows(hb: &HostBatch, model: &ModelConfig) -> Vec<Vec<f64>> {
        let scales = model.state_scales();
        hb.states.chunks_exact(hb.state_dim).map(|r| r.iter().zip(&scales).map(|(&v, s)| v as f64 * s).collect()).collect()
    }

    #[test]
    fn state_noise_reaches_the_network_s_input_and_leaves_the_prior_s_loss_clean() {
        let cfg = TrainConfig { state_noise_m: 0.3, ..TrainConfig::default() };
        let (mut hb, model, clean) = batch_and_model(true);
        let targets = hb.targets.clone();
        add_state_noise(&mut hb, &cfg, &model, 7, 4..6);
        let noisy = raw_rows(&hb, &model);
        for (i, (n, c)) in noisy.iter().zip(&clean).enumerate() {
            // The current state is kept and every past coordinate moved by its draw.
            assert!(n[..3].iter().zip(&c[..3]).all(|(a, b)| (a - b).abs() < 1e-5), "sample {i}: {n:?}");
            for k in 0..4 {
                let want = c[3 + k] + cfg.state_noise(7, 4 + i, k);
                assert!((n[3 + k] - want).abs() < 1e-5, "sample {i} coordinate {k}: {} against {want}", n[3 + k]);
            }
            // The prior on the noisy state against the moved targets errs exactly as the prior on the
            // clean state against the true ones.
            let (pn, pc) = (model.prior_points(n).unwrap(), model.prior_points(c).unwrap());
            for h in 0..2 {
                for (axis, (a, b)) in [(pn[h].x, pc[h].x), (pn[h].y, pc[h].y)].into_iter().enumerate() {
                    let o = 4 * i + 2 * h + axis;
                    let (moved, truth) = (hb.targets[o] as f64, targets[o] as f64);
                    assert!(((a - moved) - (b - truth)).abs() < 1e-4, "sample {i} step {h} axis {axis}");
                    assert!((moved - truth).abs() > 1e-3, "the target moved (sample {i} step {h} axis {axis})");
                }
            }
        }
        // Without a linear prior (none, or one that reads no past positions) the targets stay.
        let (mut hb, model, _) = batch_and_model(false);
        let targets = hb.targets.clone();
        add_state_noise(&mut hb, &cfg, &model, 7, 0..2);
        assert_eq!(hb.targets, targets);
        assert_ne!(raw_rows(&hb, &model)[0][3], -0.8);
    }
}
