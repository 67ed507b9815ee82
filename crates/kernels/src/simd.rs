//! The one run-time choice of instruction set, and the one FMA rule.
//!
//! The workspace is built for the baseline x86-64 target (SSE2), where the compiler vectorises
//! our straight-line kernels four lanes wide at best. A kernel that is worth it is compiled
//! more than once, with wider target features, and the copy for the widest instruction set the
//! CPU has runs; [`Isa::detected`] makes that choice once per process.
//!
//! Two forms, one choice:
//!
//! - free generic kernels (`fn name<T: Real>(…)`, the tape's elementwise and recurrent loops):
//!   [`multiversion!`](crate::multiversion) compiles the body for the baseline and for AVX2 + FMA (an AVX-512 CPU
//!   runs the AVX2 copy of these: they were never measured with sixteen lanes, and adding
//!   that copy would change no number);
//! - anything else, methods on `&mut self` included (the streaming filter's step): a type
//!   implementing [`Kernel`], run with [`Isa::run`] in the copy of that instruction set
//!   (baseline, AVX2 + FMA, AVX-512F + AVX2 + FMA).
//!
//! Either way the body must call only `#[inline(always)]` code to be compiled with the wide
//! features: a call that is not inlined runs the baseline copy of its callee.
//!
//! # The FMA rule
//!
//! **The dispatch picks the instruction set; it never changes a number.**
//!
//! 1. A kernel fuses a multiply–add exactly where its source says so — [`Real::fma`] — and
//!    there on every instruction set: one instruction in the AVX2 and AVX-512 copies, the C
//!    library's correctly rounded software `fma` in the portable one on x86-64 (slow, but only
//!    CPUs without FMA run it: x86-64 CPUs older than about 2013; on AArch64, whose baseline
//!    has FMA, it is one instruction there too).
//! 2. Everywhere else `a * b + c` is a product and a sum, each rounded: Rust never contracts
//!    it into an FMA on its own (there is no fast-math) and never reorders a float sum, so the
//!    compiler vectorises only across independent lanes.
//! 3. A kernel's sums run in an order that does not depend on the vector width (a dot product
//!    in a fixed number of partial sums, not "one per lane").
//!
//! So every copy of a kernel gives the same bits on every CPU, and a test can compare the
//! copies for equality rather than to a tolerance. Not covered: faer's products ([`gemm`]),
//! which choose their own instruction set and blocking at run time and may round differently
//! on different CPUs.
//!
//! [`Real::fma`]: crate::Real::fma
//! [`gemm`]: crate::gemm

#[cfg(target_arch = "x86_64")]
use std::sync::atomic::{AtomicU8, Ordering};

/// An instruction set a kernel has a copy for, ordered by width: a CPU that runs one runs every
/// smaller one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Isa {
    /// The baseline target (SSE2 on x86-64).
    Portable,
    /// AVX2 with FMA: eight `f32` lanes.
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// AVX-512F (with AVX2 and FMA): sixteen `f32` lanes.
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

/// A computation compiled once per instruction set by [`Isa::run`]: what a method on
/// `&mut self` becomes to get copies of its own (a struct of its receiver and arguments).
/// `run` must be `#[inline(always)]`, and so must what it calls, for the copies to be compiled
/// with their instruction set's features.
pub trait Kernel {
    /// What the computation returns.
    type Output;
    /// The computation.
    fn run(self) -> Self::Output;
}

/// [`Isa::detected`]'s cache: 0 before the first call, else 1 + the level.
#[cfg(target_arch = "x86_64")]
static DETECTED: AtomicU8 = AtomicU8::new(0);

impl Isa {
    /// Every instruction set, narrowest first.
    pub const ALL: &'static [Isa] = &[
        Isa::Portable,
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2,
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512,
    ];

    /// The widest instruction set this CPU runs, detected on the first call (then one relaxed
    /// atomic load).
    #[inline]
    pub fn detected() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            let level = match DETECTED.load(Ordering::Relaxed) {
                0 => {
                    let isa = Self::detect();
                    DETECTED.store(isa as u8 + 1, Ordering::Relaxed);
                    return isa;
                }
                l => l - 1,
            };
            match level {
                0 => Self::Portable,
                1 => Self::Avx2,
                _ => Self::Avx512,
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            Self::Portable
        }
    }

    #[cfg(target_arch = "x86_64")]
    fn detect() -> Self {
        let avx2 = std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
        if avx2 && std::is_x86_feature_detected!("avx512f") {
            Self::Avx512
        } else if avx2 {
            Self::Avx2
        } else {
            Self::Portable
        }
    }

    /// Every instruction set this CPU runs, narrowest first.
    pub fn available() -> Vec<Self> {
        let widest = Self::detected();
        Self::ALL.iter().copied().filter(|&i| i <= widest).collect()
    }

    /// Whether this CPU runs `self`.
    #[inline]
    pub fn is_available(self) -> bool {
        self <= Self::detected()
    }

    /// `"portable"`, `"avx2"` or `"avx512"`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Portable => "portable",
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => "avx2",
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => "avx512",
        }
    }

    /// The instruction set called `name` (see [`Self::name`]), whether or not this CPU runs it.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|i| i.name() == name)
    }

    /// Runs `kernel` in the copy compiled for `self`.
    ///
    /// # Panics
    ///
    /// If this CPU does not run `self` ([`Self::is_available`]): the copy would execute
    /// instructions it does not have.
    #[inline(always)]
    pub fn run<K: Kernel>(self, kernel: K) -> K::Output {
        assert!(
            self.is_available(),
            "instruction set `{}` is not one this CPU runs",
            self.name()
        );
        match self {
            Self::Portable => kernel.run(),
            // SAFETY: the CPU has avx2 and fma (asserted above: `Avx2 <= detected()`).
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => unsafe { run_avx2(kernel) },
            // SAFETY: the CPU has avx512f, avx2 and fma (asserted above).
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => unsafe { run_avx512(kernel) },
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn run_avx2<K: Kernel>(kernel: K) -> K::Output {
    kernel.run()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn run_avx512<K: Kernel>(kernel: K) -> K::Output {
    kernel.run()
}

/// Defines `fn name<T: Real>(args)` whose body is compiled for the baseline target and for
/// AVX2 + FMA, the copy chosen by [`Isa::detected`] (an AVX-512 CPU runs the AVX2 copy). The
/// body must call only `#[inline(always)]` code so that it is compiled with the wide features
/// too; under the FMA rule ([`crate::simd`]) both copies give the same bits.
///
/// ```
/// use mts3_kernels::{Real, multiversion};
///
/// multiversion! {
///     /// `y ← a·x + y`, rounded twice per element.
///     pub fn axpy<T: Real>(a: T, x: &[T], y: &mut [T]) {
///         for (y, &x) in y.iter_mut().zip(x) {
///             *y += a * x;
///         }
///     }
/// }
///
/// let mut y = [1.0f32, 2.0];
/// axpy(2.0, &[3.0, 4.0], &mut y);
/// assert_eq!(y, [7.0, 10.0]);
/// ```
#[macro_export]
macro_rules! multiversion {
    ($(#[$m:meta])* $vis:vis fn $name:ident<T: Real>($($arg:ident : $ty:ty),* $(,)?) $body:block) => {
        $(#[$m])*
        $vis fn $name<T: $crate::Real>($($arg: $ty),*) {
            #[inline(always)]
            fn imp<T: $crate::Real>($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                fn wide<T: $crate::Real>($($arg: $ty),*) {
                    imp($($arg),*)
                }
                if $crate::Isa::detected() >= $crate::Isa::Avx2 {
                    // SAFETY: the CPU has avx2 and fma (`Isa::Avx2` or wider detected).
                    return unsafe { wide($($arg),*) };
                }
            }
            imp($($arg),*)
        }
    };
}
