//! `RowProduct`, the packed batch-1 product of the streaming filter, against a dense f64
//! reference: every layout (dot products below 16 outputs, panels of 16, 32, 48 and 64 and
//! their mixtures above), both packings, bias or none, `Replace` and `Add`, with and without
//! the list of non-zero inputs, with and without FMA, in every instruction set's copy.

use faer::Accum;
use mts3_belief::RowProduct;
use mts3_kernels::{Isa, Kernel, Real};
use proptest::prelude::*;

/// A case: sizes, input-major weights, an input with some exact zeros, a bias, a start `y`.
#[derive(Debug, Clone)]
struct Case {
    input: usize,
    output: usize,
    w: Vec<f64>,
    x: Vec<f64>,
    bias: Option<Vec<f64>>,
    y0: Vec<f64>,
}

fn case() -> impl Strategy<Value = Case> {
    (1usize..150, 1usize..150).prop_flat_map(|(input, output)| {
        (
            proptest::collection::vec(-1.0f64..1.0, input * output),
            proptest::collection::vec((-2.0f64..2.0, proptest::bool::weighted(0.4)), input),
            proptest::option::of(proptest::collection::vec(-1.0f64..1.0, output)),
            proptest::collection::vec(-1.0f64..1.0, output),
        )
            .prop_map(move |(w, x, bias, y0)| Case {
                input,
                output,
                w,
                x: x.into_iter()
                    .map(|(v, zero)| if zero { 0.0 } else { v })
                    .collect(),
                bias,
                y0,
            })
    })
}

/// `b + xᵀ W` (plus `y0` for `Add`), dense and in f64.
fn reference(k: &Case, add: bool) -> Vec<f64> {
    (0..k.output)
        .map(|o| {
            let s: f64 = (0..k.input).map(|i| k.x[i] * k.w[i * k.output + o]).sum();
            let b = k.bias.as_ref().map_or(0.0, |b| b[o]);
            if add { k.y0[o] + b + s } else { b + s }
        })
        .collect()
}

fn packed<T: Real>(k: &Case, output_major: bool) -> RowProduct<T> {
    let conv = |v: &[f64]| v.iter().map(|&x| T::from_f64(x)).collect::<Vec<T>>();
    let p = if output_major {
        let mut t = vec![0.0; k.w.len()];
        for i in 0..k.input {
            for o in 0..k.output {
                t[o * k.input + i] = k.w[i * k.output + o];
            }
        }
        RowProduct::from_output_major(&conv(&t), k.input, k.output).unwrap()
    } else {
        RowProduct::from_input_major(&conv(&k.w), k.input, k.output).unwrap()
    };
    match &k.bias {
        Some(b) => p.with_bias(&conv(b)).unwrap(),
        None => p,
    }
}

/// The largest error relative to the magnitudes summed, `Σ |x_i w_io| + |b_o| (+ |y0_o|)`.
fn worst(k: &Case, got: &[f64], add: bool) -> f64 {
    let want = reference(k, add);
    (0..k.output)
        .map(|o| {
            let scale: f64 = (0..k.input)
                .map(|i| (k.x[i] * k.w[i * k.output + o]).abs())
                .sum::<f64>()
                + k.bias.as_ref().map_or(0.0, |b| b[o].abs())
                + if add { k.y0[o].abs() } else { 0.0 }
                + 1e-300;
            (got[o] - want[o]).abs() / scale
        })
        .fold(0.0, f64::max)
}

#[inline(always)]
fn run<T: Real, const FMA: bool>(p: &RowProduct<T>, k: &Case, nz: bool, add: bool) -> Vec<T> {
    let x: Vec<T> = k.x.iter().map(|&v| T::from_f64(v)).collect();
    let mut y: Vec<T> = k.y0.iter().map(|&v| T::from_f64(v)).collect();
    let mut idx = vec![0u32; k.input];
    let n = RowProduct::nonzeros(&x, &mut idx);
    let accum = if add { Accum::Add } else { Accum::Replace };
    let nz = nz.then_some(&idx[..n]);
    if FMA {
        p.apply_fused(&x, nz, &mut y, accum);
    } else {
        p.apply(&x, nz, &mut y, accum);
    }
    y
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    /// f64 to 1e-14 of the magnitudes summed, f32 to 1e-6: every layout, packing, bias, accum.
    #[test]
    fn equals_the_dense_product(k in case(), output_major: bool, add: bool, nz: bool) {
        let p64 = packed::<f64>(&k, output_major);
        prop_assert_eq!((p64.input(), p64.output(), p64.macs()), (k.input, k.output, k.input * k.output));
        let got = run::<f64, false>(&p64, &k, nz, add);
        prop_assert!(worst(&k, &got, add) < 1e-14, "f64 {}", worst(&k, &got, add));
        let got = run::<f64, true>(&p64, &k, nz, add);
        prop_assert!(worst(&k, &got, add) < 1e-14, "f64 fma {}", worst(&k, &got, add));
        let p32 = packed::<f32>(&k, output_major);
        for fma in [false, true] {
            let got = if fma { run::<f32, true>(&p32, &k, nz, add) } else { run::<f32, false>(&p32, &k, nz, add) };
            let got: Vec<f64> = got.iter().map(|&v| f64::from(v)).collect();
            // The inputs were rounded to f32 too: compare against the reference of the
            // rounded case.
            let r = Case {
                w: k.w.iter().map(|&v| f64::from(v as f32)).collect(),
                x: k.x.iter().map(|&v| f64::from(v as f32)).collect(),
                bias: k.bias.as_ref().map(|b| b.iter().map(|&v| f64::from(v as f32)).collect()),
                y0: k.y0.iter().map(|&v| f64::from(v as f32)).collect(),
                ..k.clone()
            };
            prop_assert!(worst(&r, &got, add) < 1e-6 * (k.input as f64).sqrt().max(1.0), "f32 fma={fma} {}", worst(&r, &got, add));
        }
    }

    /// Skipping the zero inputs changes no bit; the two packings give the same bits.
    #[test]
    fn the_zero_skip_and_the_packing_change_no_bit(k in case(), add: bool) {
        let (a, b) = (packed::<f32>(&k, false), packed::<f32>(&k, true));
        let dense = run::<f32, false>(&a, &k, false, add);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        prop_assert_eq!(bits(&run::<f32, false>(&a, &k, true, add)), bits(&dense));
        prop_assert_eq!(bits(&run::<f32, false>(&b, &k, false, add)), bits(&dense));
        let fused = run::<f32, true>(&a, &k, false, add);
        prop_assert_eq!(bits(&run::<f32, true>(&a, &k, true, add)), bits(&fused));
    }

    /// The FMA rule: in every instruction set's copy (the portable one's `fma` a software
    /// routine) both products give the same bits.
    #[test]
    fn the_instruction_set_changes_no_bit(k in case(), add: bool) {
        let p = packed::<f32>(&k, false);
        let bits = |v: Vec<f32>| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let (plain, fused) = (bits(run::<f32, false>(&p, &k, true, add)), bits(run::<f32, true>(&p, &k, true, add)));
        for isa in Isa::available() {
            prop_assert_eq!(&bits(isa.run(Apply { p: &p, k: &k, add, fused: false })), &plain, "{:?}", isa);
            prop_assert_eq!(&bits(isa.run(Apply { p: &p, k: &k, add, fused: true })), &fused, "{:?} fused", isa);
        }
    }
}

/// [`run`] as a kernel of each instruction set.
struct Apply<'a> {
    p: &'a RowProduct<f32>,
    k: &'a Case,
    add: bool,
    fused: bool,
}

impl Kernel for Apply<'_> {
    type Output = Vec<f32>;
    #[inline(always)]
    fn run(self) -> Vec<f32> {
        if self.fused {
            run::<f32, true>(self.p, self.k, true, self.add)
        } else {
            run::<f32, false>(self.p, self.k, true, self.add)
        }
    }
}

/// Wrong lengths are refused with the argument named.
#[test]
fn wrong_lengths_are_refused() {
    let e = RowProduct::<f32>::from_input_major(&[1.0; 5], 2, 3).unwrap_err();
    assert!(e.to_string().contains("row product weights"), "{e}");
    let e = RowProduct::<f32>::from_output_major(&[1.0; 7], 2, 3).unwrap_err();
    assert!(e.to_string().contains("expected 6"), "{e}");
    let p = RowProduct::<f32>::from_input_major(&[1.0; 6], 2, 3).unwrap();
    let e = p.with_bias(&[0.0; 2]).unwrap_err();
    assert!(e.to_string().contains("row product bias"), "{e}");
}
