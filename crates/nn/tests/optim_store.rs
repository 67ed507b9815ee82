//! Optimizers against their textbook formulas, clipping, and the safetensors store.

use mts3_nn::{Adam, AdamConfig, NnError, ParamStore, Sgd, SgdConfig, Tensor, clip_grad_norm};

fn store_with(values: &[f64], grads: &[f64]) -> ParamStore<f64> {
    let mut s = ParamStore::new();
    let id = s
        .add("p", Tensor::from_slice(1, values.len(), values).unwrap())
        .unwrap();
    s.grad_mut(id)
        .unwrap()
        .as_mut_slice()
        .copy_from_slice(grads);
    s
}

#[test]
fn adam_matches_textbook_formula() {
    let cfg = AdamConfig {
        lr: 0.05,
        weight_decay: 0.01,
        ..AdamConfig::default()
    };
    let mut adam = Adam::new(cfg.check().unwrap());
    let mut s = store_with(&[1.0, -2.0, 0.5], &[0.0; 3]);
    let id = s.id("p").unwrap();
    let (mut m, mut v, mut th) = ([0.0f64; 3], [0.0f64; 3], [1.0f64, -2.0, 0.5]);
    for t in 1..=20 {
        // A gradient that changes every step: g = sin(t + k) + θ.
        let g: Vec<f64> = (0..3).map(|k| ((t + k) as f64).sin() + th[k]).collect();
        s.grad_mut(id).unwrap().as_mut_slice().copy_from_slice(&g);
        adam.step(&mut s).unwrap();
        for k in 0..3 {
            let g = g[k] + cfg.weight_decay * th[k];
            m[k] = cfg.beta1 * m[k] + (1.0 - cfg.beta1) * g;
            v[k] = cfg.beta2 * v[k] + (1.0 - cfg.beta2) * g * g;
            let mh = m[k] / (1.0 - cfg.beta1.powi(t as i32));
            let vh = v[k] / (1.0 - cfg.beta2.powi(t as i32));
            th[k] -= cfg.lr * mh / (vh.sqrt() + cfg.eps);
        }
        let got = s.value(id).unwrap().as_slice();
        for k in 0..3 {
            assert!(
                (got[k] - th[k]).abs() < 1e-12,
                "step {t}: {} vs {}",
                got[k],
                th[k]
            );
        }
    }
    assert_eq!(adam.steps(), 20);
}

#[test]
fn sgd_momentum_matches_formula() {
    let cfg = SgdConfig {
        lr: 0.1,
        momentum: 0.9,
        weight_decay: 0.0,
    };
    let mut sgd = Sgd::new(cfg.check().unwrap());
    let mut s = store_with(&[1.0], &[0.5]);
    let id = s.id("p").unwrap();
    sgd.step(&mut s).unwrap(); // b = 0.5, θ = 1 − 0.05
    sgd.step(&mut s).unwrap(); // b = 0.45 + 0.5 = 0.95, θ = 0.95 − 0.095
    assert!((s.value(id).unwrap().as_slice()[0] - 0.855).abs() < 1e-14);
}

#[test]
fn bad_hyperparameters_and_gradients_are_errors() {
    assert!(
        AdamConfig {
            lr: -1.0,
            ..AdamConfig::default()
        }
        .check()
        .is_err()
    );
    assert!(
        AdamConfig {
            beta2: 1.0,
            ..AdamConfig::default()
        }
        .check()
        .is_err()
    );
    assert!(
        AdamConfig {
            eps: f64::NAN,
            ..AdamConfig::default()
        }
        .check()
        .is_err()
    );
    assert!(
        SgdConfig {
            momentum: 1.5,
            ..SgdConfig::default()
        }
        .check()
        .is_err()
    );
    let mut adam = Adam::new(AdamConfig::default().check().unwrap());
    let mut s = store_with(&[1.0], &[f64::NAN]);
    assert!(matches!(adam.step(&mut s), Err(NnError::NonFinite { .. })));
    assert_eq!(s.value(s.id("p").unwrap()).unwrap().as_slice(), &[1.0]);
    assert!(clip_grad_norm(&mut s, 1.0).is_err());
    assert!(clip_grad_norm(&mut store_with(&[1.0], &[1.0]), 0.0).is_err());
}

#[test]
fn clipping_scales_to_max_norm() {
    let mut s = store_with(&[0.0, 0.0], &[3.0, 4.0]);
    let n = clip_grad_norm(&mut s, 1.0).unwrap();
    assert!((n - 5.0).abs() < 1e-15);
    let g = s.grad(s.id("p").unwrap()).unwrap().as_slice().to_vec();
    let norm = (g[0] * g[0] + g[1] * g[1]).sqrt();
    assert!((norm - 1.0).abs() < 1e-6 && (g[0] / g[1] - 0.75).abs() < 1e-12);
    // Below the threshold nothing changes.
    let mut s = store_with(&[0.0], &[0.5]);
    clip_grad_norm(&mut s, 1.0).unwrap();
    assert_eq!(s.grad(s.id("p").unwrap()).unwrap().as_slice(), &[0.5]);
}

#[test]
fn safetensors_roundtrip_and_errors() {
    let mut a = ParamStore::<f32>::new();
    a.add(
        "enc.weight",
        Tensor::from_fn(3, 2, |i, j| (i * 2 + j) as f32 * 0.25 - 1.0),
    )
    .unwrap();
    a.add("enc.bias", Tensor::from_fn(1, 3, |_, j| j as f32))
        .unwrap();
    let bytes = a.to_safetensors().unwrap();

    let mut b = ParamStore::<f32>::new();
    b.add("enc.weight", Tensor::zeros(3, 2)).unwrap();
    b.add("enc.bias", Tensor::zeros(1, 3)).unwrap();
    b.load_safetensors(&bytes).unwrap();
    for id in a.ids() {
        assert_eq!(a.value(id).unwrap(), b.value(id).unwrap());
    }
    // F32 file into an f64 store (converted), and through the file system.
    let path =
        std::env::temp_dir().join(format!("mts3-nn-test-{}.safetensors", std::process::id()));
    a.save(&path).unwrap();
    let mut c = ParamStore::<f64>::new();
    c.add("enc.weight", Tensor::zeros(3, 2)).unwrap();
    c.add("enc.bias", Tensor::zeros(1, 3)).unwrap();
    c.load(&path).unwrap();
    std::fs::remove_file(&path).unwrap();
    assert_eq!(
        c.value(c.id("enc.bias").unwrap()).unwrap().as_slice(),
        &[0.0, 1.0, 2.0]
    );

    // Wrong shape: an error, and the store is left as it was.
    let mut d = ParamStore::<f32>::new();
    d.add("enc.weight", Tensor::zeros(2, 3)).unwrap();
    d.add("enc.bias", Tensor::zeros(1, 3)).unwrap();
    assert!(matches!(
        d.load_safetensors(&bytes),
        Err(NnError::TensorFile(mts3_nn::TensorFileError::Shape { .. }))
    ));
    assert!(
        d.value(d.id("enc.bias").unwrap())
            .unwrap()
            .as_slice()
            .iter()
            .all(|&v| v == 0.0)
    );
    // Missing name, extra tensor, garbage.
    let mut e = ParamStore::<f32>::new();
    e.add("enc.weight", Tensor::zeros(3, 2)).unwrap();
    assert!(e.load_safetensors(&bytes).is_err());
    assert!(e.load_safetensors(b"not a safetensors file").is_err());
    assert!(matches!(
        e.add("enc.weight", Tensor::zeros(1, 1)),
        Err(NnError::DuplicateParam(_))
    ));
    assert!(e.id("nope").is_err());
}
