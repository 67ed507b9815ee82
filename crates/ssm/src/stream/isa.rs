//! The instruction set the streaming filter's step runs with: one copy of the step and of
//! push-one-action per instruction set (`mts3_kernels::Isa::run`), chosen at construction.

use mts3_kernels::{Isa, Kernel};

use super::StreamingFilter;
use mts3_train::{ModelError, Result};

impl StreamingFilter {
    /// The instruction set the step runs with: `"avx512"`, `"avx2"` or `"portable"` (chosen at
    /// construction: the widest this CPU has).
    pub fn instruction_set(&self) -> &'static str {
        self.isa.name()
    }

    /// Runs the step with the instruction set `name` (`"avx512"`, `"avx2"` or `"portable"`)
    /// instead, to compare them; an error names the ones this CPU has. Every one gives the same
    /// bits (the FMA rule of `mts3_kernels::simd`: the layers' multiply–adds are fused in each,
    /// the portable copy's by a software routine), so only the speed differs.
    pub fn set_instruction_set(&mut self, name: &str) -> Result<()> {
        match Isa::from_name(name).filter(|isa| isa.is_available()) {
            Some(isa) => {
                self.isa = isa;
                Ok(())
            }
            None => Err(ModelError::Config {
                field: "instruction_set",
                reason: format!(
                    "`{name}` is not one this CPU runs; it runs {}",
                    Isa::available()
                        .iter()
                        .map(|isa| format!("`{}`", isa.name()))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            }),
        }
    }
}

/// [`StreamingFilter::advance`] as a kernel of each instruction set.
pub(super) struct Advance<'a> {
    pub(super) filter: &'a mut StreamingFilter,
    pub(super) obs: Option<&'a [f32]>,
}

impl Kernel for Advance<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        self.filter.advance(self.obs);
    }
}

/// [`StreamingFilter::push_one`] as a kernel of each instruction set.
pub(super) struct PushOne<'a> {
    pub(super) filter: &'a mut StreamingFilter,
    pub(super) act: &'a [f32],
}

impl Kernel for PushOne<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        self.filter.push_one(self.act);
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

    /// Every instruction set gives identical bits, the portable copy (its FMAs a software
    /// routine) included.
    #[test]
    fn every_instruction_set_gives_the_same_bits() {
        let model = model();
        let runs: Vec<_> = Isa::available()
            .into_iter()
            .map(|isa| (isa, run(&model, isa)))
            .collect();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for (isa, got) in &runs {
            assert_eq!(got.len(), 25 * 6);
            assert_eq!(
                bits(got),
                bits(&runs[0].1),
                "{isa:?} against {:?}",
                runs[0].0
            );
        }
    }

    /// The instruction set can be chosen by name among those the CPU has, and an unknown or
    /// missing one is refused with the available ones named.
    #[test]
    fn the_instruction_set_is_chosen_by_name() {
        let model = model();
        let mut f = StreamingFilter::new(&model).unwrap();
        assert_eq!(f.instruction_set(), Isa::detected().name());
        for isa in Isa::available() {
            f.set_instruction_set(isa.name()).unwrap();
            assert_eq!(f.instruction_set(), isa.name());
        }
        let e = f.set_instruction_set("neon").unwrap_err().to_string();
        assert!(e.contains("`neon`") && e.contains("`portable`"), "{e}");
        assert_eq!(f.instruction_set(), Isa::available().last().unwrap().name());
    }
}
