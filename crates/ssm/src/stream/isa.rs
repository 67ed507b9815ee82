//! The instruction set the streaming filter's step runs with: one copy of the step and of
//! push-one-action per level, compiled with that level's target features, chosen at run time.

use super::StreamingFilter;
use mts3_train::{ModelError, Result};

impl StreamingFilter {
    /// The instruction set the step runs with: `"avx512"`, `"avx2"` or `"portable"` (chosen at
    /// construction: the widest this CPU has).
    pub fn instruction_set(&self) -> &'static str {
        self.isa.name()
    }

    /// Runs the step with the instruction set `name` (`"avx512"`, `"avx2"` or `"portable"`)
    /// instead, to compare them; an error names the ones this CPU has. AVX2 and AVX-512 give
    /// the same bits, the portable copy (no FMA) the same numbers to rounding.
    pub fn set_instruction_set(&mut self, name: &str) -> Result<()> {
        let available = Isa::available();
        match available.iter().find(|isa| isa.name() == name) {
            Some(&isa) => {
                self.isa = isa;
                Ok(())
            }
            None => Err(ModelError::Config {
                field: "instruction_set",
                reason: format!(
                    "`{name}` is not one this CPU runs; it runs {}",
                    available
                        .iter()
                        .map(|isa| format!("`{}`", isa.name()))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            }),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn advance_avx2(&mut self, obs: Option<&[f32]>) {
        self.advance::<true>(obs);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    pub(super) fn advance_avx512(&mut self, obs: Option<&[f32]>) {
        self.advance::<true>(obs);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn push_one_avx2(&mut self, act: &[f32]) {
        self.push_one::<true>(act);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    pub(super) fn push_one_avx512(&mut self, act: &[f32]) {
        self.push_one::<true>(act);
    }
}

/// The instruction set the step runs with, chosen once at construction. The network layers'
/// multiply–adds are FMAs where the CPU has them (AVX2 and AVX-512 here) and a product and a
/// sum in the portable copy; Rust never contracts or reorders float arithmetic otherwise, and
/// every sum runs in an order that does not depend on the vector width. So AVX2 and AVX-512
/// give the same bits, and the portable copy agrees with them to rounding (the unit tests
/// below).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Isa {
    /// The baseline target (SSE2 on x86-64).
    Portable,
    /// AVX2: eight lanes.
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// AVX-512F: sixteen lanes.
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Isa {
    pub(super) fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            let avx2 =
                std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
            if avx2 && std::is_x86_feature_detected!("avx512f") {
                return Self::Avx512;
            }
            if avx2 {
                return Self::Avx2;
            }
        }
        Self::Portable
    }

    fn name(self) -> &'static str {
        match self {
            Self::Portable => "portable",
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => "avx2",
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => "avx512",
        }
    }

    /// Every level this CPU can run.
    pub(super) fn available() -> Vec<Self> {
        let mut v = vec![Self::Portable];
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                v.push(Self::Avx2);
                if std::is_x86_feature_detected!("avx512f") {
                    v.push(Self::Avx512);
                }
            }
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Mts3;
    use crate::{Compat, ModelConfig};

    fn model() -> Mts3<f32> {
        let cfg = ModelConfig {
            obs_dim: 3,
            act_dim: 2,
            latent: 9,
            strides: vec![4, 8],
            // Hidden sizes that exercise every panel width (16, 32, 48, 64; 70 = 64 + 16) and
            // the output-major dot products (the decoders' 3 outputs, 45 inputs).
            encoder_hidden: 21,
            control_hidden: 70,
            abstract_hidden: 100,
            decoder_hidden: 45,
            compat: Compat {
                control_layer_norm: true,
                ..Compat::default()
            },
            coupling_init: crate::CouplingInit::SameAsTransition,
            ..ModelConfig::default()
        }
        .check()
        .unwrap();
        Mts3::<f32>::new(cfg, 4).unwrap()
    }

    /// The predictions (mean and variance) of 25 steps with `isa`.
    fn run(model: &Mts3<f32>, isa: Isa) -> Vec<f32> {
        let mut f = StreamingFilter::new(model).unwrap();
        f.isa = isa;
        let mut out = Vec::new();
        for t in 0..40usize {
            let a = [(t as f32 * 0.3).sin(), (t as f32 * 0.7).cos()];
            f.push_actions(&a).unwrap();
            if t >= 15 {
                let o = [(t as f32).sin(), 0.5, -(t as f32 * 0.2).cos()];
                let p = f.step((t % 3 != 0).then_some(&o[..])).unwrap();
                out.extend(p.mean.iter().chain(p.var));
            }
        }
        out
    }

    /// AVX2 and AVX-512 (both with FMA) give identical bits.
    #[test]
    fn the_fma_instruction_sets_give_the_same_bits() {
        let model = model();
        let fused: Vec<_> = Isa::available()
            .into_iter()
            .filter(|&isa| isa != Isa::Portable)
            .map(|isa| (isa, run(&model, isa)))
            .collect();
        for (isa, got) in &fused {
            assert_eq!(got.len(), 25 * 6);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(got),
                bits(&fused[0].1),
                "{isa:?} against {:?}",
                fused[0].0
            );
        }
    }

    /// The portable copy (a product and a sum per multiply–add) agrees with the FMA copies to
    /// rounding, and is not the same code path in disguise: the bits differ somewhere.
    #[test]
    fn the_portable_copy_agrees_with_the_fma_copies_to_rounding() {
        let model = model();
        let portable = run(&model, Isa::Portable);
        for isa in Isa::available() {
            if isa == Isa::Portable {
                continue;
            }
            let fused = run(&model, isa);
            let mut worst = 0.0f32;
            for (p, f) in portable.iter().zip(&fused) {
                worst = worst.max((p - f).abs() / f.abs().max(1e-1));
            }
            assert!(worst < 1e-5, "{isa:?}: relative difference {worst:e}");
            assert!(
                portable != fused,
                "{isa:?}: the FMA copy gave the portable bits"
            );
        }
    }

    /// The instruction set can be chosen by name among those the CPU has, and an unknown or
    /// missing one is refused with the available ones named.
    #[test]
    fn the_instruction_set_is_chosen_by_name() {
        let model = model();
        let mut f = StreamingFilter::new(&model).unwrap();
        assert_eq!(f.instruction_set(), Isa::detect().name());
        for isa in Isa::available() {
            f.set_instruction_set(isa.name()).unwrap();
            assert_eq!(f.instruction_set(), isa.name());
        }
        let e = f.set_instruction_set("neon").unwrap_err().to_string();
        assert!(e.contains("`neon`") && e.contains("`portable`"), "{e}");
        assert_eq!(f.instruction_set(), Isa::available().last().unwrap().name());
    }
}
