//! Parity with the authors' public PyTorch code (`shared/parity/`, see its README): with every
//! compat option on and its trained weights loaded, our forward pass reproduces its outputs and
//! every intermediate belief, in f32 within `|a − b| ≤ 1e-5 + 1e-4·|b|` and in f64 within
//! `|a − b| ≤ 1e-12 + 1e-10·|b|` (the README's suggested checks).
//!
//! The folder is found through `MTS3_PARITY_DIR`, else `../shared/parity` beside the checkout;
//! where it is absent the tests print a skip message past the test harness's output capture (so
//! that `cargo test` shows it) and pass, unless `MTS3_REQUIRE_PARITY=1` (CI), where they fail.

use std::path::PathBuf;

use mts3_kernels::Real;
use mts3_nn::{Tape, Tensor, TensorFile};
use mts3_ssm::{Compat, ModelConfig, Mts3};
use mts3_train::SeqBatch;

pub(crate) const B: usize = 4;
pub(crate) const T: usize = 450;
const H: usize = 75;
pub(crate) const D: usize = 6;
const M: usize = 30;

pub(crate) fn parity_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("MTS3_PARITY_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/parity")
        });
    if dir.join("weights.safetensors").is_file() {
        return Some(dir);
    }
    if std::env::var("MTS3_REQUIRE_PARITY").is_ok_and(|v| v == "1") {
        panic!(
            "MTS3_REQUIRE_PARITY=1 but no parity files in {}",
            dir.display()
        );
    }
    // Straight to stderr, not `eprintln!`: the harness captures that for passing tests, and a
    // skip nobody sees is a silent pass.
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr(),
        "SKIPPED parity test: no parity files in {} (set MTS3_PARITY_DIR; \
         MTS3_REQUIRE_PARITY=1 makes this a failure)",
        dir.display()
    );
    None
}

pub(crate) fn public_model<T: Real>(dir: &std::path::Path) -> Mts3<T> {
    let cfg = ModelConfig {
        obs_dim: D,
        act_dim: D,
        latent: M,
        strides: vec![H],
        compat: Compat::public_code(),
        ..ModelConfig::default()
    }
    .check()
    .unwrap();
    let mut model = Mts3::<T>::new(cfg, 0).unwrap();
    let bytes = std::fs::read(dir.join("weights.safetensors")).unwrap();
    model.load_public_state_dict(&bytes).unwrap();
    model
}

/// `(B, T, w)` batch-major → time-major `T·B × w`.
pub(crate) fn time_major(v: &[f64], steps: usize, w: usize) -> Vec<f64> {
    let mut out = vec![0.0; v.len()];
    for b in 0..B {
        for t in 0..steps {
            out[(t * B + b) * w..(t * B + b + 1) * w]
                .copy_from_slice(&v[(b * steps + t) * w..(b * steps + t + 1) * w]);
        }
    }
    out
}

struct Checker {
    atol: f64,
    rtol: f64,
    worst: Vec<(String, f64)>,
}

impl Checker {
    fn check(&mut self, what: &str, ours: &[f64], theirs: &[f64]) {
        assert_eq!(ours.len(), theirs.len(), "{what}: length");
        let mut used = 0.0f64;
        for (i, (&a, &b)) in ours.iter().zip(theirs).enumerate() {
            let budget = self.atol + self.rtol * b.abs();
            let d = (a - b).abs();
            assert!(
                d <= budget,
                "{what}[{i}]: ours {a}, public code {b}, |Δ| = {d:.3e} > {budget:.3e}"
            );
            used = used.max(d / budget);
        }
        self.worst.push((what.to_string(), used));
    }
}

fn run<T: Real>(io_file: &str, ref_file: &str, atol: f64, rtol: f64) {
    let Some(dir) = parity_dir() else { return };
    let model = public_model::<T>(&dir);
    let io_bytes = std::fs::read(dir.join(io_file)).unwrap();
    let io = TensorFile::parse(&io_bytes).unwrap();
    let ref_bytes = std::fs::read(dir.join(ref_file)).unwrap();
    let reference = TensorFile::parse(&ref_bytes).unwrap();
    let get = |file: &TensorFile<'_>, name: &str| file.read_f64(name).unwrap().0;
    let to_t = |v: &[f64]| v.iter().map(|&x| T::from_f64(x)).collect::<Vec<T>>();

    let obs = time_major(&get(&io, "obs"), T, D);
    let act = time_major(&get(&io, "act"), T, D);
    let targets = time_major(&get(&io, "targets"), T, D);
    let valid = time_major(&get(&io, "obs_valid"), T, 1);
    let batch = SeqBatch {
        batch: B,
        steps: T,
        obs: Tensor::from_slice(T * B, D, &to_t(&obs)).unwrap(),
        act: Tensor::from_slice(T * B, D, &to_t(&act)).unwrap(),
        observed: valid.iter().map(|&v| v != 0.0).collect(),
    };
    let mut tape = Tape::new();
    let trace = model.forward(&mut tape, &batch).unwrap();
    let nll = model
        .nll(
            &mut tape,
            &trace,
            &Tensor::from_slice(T * B, D, &to_t(&targets)).unwrap(),
            1e-12,
        )
        .unwrap();
    let val = |v| -> Vec<f64> {
        tape.value(v)
            .unwrap()
            .as_slice()
            .iter()
            .map(|&x| mts3_kernels::Real::to_f64(x))
            .collect()
    };
    let mut ck = Checker {
        atol,
        rtol,
        worst: Vec::new(),
    };
    let split_cov = |c: &[f64]| -> [Vec<f64>; 3] {
        let rows = c.len() / (3 * M);
        std::array::from_fn(|p| {
            (0..rows)
                .flat_map(|r| c[r * 3 * M + p * M..r * 3 * M + (p + 1) * M].to_vec())
                .collect()
        })
    };
    // Per-step arrays (only in the f32 files are the encoder outputs stored).
    let per_step = |name: &str, w: usize| time_major(&get(&reference, name), T, w);
    if reference.contains("enc_w") {
        ck.check("enc_w", &val(trace.enc.0), &per_step("enc_w", M));
        ck.check("enc_r", &val(trace.enc.1), &per_step("enc_r", M));
        ck.check(
            "control_b",
            &val(trace.control),
            &per_step("control_b", 2 * M),
        );
        ck.check(
            "worker_post_mean",
            &val(trace.post.0),
            &per_step("worker_post_mean", 2 * M),
        );
        let post_cov = split_cov(&val(trace.post.1));
        for (p, part) in ["u", "l", "s"].iter().enumerate() {
            ck.check(
                &format!("worker_post_cov_{part}"),
                &post_cov[p],
                &per_step(&format!("worker_post_cov_{part}"), M),
            );
        }
        let slow = &trace.slow[0];
        ck.check("beta_mean", &val(slow.beta.0), &per_step("beta_mean", M));
        ck.check("beta_var", &val(slow.beta.1), &per_step("beta_var", M));
        // alpha (4, 5, 75, 60): row j holds window j+1's actions.
        let alpha_ref = get(&reference, "alpha_mean");
        let ours = val(slow.alpha.expect("the public code has abstract actions").0);
        let mut theirs_tm = vec![0.0; (T - H) * B * 2 * M];
        let mut ours_tm = vec![0.0; (T - H) * B * 2 * M];
        for b in 0..B {
            for j in 0..5 {
                for i in 0..H {
                    let t = H * (j + 1) + i;
                    let dst = ((t - H) * B + b) * 2 * M;
                    let src = ((b * 5 + j) * H + i) * 2 * M;
                    theirs_tm[dst..dst + 2 * M].copy_from_slice(&alpha_ref[src..src + 2 * M]);
                    ours_tm[dst..dst + 2 * M]
                        .copy_from_slice(&ours[(t * B + b) * 2 * M..(t * B + b + 1) * 2 * M]);
                }
            }
        }
        ck.check("alpha_mean (windows 1..5)", &ours_tm, &theirs_tm);
    }
    ck.check(
        "worker_prior_mean",
        &val(trace.prior.0),
        &per_step("worker_prior_mean", 2 * M),
    );
    let prior_cov = split_cov(&val(trace.prior.1));
    for (p, part) in ["u", "l", "s"].iter().enumerate() {
        ck.check(
            &format!("worker_prior_cov_{part}"),
            &prior_cov[p],
            &per_step(&format!("worker_prior_cov_{part}"), M),
        );
    }
    ck.check("pred_mean", &val(trace.pred.0), &per_step("pred_mean", D));
    ck.check("pred_var", &val(trace.pred.1), &per_step("pred_var", D));
    // Per-window arrays (4, 6, ·) → window-major K·B.
    let slow = &trace.slow[0];
    for (name, var, w) in [
        ("task_prior_mean", slow.prior.0, 2 * M),
        ("task_post_mean", slow.post.0, 2 * M),
    ] {
        ck.check(name, &val(var), &time_major(&get(&reference, name), 6, w));
    }
    for (prefix, var) in [
        ("task_prior_cov", slow.prior.1),
        ("task_post_cov", slow.post.1),
    ] {
        let cov = split_cov(&val(var));
        for (p, part) in ["u", "l", "s"].iter().enumerate() {
            let name = format!("{prefix}_{part}");
            ck.check(&name, &cov[p], &time_major(&get(&reference, &name), 6, M));
        }
    }
    // Abstract actions (4, 5, 60): row j drives window j → j+1 = our row j+1.
    for (name, var) in [
        ("abs_act_mean", slow.action.0),
        ("abs_act_var", slow.action.1),
    ] {
        let ours = val(var);
        let theirs = time_major(&get(&reference, name), 5, 2 * M);
        ck.check(name, &ours[B * 2 * M..], &theirs);
    }
    ck.check("loss_nll", &val(nll), &get(&reference, "loss_nll"));
    for (what, used) in &ck.worst {
        println!(
            "{what:32} worst use of the tolerance budget: {:5.1} %",
            100.0 * used
        );
    }
}

#[test]
fn f32_long_horizon_mask_matches_public_code() {
    run::<f32>("io.safetensors", "io.safetensors", 1e-5, 1e-4);
}

#[test]
fn f32_training_mask_matches_public_code() {
    run::<f32>(
        "io_trainmask.safetensors",
        "io_trainmask.safetensors",
        1e-5,
        1e-4,
    );
}

#[test]
fn f64_long_horizon_mask_matches_public_code() {
    run::<f64>("io.safetensors", "io_f64.safetensors", 1e-12, 1e-10);
}

#[test]
fn f64_training_mask_matches_public_code() {
    run::<f64>(
        "io_trainmask.safetensors",
        "io_trainmask_f64.safetensors",
        1e-12,
        1e-10,
    );
}
