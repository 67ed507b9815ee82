//! Central finite-difference checks (f64) of every built-in operation's backward.

use mts3_kernels::Trans;
use mts3_nn::gradcheck::{GradCheckConfig, assert_gradients};
use mts3_nn::{ParamStore, Result, Tape, Tensor, Var};
use rand::{Rng, SeedableRng};

fn rand_t(rng: &mut impl Rng, r: usize, c: usize) -> Tensor<f64> {
    Tensor::from_fn(r, c, |_, _| rng.random_range(-1.5..1.5))
}

fn rng(seed: u64) -> rand_chacha::ChaCha8Rng {
    rand_chacha::ChaCha8Rng::seed_from_u64(seed)
}

/// Weighted sum with fixed irregular weights, so every output element matters differently.
fn wsum(tape: &mut Tape<f64>, y: Var) -> Result<Var> {
    let (r, c) = tape.shape(y)?;
    let w = Tensor::from_fn(r, c, |i, j| 0.3 + ((i * 7 + j * 3) % 5) as f64 * 0.37);
    let w = tape.input(&w)?;
    let p = tape.mul(y, w)?;
    tape.sum(p)
}

fn check(inputs: &[Tensor<f64>], f: impl FnMut(&mut Tape<f64>, &[Var]) -> Result<Var>) {
    let mut f = f;
    let mut store = ParamStore::new();
    assert_gradients(
        &mut store,
        inputs,
        |t, _, v| f(t, v),
        GradCheckConfig::default(),
    )
    .unwrap();
}

#[test]
fn unary_activations() {
    let mut g = rng(1);
    // Keep inputs away from the kink of ReLU / ELU+1 so the finite difference is smooth.
    let x = Tensor::from_fn(3, 4, |i, j| {
        let v: f64 = g.random_range(0.1..1.5);
        if (i + j) % 2 == 0 { v } else { -v }
    });
    check(std::slice::from_ref(&x), |t, v| {
        let y = t.relu(v[0])?;
        wsum(t, y)
    });
    check(std::slice::from_ref(&x), |t, v| {
        let y = t.elu1(v[0])?;
        wsum(t, y)
    });
    check(std::slice::from_ref(&x), |t, v| {
        let y = t.softplus(v[0], 1e-4)?;
        wsum(t, y)
    });
    check(std::slice::from_ref(&x), |t, v| {
        let y = t.sigmoid(v[0])?;
        wsum(t, y)
    });
    check(std::slice::from_ref(&x), |t, v| {
        let y = t.tanh(v[0])?;
        wsum(t, y)
    });
    check(std::slice::from_ref(&x), |t, v| {
        let y = t.exp(v[0])?;
        wsum(t, y)
    });
    check(std::slice::from_ref(&x), |t, v| {
        let y = t.square(v[0])?;
        wsum(t, y)
    });
    check(std::slice::from_ref(&x), |t, v| {
        let y = t.affine(v[0], -1.7, 0.3)?;
        wsum(t, y)
    });
    let pos = Tensor::from_fn(3, 4, |i, j| 0.2 + (i + 2 * j) as f64 * 0.3);
    check(&[pos], |t, v| {
        let y = t.ln(v[0])?;
        wsum(t, y)
    });
}

#[test]
fn binary_and_broadcast() {
    let mut g = rng(2);
    let a = rand_t(&mut g, 3, 5);
    let b = rand_t(&mut g, 3, 5);
    let row = rand_t(&mut g, 1, 5);
    let far = Tensor::from_fn(3, 5, |i, j| 1.0 + (i * 5 + j) as f64 * 0.1);
    check(&[a.clone(), b.clone()], |t, v| {
        let y = t.add(v[0], v[1])?;
        wsum(t, y)
    });
    check(&[a.clone(), b.clone()], |t, v| {
        let y = t.sub(v[0], v[1])?;
        wsum(t, y)
    });
    check(&[a.clone(), b.clone()], |t, v| {
        let y = t.mul(v[0], v[1])?;
        wsum(t, y)
    });
    check(&[a.clone(), far], |t, v| {
        let y = t.div(v[0], v[1])?;
        wsum(t, y)
    });
    check(&[a.clone(), row.clone()], |t, v| {
        let y = t.add_row(v[0], v[1])?;
        wsum(t, y)
    });
    check(&[a.clone(), row], |t, v| {
        let y = t.mul_row(v[0], v[1])?;
        wsum(t, y)
    });
    // The same Var twice in one op: both gradient contributions must arrive.
    check(std::slice::from_ref(&a), |t, v| {
        let y = t.mul(v[0], v[0])?;
        wsum(t, y)
    });
    check(std::slice::from_ref(&a), |t, v| {
        let y = t.add(v[0], v[0])?;
        let z = t.mul(y, v[0])?;
        wsum(t, z)
    });
}

#[test]
fn matmul_all_transposes() {
    let mut g = rng(3);
    let (m, k, n) = (3, 4, 2);
    for (ta, tb) in [
        (Trans::No, Trans::No),
        (Trans::Yes, Trans::No),
        (Trans::No, Trans::Yes),
        (Trans::Yes, Trans::Yes),
    ] {
        let a = if ta == Trans::Yes {
            rand_t(&mut g, k, m)
        } else {
            rand_t(&mut g, m, k)
        };
        let b = if tb == Trans::Yes {
            rand_t(&mut g, n, k)
        } else {
            rand_t(&mut g, k, n)
        };
        check(&[a, b], |t, v| {
            let y = t.matmul_t(v[0], ta, v[1], tb)?;
            wsum(t, y)
        });
    }
}

#[test]
fn matmul_matches_dense_reference() {
    let mut g = rng(4);
    let a = rand_t(&mut g, 5, 3);
    let b = rand_t(&mut g, 3, 4);
    let mut t = Tape::new();
    let (av, bv) = (t.input(&a).unwrap(), t.input(&b).unwrap());
    let c = t.matmul(av, bv).unwrap();
    let want = Tensor::from_fn(5, 4, |i, j| {
        (0..3)
            .map(|l| a.get(i, l).unwrap() * b.get(l, j).unwrap())
            .sum()
    });
    assert!(t.value(c).unwrap().to_tensor().max_abs_diff(&want) < 1e-14);
}

#[test]
fn linear_with_and_without_bias() {
    let mut g = rng(5);
    let x = rand_t(&mut g, 4, 3);
    let w = rand_t(&mut g, 2, 3);
    let b = rand_t(&mut g, 1, 2);
    check(&[x.clone(), w.clone(), b], |t, v| {
        let y = t.linear(v[0], v[1], Some(v[2]))?;
        wsum(t, y)
    });
    check(&[x, w], |t, v| {
        let y = t.linear(v[0], v[1], None)?;
        wsum(t, y)
    });
}

#[test]
fn layer_norm_softmax() {
    let mut g = rng(6);
    let x = rand_t(&mut g, 3, 5);
    let gamma = rand_t(&mut g, 1, 5);
    let beta = rand_t(&mut g, 1, 5);
    check(&[x.clone(), gamma, beta], |t, v| {
        let y = t.layer_norm(v[0], v[1], v[2], 1e-5)?;
        wsum(t, y)
    });
    check(&[x], |t, v| {
        let y = t.softmax(v[0])?;
        wsum(t, y)
    });
}

#[test]
fn concat_slice_split_reductions() {
    let mut g = rng(7);
    let a = rand_t(&mut g, 3, 2);
    let b = rand_t(&mut g, 3, 4);
    let c = rand_t(&mut g, 3, 1);
    check(&[a.clone(), b.clone(), c], |t, v| {
        let y = t.concat(&[v[0], v[1], v[2]])?;
        wsum(t, y)
    });
    check(std::slice::from_ref(&b), |t, v| {
        let y = t.slice_cols(v[0], 1, 2)?;
        wsum(t, y)
    });
    check(std::slice::from_ref(&b), |t, v| {
        let [p, q] = t.split_cols(v[0], [3, 1])?;
        let p2 = t.square(p)?;
        let s1 = t.sum(p2)?;
        let s2 = wsum(t, q)?;
        t.add(s1, s2)
    });
    check(std::slice::from_ref(&b), |t, v| t.mean(v[0]));
    check(&[a.clone(), a.clone()], |t, v| {
        let z = t.tanh(v[1])?;
        t.mse(v[0], z)
    });
    check(std::slice::from_ref(&b), |t, v| {
        let y = t.sum_rows(v[0])?;
        wsum(t, y)
    });
}

#[test]
fn detach_stops_gradient() {
    let x = Tensor::from_slice(1, 2, &[0.5, -0.25]).unwrap();
    let mut t = Tape::<f64>::new();
    let xv = t.leaf(&x, true).unwrap();
    let y = t.square(xv).unwrap();
    let d = t.detach(y).unwrap();
    let z = t.mul(d, xv).unwrap(); // dz/dx = d = x² (detached), not 3x²
    let s = t.sum(z).unwrap();
    t.backward(s).unwrap();
    assert_eq!(t.grad(xv).unwrap().as_slice(), &[0.25, 0.0625]);
}

#[test]
fn bad_input_is_a_typed_error() {
    let mut t = Tape::<f32>::new();
    let a = t.input(&Tensor::zeros(2, 3)).unwrap();
    let b = t.input(&Tensor::zeros(3, 3)).unwrap();
    assert!(matches!(t.add(a, b), Err(mts3_nn::NnError::Shape { .. })));
    assert!(matches!(
        t.matmul(a, a),
        Err(mts3_nn::NnError::Shape { .. })
    ));
    assert!(matches!(
        t.backward(a),
        Err(mts3_nn::NnError::NotScalar { .. })
    ));
    let nan = Tensor::from_slice(1, 1, &[f32::NAN]).unwrap();
    assert!(matches!(
        t.input(&nan),
        Err(mts3_nn::NnError::NonFinite { .. })
    ));
    let neg = t
        .input(&Tensor::from_slice(1, 1, &[-1.0]).unwrap())
        .unwrap();
    assert!(t.ln(neg).is_err());
    t.reset();
    assert!(matches!(t.relu(a), Err(mts3_nn::NnError::StaleVar { .. })));
    assert!(Tensor::<f32>::new(2, 2, vec![0.0; 3]).is_err());
}

/// The checker itself must catch a wrong backward.
#[test]
fn gradcheck_detects_a_wrong_backward() {
    use mts3_nn::gradcheck::check_gradients;
    use mts3_nn::{BackwardCtx, CustomOp, InGrads, Inputs, Outputs, Pool};
    use std::sync::Arc;
    struct Cube;
    impl CustomOp<f64> for Cube {
        fn name(&self) -> &'static str {
            "cube"
        }

        fn arity(&self) -> usize {
            1
        }
        fn forward(&self, ins: &Inputs<'_, f64>, out: &mut Outputs<'_, f64>) -> Result<()> {
            let x = ins.get(0);
            let o = out.alloc(x.rows(), x.cols());
            let (outs, _) = out.buffers();
            for (y, x) in outs[o].as_mut_slice().iter_mut().zip(x.as_slice()) {
                *y = x * x * x;
            }
            Ok(())
        }
        fn backward(
            &self,
            ctx: &BackwardCtx<'_, f64>,
            g: &mut InGrads<'_, f64>,
            _: &mut Pool<f64>,
        ) -> Result<()> {
            let (Some(dy), Some(dx)) = (ctx.out_grad(0), g.get_mut(0)) else {
                return Ok(());
            };
            for ((d, dy), x) in dx
                .iter_mut()
                .zip(dy.as_slice())
                .zip(ctx.input(0).as_slice())
            {
                *d += 2.9 * x * x * dy; // wrong: should be 3
            }
            Ok(())
        }
    }
    let op: Arc<dyn CustomOp<f64>> = Arc::new(Cube);
    let x = Tensor::from_slice(1, 3, &[0.5, -1.0, 2.0]).unwrap();
    let mut store = ParamStore::new();
    let r = check_gradients(
        &mut store,
        &[x],
        |t, _, v| {
            let y = t.custom(&op, &[v[0]])?.get(0);
            t.sum(y)
        },
        GradCheckConfig::default(),
    )
    .unwrap();
    assert!(!r.passed && r.max_err > 0.01, "{r:?}");
}

#[test]
fn flush_denormals_flushes_on_this_thread() {
    // Run in a fresh thread: the mode is per thread and must not leak into other tests.
    std::thread::spawn(|| {
        let tiny = std::hint::black_box(1e-30_f32);
        assert!(tiny * 1e-10 > 0.0, "subnormal result expected before");
        if mts3_nn::flush_denormals() {
            assert_eq!(std::hint::black_box(tiny) * 1e-10, 0.0);
        }
    })
    .join()
    .unwrap();
}

#[test]
fn var_from_another_tape_is_rejected() {
    let mut a = Tape::<f64>::new();
    let mut b = Tape::<f64>::new();
    let x = a.input(&Tensor::zeros(1, 1)).unwrap();
    let _y = b.input(&Tensor::zeros(1, 1)).unwrap();
    assert!(matches!(b.relu(x), Err(mts3_nn::NnError::StaleVar { .. })));
    assert!(a.relu(x).is_ok());
}

#[test]
fn second_backward_is_an_error() {
    let mut t = Tape::<f64>::new();
    let x = t
        .leaf(&Tensor::from_slice(1, 1, &[2.0]).unwrap(), true)
        .unwrap();
    let y = t.square(x).unwrap();
    t.backward(y).unwrap();
    assert!(matches!(
        t.backward(y),
        Err(mts3_nn::NnError::BackwardTwice)
    ));
    assert_eq!(t.grad(x).unwrap().as_slice(), &[4.0]);
    t.reset();
    let x = t
        .leaf(&Tensor::from_slice(1, 1, &[3.0]).unwrap(), true)
        .unwrap();
    let y = t.square(x).unwrap();
    t.backward(y).unwrap();
    assert_eq!(t.grad(x).unwrap().as_slice(), &[6.0]);
}

#[test]
fn gather_and_scatter_rows() {
    use mts3_nn::RowIndex;
    let mut g = rng(21);
    let keep = [true, false, false, true, true, false, true];
    let index = RowIndex::from_mask(&keep).unwrap();
    assert_eq!(index.rows(), &[0, 3, 4, 6]);
    assert_eq!((index.len(), index.total(), index.is_all()), (4, 7, false));
    let x = rand_t(&mut g, 7, 3);
    // Gather: the kept rows in order; its backward scatters (the dropped rows get none).
    check(std::slice::from_ref(&x), |t, v| {
        let y = t.gather_rows(v[0], &index)?;
        wsum(t, y)
    });
    let short = rand_t(&mut g, 4, 3);
    check(std::slice::from_ref(&short), |t, v| {
        let y = t.scatter_rows(v[0], &index)?;
        wsum(t, y)
    });
    // A network on the kept rows, scattered back, through a nonlinearity: the chain the
    // encoders on observed rows run.
    check(std::slice::from_ref(&x), |t, v| {
        let y = t.gather_rows(v[0], &index)?;
        let y = t.tanh(y)?;
        let y = t.scatter_rows(y, &index)?;
        wsum(t, y)
    });

    let mut t = Tape::<f64>::new();
    let xv = t.input(&x).unwrap();
    let y = t.gather_rows(xv, &index).unwrap();
    let z = t.scatter_rows(y, &index).unwrap();
    let (xs, zs) = (x.as_slice(), t.value(z).unwrap().as_slice().to_vec());
    for (row, &k) in keep.iter().enumerate() {
        let want: &[f64] = if k {
            &xs[row * 3..row * 3 + 3]
        } else {
            &[0.0; 3]
        };
        assert_eq!(&zs[row * 3..row * 3 + 3], want, "row {row}");
    }
    // Shapes are checked against the index.
    let wrong = t.input(&Tensor::zeros(6, 3)).unwrap();
    assert!(matches!(
        t.gather_rows(wrong, &index),
        Err(mts3_nn::NnError::Shape { .. })
    ));
    assert!(matches!(
        t.scatter_rows(wrong, &index),
        Err(mts3_nn::NnError::Shape { .. })
    ));
    let all = RowIndex::from_mask(&[true; 3]).unwrap();
    assert!(all.is_all() && !all.is_empty());
}
