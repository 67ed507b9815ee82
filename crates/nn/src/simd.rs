//! Run-time selection of AVX2 + FMA code paths for the elementwise kernels.
//!
//! The crate is built for the baseline x86-64 target (SSE2), where the compiler vectorises our
//! straight-line kernels four lanes wide at best. Each kernel written with [`multiversion!`] is
//! compiled twice, once with `avx2,fma` enabled, and the wide version is chosen at run time when
//! the CPU has it. Rust never contracts `a * b + c` into an FMA on its own, so both versions
//! round identically: results do not depend on the CPU.

/// Whether the AVX2 + FMA versions may run (detected once, then a relaxed atomic load).
#[inline(always)]
pub(crate) fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Defines `fn name<T: Float>(args)` whose body is compiled for the baseline target and for
/// AVX2 + FMA, dispatching at run time. The body must only call `#[inline(always)]` helpers so
/// that they are compiled with the wide features too.
macro_rules! multiversion {
    ($(#[$m:meta])* $vis:vis fn $name:ident<T: Float>($($arg:ident : $ty:ty),* $(,)?) $body:block) => {
        $(#[$m])*
        $vis fn $name<T: $crate::float::Float>($($arg: $ty),*) {
            #[inline(always)]
            fn imp<T: $crate::float::Float>($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                fn wide<T: $crate::float::Float>($($arg: $ty),*) {
                    imp($($arg),*)
                }
                if $crate::simd::avx2_available() {
                    // SAFETY: the CPU supports avx2 and fma (checked just above).
                    return unsafe { wide($($arg),*) };
                }
            }
            imp($($arg),*)
        }
    };
}

pub(crate) use multiversion;
