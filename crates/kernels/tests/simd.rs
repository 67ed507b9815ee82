//! The dispatch: it chooses an instruction set this CPU has, and under the FMA rule every copy
//! of a kernel gives the same bits.

use mts3_kernels::{Isa, Kernel, Real, multiversion};

#[test]
fn the_detected_instruction_set_is_one_this_cpu_runs() {
    let isa = Isa::detected();
    assert!(isa.is_available());
    assert_eq!(Isa::detected(), isa, "detected once, the same every time");
    let available = Isa::available();
    assert_eq!(available.first(), Some(&Isa::Portable));
    assert_eq!(available.last(), Some(&isa));
    assert!(available.windows(2).all(|w| w[0] < w[1]));
    #[cfg(target_arch = "x86_64")]
    {
        let avx2 = std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
        assert_eq!(Isa::Avx2.is_available(), avx2);
        assert_eq!(
            Isa::Avx512.is_available(),
            avx2 && std::is_x86_feature_detected!("avx512f")
        );
    }
}

#[test]
fn names_round_trip() {
    for &isa in Isa::ALL {
        assert_eq!(Isa::from_name(isa.name()), Some(isa));
    }
    assert_eq!(Isa::from_name("neon"), None);
}

/// A dot product with a fused multiply–add per element (in a fixed number of partial sums)
/// and a product and a sum per element: the kind of kernel the rule is about.
struct Dots<'a> {
    a: &'a [f32],
    b: &'a [f32],
}

impl Kernel for Dots<'_> {
    type Output = ([f32; 16], [f32; 16]);
    #[inline(always)]
    fn run(self) -> Self::Output {
        let (mut fused, mut plain) = ([0.0f32; 16], [0.0f32; 16]);
        for (x, y) in self.a.chunks_exact(16).zip(self.b.chunks_exact(16)) {
            for l in 0..16 {
                fused[l] = x[l].fma(y[l], fused[l]);
                plain[l] += x[l] * y[l];
            }
        }
        (fused, plain)
    }
}

#[test]
fn every_instruction_set_gives_the_same_bits() {
    let a: Vec<f32> = (0..1024).map(|i| (i as f32 * 0.37).sin()).collect();
    let b: Vec<f32> = (0..1024).map(|i| (i as f32 * 0.11).cos() / 3.0).collect();
    let bits = |v: &[f32; 16]| v.map(f32::to_bits);
    type Bits = ([u32; 16], [u32; 16]);
    let runs: Vec<(Isa, Bits)> = Isa::available()
        .into_iter()
        .map(|isa| {
            let (f, p) = isa.run(Dots { a: &a, b: &b });
            (isa, (bits(&f), bits(&p)))
        })
        .collect();
    let (f, p) = runs[0].1;
    assert_ne!(f, p, "the fused sums round differently from the plain ones");
    for (isa, got) in &runs {
        assert_eq!(*got, (f, p), "{isa:?}");
    }
}

#[test]
fn an_instruction_set_this_cpu_lacks_is_refused() {
    for &isa in Isa::ALL {
        let got = std::panic::catch_unwind(|| isa.run(Dots { a: &[], b: &[] }));
        assert_eq!(got.is_ok(), isa.is_available(), "{isa:?}");
    }
}

multiversion! {
    /// `y ← y + x ⊙ x`, fused.
    fn add_squares<T: Real>(x: &[T], y: &mut [T]) {
        for (y, &x) in y.iter_mut().zip(x) {
            *y = x.fma(x, *y);
        }
    }
}

#[test]
fn a_multiversioned_kernel_fuses_where_its_source_says() {
    let x = [1.0f32 + f32::powi(2.0, -12)];
    let mut y = [-(1.0f32 + f32::powi(2.0, -11))];
    add_squares(&x, &mut y);
    assert_eq!(y[0], f32::powi(2.0, -24));
}
