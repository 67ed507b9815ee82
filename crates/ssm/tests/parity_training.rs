//! Parity of the training path with the authors' public PyTorch code (`shared/parity/`, its
//! README section "Training-path vectors"): from the public weights and the two parity batches,
//! our compat model's gradients of the training loss, their global norm, and the parameters
//! after one clipped Adam step from a fresh optimizer equal the public code's, in f32 within
//! `|a − b| ≤ 1e-5 + 1e-4·|b|` and in f64 within `|a − b| ≤ 1e-12 + 1e-10·|b|` (the forward
//! test's tolerances), and our gradient is exactly zero wherever the public code's is.
//!
//! The f32 runs go through the trainer's own functions ([`mts3_train::accumulate_gradient`],
//! [`mts3_train::apply_update`]), once with the whole batch and once in micro-batches of one
//! sequence, as `TrainStep` splits a batch; the f64 runs through the same forward, loss,
//! `clip_grad_norm` and `Adam` at f64. The public code's window-boundary detach (its
//! truncated back-propagation) is our `truncate_gradients`; the test also proves that it
//! matters: without it the gradients differ from the public code's by more than the tolerance
//! and agree with its no-detach vectors instead.
//!
//! Skipped (with a message) without the parity folder unless `MTS3_REQUIRE_PARITY=1`, as the
//! forward test.

use std::collections::BTreeMap;
use std::path::Path;

use mts3_kernels::Real;
use mts3_nn::{Adam, AdamConfig, ParamStore, Tape, Tensor, TensorFile, clip_grad_norm};
use mts3_ssm::Mts3;
use mts3_train::SeqBatch;

use crate::parity::{B, D, T, parity_dir, public_model, time_major};

/// The public code's learning rate and clip norm (`learn/default.yaml`, README "Optimizer and
/// clipping as the original applies them").
const LR: f64 = 0.003;
const CLIP: f64 = 5.0;

/// A fresh Adam as the public code makes it: lr 0.003 and PyTorch's defaults.
fn public_adam<R: Real>() -> Adam<R> {
    Adam::new(
        AdamConfig {
            lr: LR,
            ..AdamConfig::default()
        }
        .check()
        .unwrap(),
    )
}

/// One parity batch (time-major), its targets, and the given sequences of it.
struct Case {
    obs: Vec<f64>,
    act: Vec<f64>,
    targets: Vec<f64>,
    valid: Vec<f64>,
}

impl Case {
    fn load(dir: &Path, io_file: &str) -> Self {
        let bytes = std::fs::read(dir.join(io_file)).unwrap();
        let io = TensorFile::parse(&bytes).unwrap();
        let get = |name: &str, w| time_major(&io.read_f64(name).unwrap().0, T, w);
        Self {
            obs: get("obs", D),
            act: get("act", D),
            targets: get("targets", D),
            valid: get("obs_valid", 1),
        }
    }

    /// Sequences `seqs` of the batch (time-major) and their targets, in `R`.
    fn part<R: Real>(&self, seqs: std::ops::Range<usize>) -> (SeqBatch<R>, Tensor<R>) {
        let n = seqs.len();
        let pick = |v: &[f64], w: usize| -> Vec<R> {
            (0..T)
                .flat_map(|t| {
                    let row = |b: usize| (t * B + b) * w;
                    v[row(seqs.start)..row(seqs.end)]
                        .iter()
                        .map(|&x| R::from_f64(x))
                })
                .collect()
        };
        let batch = SeqBatch {
            batch: n,
            steps: T,
            obs: Tensor::from_slice(T * n, D, &pick(&self.obs, D)).unwrap(),
            act: Tensor::from_slice(T * n, D, &pick(&self.act, D)).unwrap(),
            observed: pick(&self.valid, 1)
                .iter()
                .map(|&v| v != R::zero())
                .collect(),
        };
        let targets = Tensor::from_slice(T * n, D, &pick(&self.targets, D)).unwrap();
        (batch, targets)
    }
}

/// The public code's tensors of `file` by name, as f64.
fn reference(dir: &Path, file: &str) -> BTreeMap<String, Vec<f64>> {
    let bytes = std::fs::read(dir.join(file)).unwrap();
    let st = TensorFile::parse(&bytes).unwrap();
    st.names_not_in::<&str>(&[])
        .into_iter()
        .map(|n| (n.to_string(), st.read_f64(n).unwrap().0))
        .collect()
}

/// Compares our named tensors with the public code's: every one of ours within the tolerance,
/// exact zeros where theirs are (with `zeros`), and every public tensor we do not have (the
/// unused LayerNorms) zero in the file, so nothing of theirs goes unchecked. Returns the worst
/// use of the tolerance budget.
fn compare(
    what: &str,
    ours: &BTreeMap<String, Vec<f64>>,
    theirs: &BTreeMap<String, Vec<f64>>,
    (atol, rtol): (f64, f64),
    zeros: bool,
) -> f64 {
    let mut worst = 0.0f64;
    for (name, t) in theirs {
        if matches!(name.as_str(), "loss_nll" | "grad_norm") {
            continue;
        }
        let Some(o) = ours.get(name) else {
            assert!(
                name.contains("._ln_"),
                "{what}: the public code's `{name}` has no counterpart here"
            );
            if zeros {
                assert!(t.iter().all(|&x| x == 0.0), "{what}: `{name}` is not zero");
            }
            continue;
        };
        assert_eq!(o.len(), t.len(), "{what}: `{name}` length");
        for (i, (&a, &b)) in o.iter().zip(t).enumerate() {
            if zeros && b == 0.0 {
                assert_eq!(
                    a, 0.0,
                    "{what}: `{name}`[{i}] is {a}, the public code's exactly 0"
                );
                continue;
            }
            let budget = atol + rtol * b.abs();
            let d = (a - b).abs();
            assert!(
                d <= budget,
                "{what}: `{name}`[{i}]: ours {a}, public code {b}, |Δ| = {d:.3e} > {budget:.3e}"
            );
            worst = worst.max(d / budget);
        }
    }
    for name in ours.keys() {
        assert!(
            theirs.contains_key(name),
            "{what}: `{name}` not in the file"
        );
    }
    println!(
        "{what:40} worst use of the tolerance budget: {:5.1} %",
        100.0 * worst
    );
    worst
}

/// [`compare`] of parameters, except that the elements `skip` names are listed on stdout, not
/// failed; returns how many of them left the tolerance.
fn compare_except(
    what: &str,
    ours: &BTreeMap<String, Vec<f64>>,
    theirs: &BTreeMap<String, Vec<f64>>,
    (atol, rtol): (f64, f64),
    skip: impl Fn(&str, usize) -> bool,
) -> usize {
    let mut listed = 0;
    let mut worst = 0.0f64;
    for (name, o) in ours {
        for (i, (&a, &b)) in o.iter().zip(&theirs[name]).enumerate() {
            let (d, budget) = ((a - b).abs(), atol + rtol * b.abs());
            if skip(name, i) {
                if d > budget {
                    listed += 1;
                    println!("{what}: `{name}`[{i}] ours {a}, public code {b} (|g_c| < 1e-6)");
                }
                continue;
            }
            assert!(
                d <= budget,
                "{what}: `{name}`[{i}]: ours {a}, public code {b}, |Δ| = {d:.3e} > {budget:.3e}"
            );
            worst = worst.max(d / budget);
        }
    }
    println!(
        "{what:40} worst use of the tolerance budget: {:5.1} %",
        100.0 * worst
    );
    listed
}

fn scalar(file: &BTreeMap<String, Vec<f64>>, name: &str) -> f64 {
    file[name][0]
}

fn assert_close(what: &str, a: f64, b: f64, (atol, rtol): (f64, f64)) {
    assert!(
        (a - b).abs() <= atol + rtol * b.abs(),
        "{what}: ours {a}, public code {b}"
    );
}

/// The f32 case through the trainer's own functions: the gradient of the whole batch, then in
/// micro-batches of one sequence, then one update.
fn f32_case(io_file: &str, case: &str) {
    let Some(dir) = parity_dir() else { return };
    let tol = (1e-5, 1e-4);
    let data = Case::load(&dir, io_file);
    let grads = reference(&dir, &format!("grads_{case}.safetensors"));
    let step = reference(&dir, &format!("step_{case}.safetensors"));
    let mut model = public_model::<f32>(&dir);
    let eps = model.config().compat.train_nll_eps();
    let mut tape = Tape::new();

    let mut whole = model.store.clone();
    whole.zero_grad();
    let (batch, targets) = data.part::<f32>(0..B);
    let loss =
        mts3_train::accumulate_gradient(&model, &mut whole, &mut tape, &batch, &targets, eps, 1.0)
            .unwrap();
    assert_close("loss_nll", loss, scalar(&grads, "loss_nll"), tol);
    let ours = model.public_state_dict_of(&whole, true).unwrap();
    compare(&format!("{case} f32 gradient"), &ours, &grads, tol, true);

    // As TrainStep splits a batch: micro-batches weighted by their share, into a worker's
    // clone of the store, whose gradients the update then uses.
    let mut micro = model.store.clone();
    micro.zero_grad();
    for b in 0..B {
        let (batch, targets) = data.part::<f32>(b..b + 1);
        mts3_train::accumulate_gradient(
            &model,
            &mut micro,
            &mut tape,
            &batch,
            &targets,
            eps,
            1.0 / B as f32,
        )
        .unwrap();
    }
    let ours = model.public_state_dict_of(&micro, true).unwrap();
    compare(
        &format!("{case} f32 gradient, 4 micro-batches"),
        &ours,
        &grads,
        tol,
        true,
    );
    model.store = micro;

    let mut adam = public_adam();
    let norm = mts3_train::apply_update(&mut model, &mut adam, CLIP).unwrap();
    assert_close("grad_norm", norm, scalar(&grads, "grad_norm"), tol);
    let ours = model.public_state_dict_of(&model.store, false).unwrap();
    // Adam's first step moves an element by lr·g/(|g| + 1e-8): where the clipped gradient is
    // near ε, a rounding-level difference in g (well within the gradient's tolerance) moves
    // the step anywhere in ±lr. Those elements (2 per case of 119 952, |g_c| ≈ 1e-8 here) are
    // listed, not failed; the update itself is checked exactly on the public gradients below.
    let coef = CLIP / (scalar(&grads, "grad_norm") + 1e-6);
    let ill = |name: &str, i: usize| (coef * grads[name][i]).abs() < 1e-6;
    let ill_conditioned = compare_except(
        &format!("{case} f32 after one step"),
        &ours,
        &step,
        tol,
        ill,
    );
    assert!(
        ill_conditioned <= 10,
        "{case}: {ill_conditioned} elements of the step differ where |g_c| < 1e-6"
    );
    update_on_public_gradients::<f32>(&dir, case, "", tol);
}

/// Our clip and Adam step ([`clip_grad_norm`], [`Adam::step`], what
/// [`mts3_train::apply_update`] runs) applied to the public code's own weights and gradients,
/// in a store named as its `state_dict`, give its one-step parameters: the update half proven
/// apart from the gradient. The unused LayerNorms (gradient stored as zero, `None` there)
/// stay where they are, as the public code's Adam skips them.
fn update_on_public_gradients<R: Real>(dir: &Path, case: &str, dtype: &str, tol: (f64, f64)) {
    let weights = {
        let bytes = std::fs::read(dir.join("weights.safetensors")).unwrap();
        let st = TensorFile::parse(&bytes).unwrap();
        st.names_not_in::<&str>(&[])
            .into_iter()
            .map(|n| {
                let (v, shape) = st.read_f64(n).unwrap();
                (n.to_string(), (v, shape))
            })
            .collect::<BTreeMap<_, _>>()
    };
    let grads = reference(dir, &format!("grads_{case}{dtype}.safetensors"));
    let step = reference(dir, &format!("step_{case}{dtype}.safetensors"));
    let mut store = ParamStore::<R>::new();
    for (name, (v, _)) in &weights {
        let vals: Vec<R> = v.iter().map(|&x| R::from_f64(x)).collect();
        let id = store
            .add(name, Tensor::from_slice(1, vals.len(), &vals).unwrap())
            .unwrap();
        for (g, &x) in store
            .grad_mut(id)
            .unwrap()
            .as_mut_slice()
            .iter_mut()
            .zip(&grads[name])
        {
            *g = R::from_f64(x);
        }
    }
    let norm = clip_grad_norm(&mut store, CLIP).unwrap();
    assert_close("grad_norm", norm, scalar(&grads, "grad_norm"), tol);
    let mut adam = public_adam();
    adam.step(&mut store).unwrap();
    let ours: BTreeMap<String, Vec<f64>> = store
        .ids()
        .map(|id| {
            let v = store
                .value(id)
                .unwrap()
                .as_slice()
                .iter()
                .map(|x| x.to_f64());
            (store.name(id).unwrap().to_string(), v.collect())
        })
        .collect();
    compare(
        &format!("{case}{dtype} step from the public gradients"),
        &ours,
        &step,
        tol,
        false,
    );
}

/// The gradient of the whole batch at f64, into `store`'s gradients; returns the loss.
fn f64_gradient(model: &Mts3<f64>, store: &mut ParamStore<f64>, data: &Case) -> f64 {
    let (batch, targets) = data.part::<f64>(0..B);
    let mut tape = Tape::new();
    let trace = model.trace_with(store, &mut tape, &batch).unwrap();
    let eps = model.config().compat.train_nll_eps();
    let loss = model.nll(&mut tape, &trace, &targets, eps).unwrap();
    let value = tape.value(loss).unwrap().as_slice()[0];
    tape.backward(loss).unwrap();
    store.zero_grad();
    tape.accumulate_param_grads(store).unwrap();
    value
}

fn f64_case(io_file: &str, case: &str) {
    let Some(dir) = parity_dir() else { return };
    let tol = (1e-12, 1e-10);
    let data = Case::load(&dir, io_file);
    let grads = reference(&dir, &format!("grads_{case}_f64.safetensors"));
    let step = reference(&dir, &format!("step_{case}_f64.safetensors"));
    let model = public_model::<f64>(&dir);
    let mut store = model.store.clone();
    let loss = f64_gradient(&model, &mut store, &data);
    assert_close("loss_nll", loss, scalar(&grads, "loss_nll"), tol);
    let ours = model.public_state_dict_of(&store, true).unwrap();
    compare(&format!("{case} f64 gradient"), &ours, &grads, tol, true);

    let norm = clip_grad_norm(&mut store, CLIP).unwrap();
    assert_close("grad_norm", norm, scalar(&grads, "grad_norm"), tol);
    let mut adam = public_adam();
    adam.step(&mut store).unwrap();
    let ours = model.public_state_dict_of(&store, false).unwrap();
    compare(
        &format!("{case} f64 after one step"),
        &ours,
        &step,
        tol,
        false,
    );
    update_on_public_gradients::<f64>(&dir, case, "_f64", tol);
}

#[test]
fn f32_long_horizon_mask_gradient_and_step_match_public_code() {
    f32_case("io.safetensors", "lh");
}

#[test]
fn f32_training_mask_gradient_and_step_match_public_code() {
    f32_case("io_trainmask.safetensors", "rm");
}

#[test]
fn f64_long_horizon_mask_gradient_and_step_match_public_code() {
    f64_case("io.safetensors", "lh");
}

#[test]
fn f64_training_mask_gradient_and_step_match_public_code() {
    f64_case("io_trainmask.safetensors", "rm");
}

/// The window-boundary detach is what makes the gradients equal: without our truncation they
/// leave the tolerance and match the public code's vectors with the two `.detach()` lines
/// removed instead (README: "Use them only to diagnose a wrong or missing detach").
#[test]
fn without_truncation_the_gradients_are_the_public_no_detach_ones() {
    let Some(dir) = parity_dir() else { return };
    let tol = (1e-12, 1e-10);
    for (io_file, case) in [("io.safetensors", "lh"), ("io_trainmask.safetensors", "rm")] {
        let data = Case::load(&dir, io_file);
        let detached = reference(&dir, &format!("grads_{case}_f64.safetensors"));
        let nodetach = reference(&dir, &format!("grads_{case}_nodetach_f64.safetensors"));
        let truncated = public_model::<f64>(&dir);
        let cfg = mts3_ssm::ModelConfig {
            truncate_gradients: false,
            ..truncated.config().as_config().clone()
        }
        .check()
        .unwrap();
        let mut model = Mts3::<f64>::new(cfg, 0).unwrap();
        model.store = truncated.store.clone();
        let mut store = model.store.clone();
        f64_gradient(&model, &mut store, &data);
        let ours = model.public_state_dict_of(&store, true).unwrap();
        compare(
            &format!("{case} f64 gradient, no detach"),
            &ours,
            &nodetach,
            tol,
            false,
        );
        let off = ours
            .iter()
            .flat_map(|(name, o)| o.iter().zip(&detached[name]))
            .filter(|&(&a, &b)| (a - b).abs() > tol.0 + tol.1 * b.abs())
            .count();
        assert!(
            off > 1000,
            "{case}: only {off} gradient elements change without the detach"
        );
    }
}
