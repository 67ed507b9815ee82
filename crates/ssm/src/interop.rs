//! Interop with the authors' public PyTorch code (ALRhub/MTS3): its `state_dict` names, mapped
//! onto ours, so that a model trained there can be run here (with [`crate::Compat::public_code`]).
//! The file is read through the workspace's one safetensors container, [`mts3_nn::TensorFile`].
//!
//! The public code keeps each transition as four `m × m` blocks (`.0` = M11, `.1` = M12,
//! `.2` = M21, `.3` = M22, row index = output); we keep one `2m × 2m` matrix. Its LayerNorms
//! `_ln_pre`, `_ln_post`, `_ln_mean`, `_ln_var` are unused by its forward pass and are ignored.

use mts3_nn::{ParamStore, TensorFile};

use crate::model::Mts3;
use mts3_kernels::Real;
use mts3_train::{ModelError, Result};

/// Tensor `name` of the public code's file as f64 values with its shape (it is stored as `F32`).
fn read_tensor(file: &TensorFile<'_>, name: &str) -> Result<(Vec<f64>, Vec<usize>)> {
    file.read_f64(name)
        .map_err(|e| ModelError::Weights(e.to_string()))
}

/// The public code's names of a Linear layer and ours.
const LINEARS: &[(&str, &str)] = &[
    ("_obsEnc._hidden_layers.0", "fast.obs_encoder.hidden"),
    ("_obsEnc._mean_layer", "fast.obs_encoder.mean"),
    ("_obsEnc._log_var_layer", "fast.obs_encoder.var"),
    ("_absObsEnc._hidden_layers.0", "level1.obs_encoder.hidden"),
    ("_absObsEnc._mean_layer", "level1.obs_encoder.mean"),
    ("_absObsEnc._log_var_layer", "level1.obs_encoder.var"),
    ("_absActEnc._hidden_layers.0", "level1.act_encoder.hidden"),
    ("_absActEnc._mean_layer", "level1.act_encoder.mean"),
    ("_absActEnc._log_var_layer", "level1.act_encoder.var"),
    ("_obsDec._hidden_layers_mean.0", "fast.decoder.mean_hidden"),
    ("_obsDec._out_layer_mean", "fast.decoder.mean_out"),
    ("_obsDec._hidden_layers_var.0", "fast.decoder.var_hidden"),
    ("_obsDec._out_layer_var", "fast.decoder.var_out"),
    ("_state_predict._b._control.0", "fast.control.hidden"),
    ("_state_predict._b._control.3", "fast.control.out"),
];

/// Block-structured transitions: public prefix, our name.
const TRANSITIONS: &[(&str, &str)] = &[
    ("_state_predict._A", "fast.A"),
    ("_state_predict._C", "fast.C"),
    ("_task_predict._A", "level1.X"),
    ("_task_predict._B", "level1.Y"),
];

/// Vectors stored as-is (biases and LayerNorm parameters are `1 × n` here).
const VECTORS: &[(&str, &str)] = &[
    (
        "_state_predict._b._control.2.weight",
        "fast.control.norm.weight",
    ),
    (
        "_state_predict._b._control.2.bias",
        "fast.control.norm.bias",
    ),
    (
        "_state_predict._log_process_noise._log_process_noise",
        "fast.noise",
    ),
    (
        "_task_predict._log_process_noise._log_process_noise",
        "level1.noise",
    ),
];

impl<T: Real> Mts3<T> {
    /// Overwrites every parameter with the public code's `state_dict` in `bytes` (safetensors).
    ///
    /// The model must be the public code's architecture: two levels and
    /// `compat.control_layer_norm`; every parameter of ours must be found with the right shape.
    pub fn load_public_state_dict(&mut self, bytes: &[u8]) -> Result<()> {
        let st = TensorFile::parse(bytes).map_err(|e| ModelError::Weights(e.to_string()))?;
        if self.slow.len() != 1 || self.fast.control.norm.is_none() {
            return Err(ModelError::Weights(
                "the public code's model has two levels and a control LayerNorm".into(),
            ));
        }
        let mut assigned = 0usize;
        for &(theirs, ours) in LINEARS {
            for part in ["weight", "bias"] {
                let (v, _) = read_tensor(&st, &format!("{theirs}.{part}"))?;
                self.assign(&format!("{ours}.{part}"), &v)?;
                assigned += 1;
            }
        }
        for &(theirs, ours) in VECTORS {
            let (v, _) = read_tensor(&st, theirs)?;
            self.assign(ours, &v)?;
            assigned += 1;
        }
        let m = self.config().latent;
        for &(theirs, ours) in TRANSITIONS {
            let mut full = vec![0.0; 4 * m * m];
            for blk in 0..4 {
                let (v, shape) = read_tensor(&st, &format!("{theirs}.{blk}"))?;
                if shape != [m, m] {
                    return Err(ModelError::Weights(format!(
                        "`{theirs}.{blk}` has shape {shape:?}, expected [{m}, {m}]"
                    )));
                }
                let (bi, bj) = (blk / 2, blk % 2);
                for i in 0..m {
                    for j in 0..m {
                        full[(bi * m + i) * 2 * m + bj * m + j] = v[i * m + j];
                    }
                }
            }
            self.assign(ours, &full)?;
            assigned += 1;
        }
        if assigned != self.store.len() {
            return Err(ModelError::Weights(format!(
                "assigned {assigned} of the model's {} parameters",
                self.store.len()
            )));
        }
        Ok(())
    }

    /// The values (or, with `grads`, the accumulated gradients) of `store`, this model's
    /// parameters or a clone of them, under the public code's `state_dict` names, as f64 in the
    /// public code's element order: the inverse of [`Self::load_public_state_dict`]. The
    /// public code's unused LayerNorms have no counterpart here and are not included. What the
    /// training-path parity test compares with the public code's gradients and one-step
    /// parameters.
    pub fn public_state_dict_of(
        &self,
        store: &ParamStore<T>,
        grads: bool,
    ) -> Result<std::collections::BTreeMap<String, Vec<f64>>> {
        if self.slow.len() != 1 || self.fast.control.norm.is_none() {
            return Err(ModelError::Weights(
                "the public code's model has two levels and a control LayerNorm".into(),
            ));
        }
        let read = |name: &str| -> Result<Vec<f64>> {
            let id = store.id(name)?;
            let t = if grads {
                store.grad(id)?
            } else {
                store.value(id)?
            };
            Ok(t.as_slice().iter().map(|&x| x.to_f64()).collect())
        };
        let mut out = std::collections::BTreeMap::new();
        for &(theirs, ours) in LINEARS {
            for part in ["weight", "bias"] {
                out.insert(format!("{theirs}.{part}"), read(&format!("{ours}.{part}"))?);
            }
        }
        for &(theirs, ours) in VECTORS {
            out.insert(theirs.to_string(), read(ours)?);
        }
        let m = self.config().latent;
        for &(theirs, ours) in TRANSITIONS {
            let full = read(ours)?;
            for blk in 0..4 {
                let (bi, bj) = (blk / 2, blk % 2);
                let block = (0..m * m)
                    .map(|k| full[(bi * m + k / m) * 2 * m + bj * m + k % m])
                    .collect();
                out.insert(format!("{theirs}.{blk}"), block);
            }
        }
        Ok(out)
    }

    fn assign(&mut self, name: &str, values: &[f64]) -> Result<()> {
        let id = self.store.id(name)?;
        let t = self.store.value_mut(id)?;
        if t.as_slice().len() != values.len() {
            return Err(ModelError::Weights(format!(
                "`{name}` has {} values here, {} in the file",
                t.as_slice().len(),
                values.len()
            )));
        }
        for (d, &v) in t.as_mut_slice().iter_mut().zip(values) {
            *d = T::from_f64(v);
        }
        Ok(())
    }
}
