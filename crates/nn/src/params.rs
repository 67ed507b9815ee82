//! The named parameter store: values, gradients, safetensors files (through [`TensorFile`]).

use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{NnError, Result};
use crate::tensor::Tensor;
use crate::tensor_file::{TensorFile, TensorFileWriter};
use mts3_kernels::Real;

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

impl<T: Real> Default for ParamStore<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Real> Clone for ParamStore<T> {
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

impl<T: Real> ParamStore<T> {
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
            g.as_mut_slice().iter_mut().for_each(|v| *v = T::zero());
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
    /// store's float type, through the workspace's one container ([`TensorFileWriter`]).
    pub fn to_safetensors(&self) -> Result<Vec<u8>> {
        let mut file = TensorFileWriter::new();
        for (name, t) in self.names.iter().zip(&self.values) {
            file.push(name.as_str(), [t.rows(), t.cols()], t.as_slice())?;
        }
        Ok(file.to_bytes()?)
    }

    /// Overwrites every parameter's value with the tensor of the same name in `bytes`
    /// (F32 or F64, converted). Every parameter must be present with the same shape; extra
    /// tensors in the file are an error too, so a file from another architecture is caught.
    pub fn load_safetensors(&mut self, bytes: &[u8]) -> Result<()> {
        let file = TensorFile::parse(bytes)?;
        if let Some(first) = file.names_not_in(&self.names).first() {
            return Err(NnError::UnexpectedTensor {
                name: (*first).to_string(),
                found: file.len(),
                expected: self.values.len(),
            });
        }
        let mut loaded = Vec::with_capacity(self.values.len());
        for (name, t) in self.names.iter().zip(&self.values) {
            let mut data = vec![T::zero(); t.as_slice().len()];
            file.read_converted_into(name, [t.rows(), t.cols()], &mut data)?;
            loaded.push(Tensor::new(t.rows(), t.cols(), data)?);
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
