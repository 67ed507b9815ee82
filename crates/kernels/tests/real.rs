//! `Real`: its conversions, its one rounding in `fma`, and which implementation each function
//! is for each type.

use mts3_kernels::{Real, fastmath};
use proptest::prelude::*;

fn bits<T: Real>(x: T) -> u64 {
    x.to_f64().to_bits()
}

#[test]
fn dtypes_are_the_safetensors_names() {
    assert_eq!(<f32 as Real>::DTYPE, "F32");
    assert_eq!(<f64 as Real>::DTYPE, "F64");
}

proptest! {
    /// f64 → f32 rounds to nearest, f32 → f64 is exact, f64 ↔ f64 is the identity.
    #[test]
    fn conversions_round_to_nearest_and_widen_exactly(x in any::<f64>()) {
        prop_assert_eq!(bits(<f32 as Real>::from_f64(x)), f64::from(x as f32).to_bits());
        prop_assert_eq!(<f64 as Real>::from_f64(x).to_bits(), x.to_bits());
        let y = x as f32;
        prop_assert_eq!(Real::to_f64(y).to_bits(), f64::from(y).to_bits());
        if y.is_finite() {
            prop_assert_eq!(<f32 as Real>::from_f64(Real::to_f64(y)).to_bits(), y.to_bits());
        }
    }

    /// `f32` takes the fast functions, `f64` the standard library's.
    #[test]
    fn f32_is_fast_and_f64_is_exact(x in -80.0f64..80.0) {
        let y = x as f32;
        prop_assert_eq!(Real::exp(y).to_bits(), fastmath::exp_f32(y).to_bits());
        prop_assert_eq!(Real::tanh(y).to_bits(), fastmath::tanh_f32(y).to_bits());
        prop_assert_eq!(Real::sigmoid(y).to_bits(), fastmath::sigmoid_f32(y).to_bits());
        prop_assert_eq!(Real::softplus(y).to_bits(), fastmath::softplus_f32(y).to_bits());
        prop_assert_eq!(Real::ln(y.abs()).to_bits(), y.abs().ln().to_bits());
        prop_assert_eq!(Real::sqrt(y.abs()).to_bits(), y.abs().sqrt().to_bits());
        prop_assert_eq!(Real::exp(x).to_bits(), x.exp().to_bits());
        prop_assert_eq!(Real::tanh(x).to_bits(), x.tanh().to_bits());
        let sig = 1.0 / (1.0 + (-x).exp());
        prop_assert!((Real::sigmoid(x) - sig).abs() <= 1e-15);
        let sp = x.max(0.0) + (-x.abs()).exp().ln_1p();
        prop_assert_eq!(Real::softplus(x).to_bits(), sp.to_bits());
    }
}

/// `fma` rounds once: `(1 + 2⁻¹²)² − (1 + 2⁻¹¹)` is `2⁻²⁴` exactly, which a product and a sum
/// round away to zero.
#[test]
fn fma_rounds_once() {
    let a = 1.0f32 + f32::powi(2.0, -12);
    let c = -(1.0f32 + f32::powi(2.0, -11));
    assert_eq!(Real::fma(a, a, c), f32::powi(2.0, -24));
    assert_eq!(std::hint::black_box(a) * a + c, 0.0);
    let a = 1.0f64 + f64::powi(2.0, -27);
    let c = -(1.0f64 + f64::powi(2.0, -26));
    assert_eq!(Real::fma(a, a, c), f64::powi(2.0, -54));
}

#[test]
fn all_finite_sees_every_non_finite_value() {
    fn check<T: Real>() {
        let v: Vec<T> = (0..37).map(|i| T::from_f64(i as f64 - 18.5)).collect();
        assert!(T::all_finite(&v) && T::all_finite(&[]));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for at in [0, 17, 36] {
                let mut w = v.clone();
                w[at] = T::from_f64(bad);
                assert!(!T::all_finite(&w), "{bad} at {at}");
                assert!(!w[at].is_finite());
            }
        }
        assert!(T::from_f64(f64::MIN_POSITIVE).is_finite());
    }
    check::<f32>();
    check::<f64>();
}

#[test]
fn max_and_min_ignore_a_nan() {
    fn check<T: Real>() {
        let (one, nan) = (T::one(), T::from_f64(f64::NAN));
        assert_eq!(one.max(nan), one);
        assert_eq!(nan.min(one), one);
        assert_eq!(T::zero().max(one), one);
        assert_eq!((-one).abs(), one);
    }
    check::<f32>();
    check::<f64>();
}
