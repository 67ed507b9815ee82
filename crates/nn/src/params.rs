//! The named parameter store: values, gradients, safetensors files.

use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{NnError, Result};
use crate::float::Float;
use crate::tensor::Tensor;

/// Handle of a parameter in a [`ParamStore`]; layers hold these instead of tensors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ParamId(pub(crate) u32);

impl ParamId {
    /// Position in the store (insertion order).
    pub fn index(self) -> usize {
        self.0 as usize
    }
}

static NEXT_UID: AtomicU64 = AtomicU64::new(1);

/// All trainable parameters of a model, by name, each with a gradient buffer of the same shape.
/// Optimizers update the values in place.
#[derive(Debug)]
pub struct ParamStore<T> {
    uid: u64,
    names: Vec<String>,
    values: Vec<Tensor<T>>,
    grads: Vec<Tensor<T>>,
}

impl<T: Float> Default for ParamStore<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Float> Clone for ParamStore<T> {
    /// A copy with its own identity (a tape bound to the original rejects it).
    fn clone(&self) -> Self {
        Self {
            uid: NEXT_UID.fetch_add(1, Ordering::Relaxed),
            names: self.names.clone(),
            values: self.values.clone(),
            grads: self.grads.clone(),
        }
    }
}

impl<T: Float> ParamStore<T> {
    /// An empty store.
    pub fn new() -> Self {
        Self {
            uid: NEXT_UID.fetch_add(1, Ordering::Relaxed),
            names: Vec::new(),
            values: Vec::new(),
            grads: Vec::new(),
        }
    }

    pub(crate) fn uid(&self) -> u64 {
        self.uid
    }

    /// Adds a parameter; names are unique (use paths like `"encoder.0.weight"`).
    pub fn add(&mut self, name: impl Into<String>, value: Tensor<T>) -> Result<ParamId> {
        let name = name.into();
        if self.names.contains(&name) {
            return Err(NnError::DuplicateParam(name));
        }
        if !value.is_finite() {
            return Err(NnError::NonFinite {
                what: "parameter initial value",
            });
        }
        let (r, c) = value.shape();
        self.names.push(name);
        self.values.push(value);
        self.grads.push(Tensor::zeros(r, c));
        Ok(ParamId((self.values.len() - 1) as u32))
    }

    /// Number of parameter tensors.
    pub fn len(&self) -> usize {
        self.values.len()
    }
    /// `true` when the store holds no parameters.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }
    /// Total number of scalars.
    pub fn num_scalars(&self) -> usize {
        self.values.iter().map(|t| t.as_slice().len()).sum()
    }
    /// Handles of all parameters in insertion order.
    pub fn ids(&self) -> impl Iterator<Item = ParamId> + '_ {
        (0..self.values.len() as u32).map(ParamId)
    }
    /// The handle of the parameter called `name`.
    pub fn id(&self, name: &str) -> Result<ParamId> {
        self.names
            .iter()
            .position(|n| n == name)
            .map(|i| ParamId(i as u32))
            .ok_or_else(|| NnError::UnknownParam(name.to_string()))
    }
    /// The name of `id`.
    pub fn name(&self, id: ParamId) -> Result<&str> {
        self.names
            .get(id.index())
            .map(String::as_str)
            .ok_or_else(|| NnError::UnknownParam(id.0.to_string()))
    }
    /// The value of `id`.
    pub fn value(&self, id: ParamId) -> Result<&Tensor<T>> {
        self.values
            .get(id.index())
            .ok_or_else(|| NnError::UnknownParam(id.0.to_string()))
    }
    /// The value of `id`, mutable.
    pub fn value_mut(&mut self, id: ParamId) -> Result<&mut Tensor<T>> {
        self.values
            .get_mut(id.index())
            .ok_or_else(|| NnError::UnknownParam(id.0.to_string()))
    }
    /// The accumulated gradient of `id`.
    pub fn grad(&self, id: ParamId) -> Result<&Tensor<T>> {
        self.grads
            .get(id.index())
            .ok_or_else(|| NnError::UnknownParam(id.0.to_string()))
    }
    /// The accumulated gradient of `id`, mutable.
    pub fn grad_mut(&mut self, id: ParamId) -> Result<&mut Tensor<T>> {
        self.grads
            .get_mut(id.index())
            .ok_or_else(|| NnError::UnknownParam(id.0.to_string()))
    }
    /// Sets every gradient to zero (call before each accumulation).
    pub fn zero_grad(&mut self) {
        for g in &mut self.grads {
            g.as_mut_slice().iter_mut().for_each(|v| *v = T::ZERO);
        }
    }
    /// Values and gradients side by side, for optimizers.
    pub(crate) fn values_and_grads_mut(
        &mut self,
    ) -> impl Iterator<Item = (&mut Tensor<T>, &Tensor<T>)> {
        self.values.iter_mut().zip(self.grads.iter())
    }
    pub(crate) fn grads_mut(&mut self) -> impl Iterator<Item = &mut Tensor<T>> {
        self.grads.iter_mut()
    }

    /// Serialises every value (not the gradients) to safetensors bytes, as 2-D tensors of this
    /// store's float type.
    pub fn to_safetensors(&self) -> Result<Vec<u8>> {
        let dtype = if T::DTYPE == "F32" {
            safetensors::Dtype::F32
        } else {
            safetensors::Dtype::F64
        };
        let bytes: Vec<Vec<u8>> = self
            .values
            .iter()
            .map(|t| {
                let mut b = Vec::with_capacity(std::mem::size_of_val(t.as_slice()));
                for v in t.as_slice() {
                    if T::DTYPE == "F32" {
                        b.extend_from_slice(&(v.to_f64() as f32).to_le_bytes());
                    } else {
                        b.extend_from_slice(&v.to_f64().to_le_bytes());
                    }
                }
                b
            })
            .collect();
        let mut views = Vec::with_capacity(self.values.len());
        for ((name, t), b) in self.names.iter().zip(&self.values).zip(&bytes) {
            let view = safetensors::tensor::TensorView::new(dtype, vec![t.rows(), t.cols()], b)
                .map_err(|e| NnError::Safetensors(e.to_string()))?;
            views.push((name.clone(), view));
        }
        safetensors::serialize(views, None).map_err(|e| NnError::Safetensors(e.to_string()))
    }

    /// Overwrites every parameter's value with the tensor of the same name in `bytes`
    /// (F32 or F64, converted). Every parameter must be present with the same shape; extra
    /// tensors in the file are an error too, so a file from another architecture is caught.
    pub fn load_safetensors(&mut self, bytes: &[u8]) -> Result<()> {
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| NnError::Safetensors(e.to_string()))?;
        if st.len() != self.values.len() {
            return Err(NnError::Safetensors(format!(
                "file has {} tensors, store has {} parameters",
                st.len(),
                self.values.len()
            )));
        }
        let mut loaded = Vec::with_capacity(self.values.len());
        for (name, t) in self.names.iter().zip(&self.values) {
            let view = st
                .tensor(name)
                .map_err(|e| NnError::Safetensors(format!("{name}: {e}")))?;
            let shape = view.shape();
            let ok = match shape {
                [r, c] => (*r, *c) == t.shape(),
                [n] => t.rows() == 1 && *n == t.cols(),
                _ => false,
            };
            if !ok {
                return Err(NnError::Safetensors(format!(
                    "{name}: shape {shape:?}, expected {:?}",
                    t.shape()
                )));
            }
            let data: Vec<T> = match view.dtype() {
                safetensors::Dtype::F32 => view
                    .data()
                    .chunks_exact(4)
                    .map(|c| T::of(f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64))
                    .collect(),
                safetensors::Dtype::F64 => view
                    .data()
                    .chunks_exact(8)
                    .map(|c| T::of(f64::from_le_bytes(c.try_into().expect("chunk of 8"))))
                    .collect(),
                d => {
                    return Err(NnError::Safetensors(format!(
                        "{name}: unsupported dtype {d:?}"
                    )));
                }
            };
            let tensor = Tensor::new(t.rows(), t.cols(), data)?;
            if !tensor.is_finite() {
                return Err(NnError::NonFinite {
                    what: "loaded parameter",
                });
            }
            loaded.push(tensor);
        }
        // All checked: only now replace, so a bad file leaves the store untouched.
        for (v, t) in self.values.iter_mut().zip(loaded) {
            *v = t;
        }
        Ok(())
    }

    /// Writes [`ParamStore::to_safetensors`] to `path`.
    pub fn save(&self, path: impl AsRef<std::path::Path>) -> Result<()> {
        std::fs::write(path, self.to_safetensors()?)?;
        Ok(())
    }

    /// Reads `path` with [`ParamStore::load_safetensors`].
    pub fn load(&mut self, path: impl AsRef<std::path::Path>) -> Result<()> {
        let bytes = std::fs::read(path)?;
        self.load_safetensors(&bytes)
    }
}
