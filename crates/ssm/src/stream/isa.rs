//! The instruction set the streaming filter's step runs with: one copy of the step and of
//! push-one-action per level, compiled with that level's target features, chosen at run time.

use super::StreamingFilter;

impl StreamingFilter {
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn advance_avx2(&mut self, obs: Option<&[f32]>) {
        self.advance(obs);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    pub(super) fn advance_avx512(&mut self, obs: Option<&[f32]>) {
        self.advance(obs);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn push_one_avx2(&mut self, act: &[f32]) {
        self.push_one(act);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    pub(super) fn push_one_avx512(&mut self, act: &[f32]) {
        self.push_one(act);
    }
}

/// The instruction set the step runs with, chosen once at construction. Rust never contracts
/// `a * b + c` into an FMA and never reorders float sums, so every level gives the same bits
/// (checked by the unit test below); only the vector width differs.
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

    /// Every level this CPU can run.
    #[cfg(test)]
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

    /// The portable, AVX2 and AVX-512 versions of the step give identical bits.
    #[test]
    fn every_instruction_set_gives_the_same_bits() {
        let cfg = ModelConfig {
            obs_dim: 3,
            act_dim: 2,
            latent: 9,
            strides: vec![4, 8],
            encoder_hidden: 21,
            control_hidden: 19,
            abstract_hidden: 23,
            decoder_hidden: 25,
            compat: Compat {
                control_layer_norm: true,
                ..Compat::default()
            },
            coupling_init: crate::CouplingInit::SameAsTransition,
            ..ModelConfig::default()
        }
        .check()
        .unwrap();
        let model = Mts3::<f32>::new(cfg, 4).unwrap();
        let run = |isa: Isa| {
            let mut f = StreamingFilter::new(&model).unwrap();
            f.isa = isa;
            let mut out = Vec::new();
            for t in 0..40usize {
                let a = [(t as f32 * 0.3).sin(), (t as f32 * 0.7).cos()];
                f.push_actions(&a).unwrap();
                if t >= 15 {
                    let o = [(t as f32).sin(), 0.5, -(t as f32 * 0.2).cos()];
                    let p = f.step((t % 3 != 0).then_some(&o[..])).unwrap();
                    out.extend(p.mean.iter().chain(p.var).map(|v| v.to_bits()));
                }
            }
            out
        };
        let levels = Isa::available();
        let want = run(Isa::Portable);
        assert_eq!(want.len(), 25 * 6);
        for isa in levels {
            assert_eq!(run(isa), want, "{isa:?}");
        }
    }
}
