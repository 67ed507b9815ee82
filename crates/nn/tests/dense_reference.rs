//! Property tests: every closed-form forward against a naive dense reference, on random shapes.

use mts3_kernels::Trans;
use mts3_nn::{Tape, Tensor};
use proptest::prelude::*;

fn tensor(r: usize, c: usize, seed: u64) -> Tensor<f64> {
    // Cheap deterministic pseudo-random fill in [−1, 1].
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    Tensor::from_fn(r, c, |_, _| {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    })
}

fn get_op(t: &Tensor<f64>, tr: Trans, i: usize, j: usize) -> f64 {
    if tr == Trans::Yes {
        t.get(j, i).unwrap()
    } else {
        t.get(i, j).unwrap()
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn matmul_any_transpose(m in 1usize..9, k in 1usize..9, n in 1usize..9, ta in any::<bool>(), tb in any::<bool>(), seed in any::<u64>()) {
        let (ta, tb) = (if ta { Trans::Yes } else { Trans::No }, if tb { Trans::Yes } else { Trans::No });
        let a = if ta == Trans::Yes { tensor(k, m, seed) } else { tensor(m, k, seed) };
        let b = if tb == Trans::Yes { tensor(n, k, seed ^ 1) } else { tensor(k, n, seed ^ 1) };
        let mut t = Tape::new();
        let (av, bv) = (t.input(&a).unwrap(), t.input(&b).unwrap());
        let c = t.matmul_t(av, ta, bv, tb).unwrap();
        let want = Tensor::from_fn(m, n, |i, j| (0..k).map(|l| get_op(&a, ta, i, l) * get_op(&b, tb, l, j)).sum());
        prop_assert!(t.value(c).unwrap().to_tensor().max_abs_diff(&want) < 1e-12);
    }

    #[test]
    fn linear_layer_norm_softmax(rows in 1usize..7, din in 1usize..7, dout in 1usize..7, seed in any::<u64>()) {
        let x = tensor(rows, din, seed);
        let w = tensor(dout, din, seed ^ 2);
        let b = tensor(1, dout, seed ^ 3);
        let mut t = Tape::new();
        let (xv, wv, bv) = (t.input(&x).unwrap(), t.input(&w).unwrap(), t.input(&b).unwrap());
        let y = t.linear(xv, wv, Some(bv)).unwrap();
        let want = Tensor::from_fn(rows, dout, |i, j| b.get(0, j).unwrap() + (0..din).map(|l| x.get(i, l).unwrap() * w.get(j, l).unwrap()).sum::<f64>());
        prop_assert!(t.value(y).unwrap().to_tensor().max_abs_diff(&want) < 1e-12);

        let g = tensor(1, din, seed ^ 4);
        let be = tensor(1, din, seed ^ 5);
        let (gv, bev) = (t.input(&g).unwrap(), t.input(&be).unwrap());
        let ln = t.layer_norm(xv, gv, bev, 1e-5).unwrap();
        let want = Tensor::from_fn(rows, din, |i, j| {
            let r = x.row(i);
            let mu = r.iter().sum::<f64>() / din as f64;
            let var = r.iter().map(|v| (v - mu) * (v - mu)).sum::<f64>() / din as f64;
            g.get(0, j).unwrap() * (r[j] - mu) / (var + 1e-5).sqrt() + be.get(0, j).unwrap()
        });
        prop_assert!(t.value(ln).unwrap().to_tensor().max_abs_diff(&want) < 1e-12);

        let sm = t.softmax(xv).unwrap();
        let lsm = t.log_softmax(xv).unwrap();
        let want = Tensor::from_fn(rows, din, |i, j| {
            let r = x.row(i);
            r[j].exp() / r.iter().map(|v| v.exp()).sum::<f64>()
        });
        prop_assert!(t.value(sm).unwrap().to_tensor().max_abs_diff(&want) < 1e-14);
        let want_log = Tensor::from_fn(rows, din, |i, j| want.get(i, j).unwrap().ln());
        prop_assert!(t.value(lsm).unwrap().to_tensor().max_abs_diff(&want_log) < 1e-12);
    }

    #[test]
    fn concat_split_roundtrip(rows in 1usize..6, a in 1usize..5, b in 1usize..5, seed in any::<u64>()) {
        let x = tensor(rows, a, seed);
        let y = tensor(rows, b, seed ^ 9);
        let mut t = Tape::new();
        let (xv, yv) = (t.input(&x).unwrap(), t.input(&y).unwrap());
        let c = t.concat(&[xv, yv]).unwrap();
        let [p, q] = t.split_cols(c, [a, b]).unwrap();
        prop_assert_eq!(t.value(p).unwrap().to_tensor(), x.clone());
        prop_assert_eq!(t.value(q).unwrap().to_tensor(), y);
        let r = t.slice_rows(c, rows - 1, 1).unwrap();
        prop_assert_eq!(t.value(r).unwrap().as_slice()[..a].to_vec(), x.row(rows - 1).to_vec());
    }

    #[test]
    fn f32_activations_close_to_f64(v in -30.0f64..30.0) {
        let x = Tensor::from_slice(1, 1, &[v]).unwrap();
        let x32 = x.cast::<f32>();
        let (mut t, mut t32) = (Tape::<f64>::new(), Tape::<f32>::new());
        let (a, a32) = (t.input(&x).unwrap(), t32.input(&x32).unwrap());
        for k in 0..4 {
            let (y, y32) = match k {
                0 => (t.tanh(a).unwrap(), t32.tanh(a32).unwrap()),
                1 => (t.sigmoid(a).unwrap(), t32.sigmoid(a32).unwrap()),
                2 => (t.softplus(a, 0.0).unwrap(), t32.softplus(a32, 0.0).unwrap()),
                _ => (t.elu1(a).unwrap(), t32.elu1(a32).unwrap()),
            };
            let (y, y32) = (t.value(y).unwrap().as_slice()[0], t32.value(y32).unwrap().as_slice()[0] as f64);
            prop_assert!((y - y32).abs() <= 2e-6 * y.abs().max(1e-30) + 1e-37, "op {} at {}: {} vs {}", k, v, y, y32);
        }
    }
}
