//! A run's variance calibration end to end: fitted on the validation split after training, kept
//! in the checkpoint, stated in eval.md with the coverage before and after, applied alike by
//! `Model::predict` and the streaming filter; `[eval] calibrate = false` leaves it out.

use mts3::{Filter, Model};

use crate::program;
use program::{TINY, stderr, tmp, train_quiet};

fn trained(name: &str, extra: &str) -> (std::path::PathBuf, Model) {
    let dir = tmp(name);
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, format!("{TINY}{extra}")).unwrap();
    let out = dir.join("run");
    let o = train_quiet(&cfg, &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let model = Model::load(&out.join("checkpoint.safetensors")).unwrap();
    (out, model)
}

#[test]
fn a_run_fits_keeps_states_and_applies_its_calibration() {
    let (out, model) = trained("calibrated", "");
    let c = model.calibration().expect("calibrated by default");
    assert_eq!(c.variance_scale.len(), model.obs_dim());
    assert!(c.fitted_on.contains("validation"), "{}", c.fitted_on);
    // The maximum-likelihood scales cannot raise the NLL they were fitted on.
    assert!(c.nll.1 <= c.nll.0 + 1e-9, "{:?}", c.nll);
    let md = std::fs::read_to_string(out.join("eval.md")).unwrap();
    assert!(
        md.contains("variances calibrated") && md.contains("coverage"),
        "{md}"
    );

    // Predict and the streaming filter apply it alike: against the same model without it,
    // every variance is scaled by its channel's factor.
    let mut raw = Model::load(&out.join("checkpoint.safetensors")).unwrap();
    raw.set_calibration(None).unwrap();
    let (d, a) = (model.obs_dim(), model.act_dim());
    let context: Vec<f32> = (0..d).map(|i| 0.1 * i as f32).collect();
    let actions: Vec<f32> = (0..15 * a).map(|i| 0.2 - 0.01 * i as f32).collect();
    let ratio_ok = |with: &[f32], without: &[f32]| {
        with.iter().zip(without).enumerate().all(|(i, (w, o))| {
            let want = o * c.variance_scale[i % d] as f32;
            (w - want).abs() <= 1e-5 * want.abs().max(1e-12)
        })
    };
    let (f, g) = (
        model.predict(&context, &actions, 1).unwrap(),
        raw.predict(&context, &actions, 1).unwrap(),
    );
    assert!(ratio_ok(&f.var, &g.var), "{:?} vs {:?}", f.var, g.var);
    let (mut fa, mut fb) = (Filter::new(&model).unwrap(), Filter::new(&raw).unwrap());
    fa.push_actions(&actions[..a]).unwrap();
    fb.push_actions(&actions[..a]).unwrap();
    let va = fa.step(Some(&context)).unwrap().var.to_vec();
    let vb = fb.step(Some(&context)).unwrap().var.to_vec();
    assert!(ratio_ok(&va, &vb), "{va:?} vs {vb:?}");

    let (_, plain) = trained("uncalibrated", "calibrate = false\n");
    assert!(plain.calibration().is_none());
}
