//! Attention, Transformer blocks, log-softmax / cross-entropy: finite-difference checks, a dense
//! reference, and a next-token learning test.

use std::sync::Arc;

use mts3_nn::gradcheck::{GradCheckConfig, assert_gradients};
use mts3_nn::layers::{
    AttentionOp, MultiHeadAttention, TransformerDecoderBlock, TransformerEncoderBlock,
    sinusoidal_encoding,
};
use mts3_nn::{Adam, AdamConfig, CustomOp, Linear, ParamStore, Result, Tape, Tensor, Var};
use rand::{Rng, SeedableRng};

fn rng(seed: u64) -> rand_chacha::ChaCha8Rng {
    rand_chacha::ChaCha8Rng::seed_from_u64(seed)
}

fn rand_t(rng: &mut impl Rng, r: usize, c: usize) -> Tensor<f64> {
    Tensor::from_fn(r, c, |_, _| rng.random_range(-1.0..1.0))
}

fn wsum(tape: &mut Tape<f64>, y: Var) -> Result<Var> {
    let (r, c) = tape.shape(y)?;
    let w = Tensor::from_fn(r, c, |i, j| 0.3 + ((i * 7 + j * 3) % 5) as f64 * 0.37);
    let w = tape.input(&w)?;
    let p = tape.mul(y, w)?;
    tape.sum(p)
}

#[test]
fn log_softmax_and_cross_entropy_gradcheck() {
    let mut g = rng(20);
    let x = rand_t(&mut g, 3, 4);
    let target = Tensor::from_fn(3, 4, |i, j| if j == (i + 1) % 4 { 1.0 } else { 0.0 });
    let mut store = ParamStore::new();
    assert_gradients(
        &mut store,
        std::slice::from_ref(&x),
        |t, _, v| {
            let y = t.log_softmax(v[0])?;
            wsum(t, y)
        },
        GradCheckConfig::default(),
    )
    .unwrap();
    assert_gradients(
        &mut store,
        &[x.clone(), target.clone()],
        |t, _, v| t.cross_entropy(v[0], v[1]),
        GradCheckConfig::default(),
    )
    .unwrap();
    // Value: −mean over rows of log softmax at the target.
    let mut t = Tape::new();
    let (xv, tv) = (t.input(&x).unwrap(), t.input(&target).unwrap());
    let ce = t.cross_entropy(xv, tv).unwrap();
    let want: f64 = (0..3)
        .map(|i| {
            let row = x.row(i);
            let lse = row.iter().map(|v| v.exp()).sum::<f64>().ln();
            -(row[(i + 1) % 4] - lse)
        })
        .sum::<f64>()
        / 3.0;
    assert!((t.value(ce).unwrap().as_slice()[0] - want).abs() < 1e-12);
}

#[test]
fn attention_op_gradcheck_and_dense_reference() {
    let mut g = rng(21);
    let (b, tq, d) = (2, 3, 4);
    for causal in [false, true] {
        let op: Arc<dyn CustomOp<f64>> = Arc::new(AttentionOp {
            batch: b,
            heads: 2,
            causal,
        });
        let (q, k, v) = (
            rand_t(&mut g, b * tq, d),
            rand_t(&mut g, b * tq, d),
            rand_t(&mut g, b * tq, d),
        );
        let mut store = ParamStore::new();
        assert_gradients(
            &mut store,
            &[q.clone(), k.clone(), v.clone()],
            |t, _, x| {
                let o = t.custom(&op, &[x[0], x[1], x[2]])?.get(0);
                wsum(t, o)
            },
            GradCheckConfig::default(),
        )
        .unwrap();
        // Dense reference, head by head.
        let mut t = Tape::new();
        let (qv, kv, vv) = (
            t.input(&q).unwrap(),
            t.input(&k).unwrap(),
            t.input(&v).unwrap(),
        );
        let o = t.custom(&op, &[qv, kv, vv]).unwrap().get(0);
        let o = t.value(o).unwrap().to_tensor();
        let dk = 2;
        for bi in 0..b {
            for h in 0..2 {
                for i in 0..tq {
                    let live = if causal { i + 1 } else { tq };
                    let s: Vec<f64> = (0..live)
                        .map(|j| {
                            (0..dk)
                                .map(|c| {
                                    q.get(bi * tq + i, h * dk + c).unwrap()
                                        * k.get(bi * tq + j, h * dk + c).unwrap()
                                })
                                .sum::<f64>()
                                / (dk as f64).sqrt()
                        })
                        .collect();
                    let m = s.iter().copied().fold(f64::MIN, f64::max);
                    let z: f64 = s.iter().map(|x| (x - m).exp()).sum();
                    for c in 0..dk {
                        let want: f64 = (0..live)
                            .map(|j| (s[j] - m).exp() / z * v.get(bi * tq + j, h * dk + c).unwrap())
                            .sum();
                        assert!((o.get(bi * tq + i, h * dk + c).unwrap() - want).abs() < 1e-12);
                    }
                }
            }
        }
    }
}

#[test]
fn mha_and_transformer_blocks_gradcheck() {
    let mut g = rng(22);
    let (b, t_len, d) = (2, 3, 4);
    let x = rand_t(&mut g, b * t_len, d);
    let mem = rand_t(&mut g, b * 2, d);
    let cfg = GradCheckConfig::default();
    let mut store = ParamStore::new();
    let mha = MultiHeadAttention::new(&mut store, "mha", d, 2, b, &mut g).unwrap();
    assert_gradients(
        &mut store,
        &[x.clone(), mem.clone()],
        |t, s, v| {
            let y = mha.forward(t, s, v[0], v[1], false)?;
            wsum(t, y)
        },
        cfg,
    )
    .unwrap();
    let mut store = ParamStore::new();
    let enc = TransformerEncoderBlock::new(&mut store, "enc", d, 2, 6, b, true, &mut g).unwrap();
    assert_gradients(
        &mut store,
        std::slice::from_ref(&x),
        |t, s, v| {
            let y = enc.forward(t, s, v[0])?;
            wsum(t, y)
        },
        cfg,
    )
    .unwrap();
    let mut store = ParamStore::new();
    let dec = TransformerDecoderBlock::new(&mut store, "dec", d, 2, 6, b, &mut g).unwrap();
    assert_gradients(
        &mut store,
        &[x, mem],
        |t, s, v| {
            let y = dec.forward(t, s, v[0], v[1])?;
            wsum(t, y)
        },
        cfg,
    )
    .unwrap();
}

#[test]
fn positional_encoding_values() {
    let pe = sinusoidal_encoding::<f64>(2, 5, 6);
    assert_eq!(pe.shape(), (10, 6));
    // Row 7 is position 2 of the second sequence.
    let want = |t: f64, j: usize| {
        let f = 10000f64.powf(-((j - j % 2) as f64) / 6.0);
        if j % 2 == 0 {
            (t * f).sin()
        } else {
            (t * f).cos()
        }
    };
    for j in 0..6 {
        assert!((pe.get(7, j).unwrap() - want(2.0, j)).abs() < 1e-15);
        assert!((pe.get(2, j).unwrap() - pe.get(7, j).unwrap()).abs() < 1e-15);
    }
}

/// Sequences x₀ x₁ x₀ x₁ … over 6 tokens with random x₀, x₁: from position 1 on, the next token
/// is the one two positions back, which a causal one-layer Transformer must find by attention.
/// Must reach ≥ 98 % next-token accuracy on fresh sequences (chance is 1/6).
#[test]
fn small_transformer_learns_next_token_pattern() {
    let (v, t_len, b, d) = (6usize, 8usize, 16usize, 16usize);
    let mut g = rng(23);
    let mut store = ParamStore::<f32>::new();
    let embed = Linear::new(&mut store, "embed", v, d, false, &mut g).unwrap();
    let block = TransformerEncoderBlock::new(&mut store, "enc", d, 2, 32, b, true, &mut g).unwrap();
    let head = Linear::new(&mut store, "head", d, v, true, &mut g).unwrap();
    let pe = sinusoidal_encoding::<f32>(b, t_len, d);
    let mut adam = Adam::new(
        AdamConfig {
            lr: 3e-3,
            ..AdamConfig::default()
        }
        .check()
        .unwrap(),
    );
    let batch = |g: &mut rand_chacha::ChaCha8Rng| {
        let seqs: Vec<[usize; 2]> = (0..b)
            .map(|_| [g.random_range(0..v), g.random_range(0..v)])
            .collect();
        let tok = |r: usize| seqs[r / t_len][(r % t_len) % 2];
        let x = Tensor::from_fn(b * t_len, v, |r, j| if tok(r) == j { 1.0 } else { 0.0 });
        // Target at position p is token p + 1; position 0 (unpredictable) and the last one carry no target.
        let y = Tensor::from_fn(b * t_len, v, |r, j| {
            let p = r % t_len;
            if p >= 1 && p + 1 < t_len && tok(r + 1) == j {
                1.0
            } else {
                0.0
            }
        });
        (x, y)
    };
    let mut tape = Tape::new();
    let forward = |tape: &mut Tape<f32>, store: &ParamStore<f32>, x: &Tensor<f32>| {
        let xv = tape.input(x).unwrap();
        let e = embed.forward(tape, store, xv).unwrap();
        let p = tape.input(&pe).unwrap();
        let h = tape.add(e, p).unwrap();
        let h = block.forward(tape, store, h).unwrap();
        head.forward(tape, store, h).unwrap()
    };
    for _ in 0..400 {
        let (x, y) = batch(&mut g);
        tape.reset();
        let logits = forward(&mut tape, &store, &x);
        let yv = tape.input(&y).unwrap();
        let loss = tape.cross_entropy(logits, yv).unwrap();
        tape.backward(loss).unwrap();
        store.zero_grad();
        tape.accumulate_param_grads(&mut store).unwrap();
        adam.step(&mut store).unwrap();
    }
    let (mut right, mut total) = (0, 0);
    for _ in 0..4 {
        let (x, y) = batch(&mut g);
        tape.reset();
        let logits = forward(&mut tape, &store, &x);
        let l = tape.value(logits).unwrap().to_tensor();
        for r in 0..b * t_len {
            if let Some(want) = y.row(r).iter().position(|&p| p == 1.0) {
                let got = (0..v)
                    .max_by(|&a, &c| l.get(r, a).unwrap().total_cmp(&l.get(r, c).unwrap()))
                    .unwrap();
                right += usize::from(got == want);
                total += 1;
            }
        }
    }
    let acc = right as f64 / total as f64;
    eprintln!("transformer next-token accuracy {acc}");
    assert!(acc >= 0.98, "accuracy {acc}");
}
